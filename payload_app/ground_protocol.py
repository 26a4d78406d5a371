"""The ground side of the payload's protocols, with no I/O: what a commander needs to talk to
component 191, shared by :class:`payload_app.client.PayloadClient` (its own link and thread)
and the MAVProxy module :mod:`payload_app.mavproxy_payload` (MAVProxy's link and loop).

- :class:`CommandExchange`: one COMMAND_LONG seen from the commander: when to (re)send it, its
  ACKs, its final result, and :func:`command_error` for one that did not end ACCEPTED;
- :class:`TelemetryDecoder`: the payload's telemetry messages into an :class:`ArmTelemetry`;
- :class:`StatusTexts`: its STATUSTEXTs with chunks reassembled;
- :func:`describe_request`: a command in the user's units; :func:`param_spec`, the table.

The protocol as the payload implements it (README, "Commands"): every attempt gets one
COMMAND_ACK; with no ACK within ``ack_timeout_s`` the command is sent again with
``confirmation`` incremented (the payload re-ACKs a retransmission and never runs it twice); a
long action answers IN_PROGRESS with a progress and ends with one final ACK. While an action
runs and the payload is silent for ``poll_s``, the same retransmission is sent again: the
payload answers it with the current state, so a lost final ACK is recovered. Polling stops
before the payload could have forgotten the command (``DUPLICATE_WINDOW_S`` after its final
ACK, which is no earlier than the last ACK heard), so a poll can never run an action twice.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass
from typing import Any

from continuum_payload.errors import PayloadOperationError
from mavlink_bridge.api import (
    CommandRequest,
    CommandResult,
    DenyReason,
    DriveMode,
    Health,
    ModeRequest,
    PerchAction,
    PerchRequest,
)
from mavlink_bridge.commands import (
    CMD_ARM_PERCH,
    CMD_ARM_SET_CONFIGURATION,
    CMD_ARM_SET_TIP_POSITION,
    COMMAND_NAMES,
    DUPLICATE_WINDOW_S,
    MAV_CMD_DO_GRIPPER,
    encode_request,
)
from mavlink_bridge.params import (
    ParamSpec,
    ParamType,
    UnknownParamError,
    decode_param_set,
)
from mavlink_bridge.telemetry import (
    FORCE_VECT_NAME,
    NVF_CONTACT,
    NVF_DELTA,
    NVF_FMAG,
    NVF_PERCH_STATE,
    NVF_THETA,
)
from payload_app.config import PARAM_TABLE
from payload_app.perch import SEVERITY_WARNING, PerchState

PAYLOAD_COMPONENT_ID = 191
MAX_CONFIRMATION = 255  # COMMAND_LONG.confirmation is uint8

#: The command that stops each long action where COMMAND_CANCEL cannot reach the payload:
#: ArduPilot drops COMMAND_CANCEL (its message set lacks id 80; ArduCopter SITL,
#: sitl_tests/test_ardupilot_routing_sitl.py). Each ends the running action with its final ACK
#: CANCELLED, as COMMAND_CANCEL would, and is itself a different command, so that its own
#: ACK (to the same ids) cannot pass for the action's final answer: a move is held where it
#: is, a perch is aborted with a stow (the payload's default perch abort action). A stow on its
#: way and ARM_TARE have none (ARM_MODE's own ACK would be mistaken; a tare takes a second).
CANCEL_FALLBACK: dict[int, CommandRequest] = {
    CMD_ARM_SET_CONFIGURATION: ModeRequest(DriveMode.HOLD),
    CMD_ARM_SET_TIP_POSITION: ModeRequest(DriveMode.HOLD),
    CMD_ARM_PERCH: PerchRequest(PerchAction.ABORT),
    MAV_CMD_DO_GRIPPER: PerchRequest(PerchAction.ABORT),
}
#: How long a cancel waits for the action's final CANCELLED before it sends the fallback (s).
CANCEL_CONFIRM_S = 1.0


def cancel_fallbacks(commands: list[int], *, known: bool,
                     perching: bool) -> list[CommandRequest]:
    """The fallback for the actions of ``commands`` that a COMMAND_CANCEL did not end, each
    once. ``known``: the caller knows these are what runs (it named the command or started
    them); otherwise ("whatever runs") one request from the payload's last perch state
    (``perching``: not IDLE): an ARM_PERCH abort while perching, else a hold, so that a cancel
    never aborts a perch for an arm that was only moving. A perch is stopped with the
    payload's own abort (its ``perch.abort_action``: stow, hold or limp), not with a mode of
    the ground's choosing. The abort ends the running start CANCELLED before it is itself
    ACKed ACCEPTED (both name ARM_PERCH): its sender sets that CANCELLED aside
    (:func:`is_perch_abort`)."""
    wanted = [CANCEL_FALLBACK[c] for c in commands if c in CANCEL_FALLBACK]
    if not wanted:
        return []
    if known:
        return list(dict.fromkeys(wanted))
    return [PerchRequest(PerchAction.ABORT) if perching else ModeRequest(DriveMode.HOLD)]


def is_perch_abort(request: CommandRequest) -> bool:
    """An ARM_PERCH abort: its sender expects the CANCELLED of the start it ends first."""
    return isinstance(request, PerchRequest) and request.action is PerchAction.ABORT


# --- errors -----------------------------------------------------------------------------------
class PayloadClientError(PayloadOperationError, RuntimeError):
    """Base class of the ground side's errors: an operation with the payload failed (its
    timeouts are also builtin :class:`TimeoutError`); the client stays usable."""


class PayloadLinkError(PayloadClientError):
    """The link cannot be opened, or the client's I/O stopped."""


class PayloadNotFoundError(PayloadClientError, TimeoutError):
    """No heartbeat of component 191 arrived in time."""


class CommandError(PayloadClientError):
    """A command that did not end ACCEPTED. ``result`` is its last MAV_RESULT (None: no ACK at
    all), ``reason`` the payload's ARM_DENY_REASON, ``text`` what the payload said about it
    (its STATUSTEXT), ``progress`` the last progress in %."""

    def __init__(self, message: str, *, command: int, result: CommandResult | None,
                 reason: DenyReason = DenyReason.NONE, text: str = "",
                 progress: int = 0) -> None:
        super().__init__(message)
        self.command = command
        self.result = result
        self.reason = reason
        self.text = text
        self.progress = progress


class CommandTimeoutError(CommandError, TimeoutError):
    """No COMMAND_ACK at all, after every retransmission."""


class ActionTimeoutError(CommandError, TimeoutError):
    """The action was still IN_PROGRESS when the caller's time ran out (it keeps running on the
    payload; :meth:`PayloadClient.cancel` stops it)."""


class CommandTemporarilyRejectedError(CommandError):
    """MAV_RESULT_TEMPORARILY_REJECTED (e.g. starting up, or another commander holds the
    arm): the same command may succeed later."""


class CommandDeniedError(CommandError):
    """MAV_RESULT_DENIED: a parameter out of range, the wrong state, not authorised ..."""


class CommandUnsupportedError(CommandError):
    """MAV_RESULT_UNSUPPORTED."""


class CommandFailedError(CommandError):
    """MAV_RESULT_FAILED: accepted, then it did not work out (the text says why)."""


class CommandCancelledError(CommandError):
    """MAV_RESULT_CANCELLED: cancelled, aborted or superseded."""


class ParamTimeoutError(PayloadClientError, TimeoutError):
    """No PARAM_VALUE came back (for a set: not signed with the payload's key, or not an
    allowed commander, gets no reply at all)."""


class ParamRejectedError(PayloadClientError):
    """The payload kept another value than the one set (``value_in_force``)."""

    def __init__(self, message: str, *, name: str, value_in_force: float) -> None:
        super().__init__(message)
        self.name = name
        self.value_in_force = value_in_force


_RESULT_ERRORS: dict[CommandResult, type[CommandError]] = {
    CommandResult.TEMPORARILY_REJECTED: CommandTemporarilyRejectedError,
    CommandResult.DENIED: CommandDeniedError,
    CommandResult.UNSUPPORTED: CommandUnsupportedError,
    CommandResult.FAILED: CommandFailedError,
    CommandResult.CANCELLED: CommandCancelledError,
}

#: What to do about a denial, where the payload's own text does not say it.
_HINTS: dict[DenyReason, str] = {
    DenyReason.NOT_AUTHORIZED: "sign with the payload's key (key file) from an allowed "
    "commander",
    DenyReason.LOCKED: "another ground station holds the arm; it is freed when that one "
    "releases control or falls silent for LINK_TIMEOUT",
    DenyReason.BUSY: "wait for the running action, or cancel it",
    DenyReason.NOT_READY: "the payload is starting up or stopping; try again",
}


# --- results and telemetry --------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class CommandReply:
    """The final answer to a command that ended ACCEPTED."""

    command: int
    result: CommandResult
    progress: int
    attempts: int
    elapsed_s: float


@dataclass(frozen=True, slots=True)
class CancelReport:
    """What a cancel did: the commands a COMMAND_CANCEL went for, those whose action then
    ended CANCELLED, and the fallback commands sent for the rest with how each ended
    (:data:`CANCEL_FALLBACK`)."""

    commands: tuple[int, ...]
    confirmed: tuple[int, ...]
    fallbacks: tuple[str, ...]

    def describe(self) -> str:
        names = ", ".join(COMMAND_NAMES.get(c, str(c)) for c in self.commands)
        text = f"COMMAND_CANCEL sent for {names}"
        if self.confirmed:
            text += "; CANCELLED: " + ", ".join(COMMAND_NAMES.get(c, str(c))
                                                  for c in self.confirmed)
        if self.fallbacks:
            text += ("; no CANCELLED came back (ArduPilot drops COMMAND_CANCEL), so: "
                     + "; ".join(self.fallbacks))
        return text


@dataclass(frozen=True, slots=True)
class ArmTelemetry:
    """The payload's latest state as the ground sees it. ``force_base_n`` (Fx, Fy, Fz) is the
    estimated tip force in the arm base frame, N. ``perch_state`` is a :class:`PerchState`
    (an int if the payload reports a state this client does not know). ``health`` is the
    payload HEARTBEAT's MAV_STATE (a :class:`Health` where it is one). Ages are seconds since
    the last telemetry / heartbeat arrived (``inf``: never)."""

    force_base_n: tuple[float, float, float]
    fmag_n: float
    contact: bool
    theta_deg: float
    delta_deg: float
    perch_state: PerchState | int
    health: Health | int | None
    system_id: int | None
    component_id: int
    telemetry_age_s: float
    heartbeat_age_s: float
    messages_in: int
    drops: int
    complete: bool = False  # force, angles, |F|, contact and perch state all heard once

    @property
    def perch_state_name(self) -> str:
        s = self.perch_state
        return s.name if isinstance(s, PerchState) else str(s)

    @property
    def health_name(self) -> str:
        h = self.health
        return "unknown" if h is None else h.name if isinstance(h, Health) else str(h)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready, names with units."""
        def num(v: float) -> float | None:
            return v if math.isfinite(v) else None
        return {
            "force_base_n": [num(v) for v in self.force_base_n], "fmag_n": num(self.fmag_n),
            "contact": self.contact, "theta_deg": num(self.theta_deg),
            "delta_deg": num(self.delta_deg), "perch_state": int(self.perch_state),
            "perch_state_name": self.perch_state_name,
            "health": None if self.health is None else int(self.health),
            "health_name": self.health_name, "system_id": self.system_id,
            "component_id": self.component_id,
            "telemetry_age_s": num(self.telemetry_age_s),
            "heartbeat_age_s": num(self.heartbeat_age_s),
            "messages_in": self.messages_in, "drops": self.drops, "complete": self.complete,
        }


def _perch_state(value: float) -> PerchState | int:
    n = int(value) if math.isfinite(value) else -1
    try:
        return PerchState(n)
    except ValueError:
        return n


def _health(value: int) -> Health | int:
    try:
        return Health(value)
    except ValueError:
        return value


def _unit(field_name: str) -> str:
    for suffix, unit in (("_deg", "deg"), ("_mm", "mm"), ("_s", "s"), ("_n", "N")):
        if field_name.endswith(suffix):
            return unit
    return ""


def describe_request(request: CommandRequest) -> str:
    """``ARM_SET_CONFIGURATION theta 30 deg, delta 0 deg, move_time 2 s``: the command in the
    user's units (from the request's field names, which carry them)."""
    command, _params = encode_request(request)
    name = COMMAND_NAMES.get(command, str(command))
    parts = []
    for f in dataclasses.fields(request):
        value = getattr(request, f.name)
        if value is None or f.name == "via_gripper":
            continue
        if isinstance(value, PerchAction | DriveMode):
            parts.append(value.name.lower())
            continue
        unit = _unit(f.name)
        label = f.name.removesuffix(f"_{unit.lower()}") if unit else f.name
        parts.append(f"{label} {value:g} {unit}".rstrip())
    return f"{name} {', '.join(parts)}".rstrip()


def _deny_description(m: Any, reason: int) -> str:
    entry = m.enums.get("ARM_DENY_REASON", {}).get(reason)
    if entry is None:
        return f"reason {reason}"
    return f"{entry.name.removeprefix('ARM_DENY_REASON_')}: {entry.description}".rstrip(". ")


# --- the command protocol ---------------------------------------------------------------------
class CommandExchange:
    """One command in flight, seen from the commander. Pure: the caller feeds ACKs
    (:meth:`on_ack`) and asks :meth:`step` at :meth:`wake_s` whether to send now."""

    def __init__(self, command: int, params: tuple[float, ...], *, timeout_s: float,
                 now_s: float, ack_timeout_s: float = 1.0, retries: int = 3,
                 poll_s: float = 2.0) -> None:
        self.command = command
        self.params = (*(float(v) for v in params), *[0.0] * 7)[:7]
        self.timeout_s = timeout_s
        self.ack_timeout_s = ack_timeout_s
        self.retries = retries
        self.poll_s = poll_s
        self.started_s = now_s
        self.deadline_s = now_s + timeout_s
        self.confirmation = -1  # nothing sent yet
        self.result: CommandResult | None = None
        self.progress = 0
        self.reason = 0
        self.last_ack_s = -math.inf
        self.timed_out = False
        self.superseded = False
        #: MAVLink's COMMAND_ACK names only the command: after a newer one of the same id
        #: from us, the payload's CANCELLED for the older one is indistinguishable from ours.
        #: One CANCELLED is set aside; a genuine one comes back on the next poll.
        self.expect_stray_cancel = False
        self._resend_s = now_s
        self._last_poll_s = -math.inf

    @property
    def final(self) -> bool:
        """A final ACK arrived (anything but IN_PROGRESS)."""
        return self.result is not None and self.result is not CommandResult.IN_PROGRESS

    @property
    def done(self) -> bool:
        return self.final or self.timed_out or self.superseded

    def supersede(self, newer: CommandExchange) -> None:
        """A newer command of the same id from us replaces this one (it ends as superseded;
        the newer one sets the payload's CANCELLED of this one aside)."""
        if not self.done:
            self.superseded = True
            newer.expect_stray_cancel = True

    @property
    def attempts(self) -> int:
        return self.confirmation + 1

    def on_ack(self, result: int, progress: int, reason: int, now_s: float) -> None:
        """A COMMAND_ACK for this command from the payload, addressed to us."""
        if self.final or self.superseded:
            return  # a late re-ACK of a retransmission changes nothing
        if result == CommandResult.CANCELLED and self.expect_stray_cancel:
            self.expect_stray_cancel = False
            return
        try:
            self.result = CommandResult(result)
        except ValueError:
            self.result = CommandResult.FAILED
        self.progress = int(progress)
        self.reason = int(reason)
        self.last_ack_s = now_s

    def step(self, now_s: float) -> bool:
        """True if the command is to be sent now, with :attr:`confirmation`; marks
        :attr:`timed_out` when the time or the retries ran out."""
        if self.done:
            return False
        if now_s >= self.deadline_s:
            self.timed_out = True
            return False
        if self.result is None:  # unanswered: (re)send, confirmation + 1
            if now_s < self._resend_s:
                return False
            if self.confirmation >= self.retries:
                self.timed_out = True
                return False
            self.confirmation += 1
            self._resend_s = now_s + self.ack_timeout_s
            return True
        if (now_s >= self._poll_due_s() and self.confirmation < MAX_CONFIRMATION
                and now_s - self.last_ack_s < DUPLICATE_WINDOW_S - self.poll_s):
            self.confirmation += 1
            self._last_poll_s = now_s
            return True
        return False

    def wake_s(self, now_s: float) -> float:
        """When :meth:`step` may next have something to do (the deadline at the latest)."""
        if self.result is None:
            t = self._resend_s
        else:
            t = self._poll_due_s()
            if t <= now_s:  # polling is over: only the deadline is left
                t = self.deadline_s
        return min(t, self.deadline_s)

    def _poll_due_s(self) -> float:
        return max(self.last_ack_s, self._last_poll_s) + self.poll_s


def command_error(ex: CommandExchange, what: str, who: str, text: str,
                  m: Any) -> CommandError:
    """The error for an exchange that did not end ACCEPTED: ``what`` is the command in the
    user's units, ``who`` the payload's ids, ``text`` its STATUSTEXT about the command, ``m``
    the dialect module (for the ARM_DENY_REASON descriptions)."""
    said = f'; the payload says "{text}"' if text else ""
    if ex.superseded:
        return CommandCancelledError(
            f"{what}: superseded by a newer {COMMAND_NAMES.get(ex.command, ex.command)} from "
            "this ground station", command=ex.command, result=CommandResult.CANCELLED,
            progress=ex.progress)
    if ex.timed_out and ex.result is None:
        return CommandTimeoutError(
            f"{what}: no COMMAND_ACK from {who} after {ex.attempts} attempts "
            f"{ex.ack_timeout_s:g} s apart: is the payload still there?",
            command=ex.command, result=None)
    if ex.timed_out:
        return ActionTimeoutError(
            f"{what}: still in progress ({ex.progress} %) after {ex.timeout_s:g} s; it keeps "
            "running on the payload (cancel stops it)" + said,
            command=ex.command, result=ex.result, text=text, progress=ex.progress)
    result = ex.result
    assert result is not None
    try:
        reason = DenyReason(ex.reason)
    except ValueError:
        reason = DenyReason.NONE
    message = f"{what}: {result.name}"
    if ex.reason:
        message += f" ({_deny_description(m, ex.reason)})"
    message += said
    if reason in _HINTS:
        message += f" ({_HINTS[reason]})"
    return _RESULT_ERRORS.get(result, CommandError)(
        message, command=ex.command, result=result, reason=reason, text=text,
        progress=ex.progress)


# --- telemetry ----------------------------------------------------------------------------------
class TelemetryDecoder:
    """The payload's telemetry messages (ARM_STATUS, DEBUG_VECT ``ARM_FORCE``, the
    NAMED_VALUE_FLOATs, HEARTBEAT) into its latest state. Feed only messages from the payload."""

    def __init__(self) -> None:
        self.force_base_n = (math.nan, math.nan, math.nan)
        self.fmag_n = math.nan
        self.contact = False
        self.theta_deg = math.nan
        self.delta_deg = math.nan
        self.perch_state: PerchState | int = PerchState.IDLE
        self.health: Health | int | None = None
        self.telemetry_s = -math.inf
        self.heartbeat_s = -math.inf
        self.updates = 0
        self._heard: set[str] = set()

    def feed(self, msg: Any, now_s: float) -> bool:
        """True if ``msg`` changed the telemetry (a heartbeat updates health only)."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self.heartbeat_s = now_s
            self.health = _health(msg.system_status)
            return False
        if kind == "ARM_STATUS":
            self.force_base_n = (float(msg.force[0]), float(msg.force[1]), float(msg.force[2]))
            self.theta_deg, self.delta_deg, self.fmag_n = msg.theta, msg.delta, msg.fmag
            self.contact = bool(msg.contact)
            self.perch_state = _perch_state(msg.perch_state)
            self._heard |= _TELEMETRY_PARTS
        elif kind == "DEBUG_VECT" and msg.name == FORCE_VECT_NAME:
            self.force_base_n = (msg.x, msg.y, msg.z)
            self._heard.add(FORCE_VECT_NAME)
        elif kind == "NAMED_VALUE_FLOAT" and msg.name in _TELEMETRY_PARTS:
            name, v = msg.name, float(msg.value)
            if name == NVF_THETA:
                self.theta_deg = v
            elif name == NVF_DELTA:
                self.delta_deg = v
            elif name == NVF_FMAG:
                self.fmag_n = v
            elif name == NVF_CONTACT:
                self.contact = v >= 0.5
            else:
                self.perch_state = _perch_state(v)
            self._heard.add(name)
        else:
            return False
        self.telemetry_s = now_s
        self.updates += 1
        return True

    def snapshot(self, now_s: float, ids: tuple[int, int] | None, messages_in: int = 0,
                 drops: int = 0) -> ArmTelemetry:
        return ArmTelemetry(
            force_base_n=self.force_base_n, fmag_n=self.fmag_n, contact=self.contact,
            theta_deg=self.theta_deg, delta_deg=self.delta_deg, perch_state=self.perch_state,
            health=self.health, system_id=ids[0] if ids else None,
            component_id=ids[1] if ids else PAYLOAD_COMPONENT_ID,
            telemetry_age_s=now_s - self.telemetry_s, heartbeat_age_s=now_s - self.heartbeat_s,
            messages_in=messages_in, drops=drops, complete=self._heard >= _TELEMETRY_PARTS)


@dataclass(slots=True)
class StatusTexts:
    """STATUSTEXT of the payload, chunks reassembled (MAVLink 2 id / chunk_seq)."""

    done: deque[tuple[float, int, str]] = dataclasses.field(
        default_factory=lambda: deque(maxlen=64))
    partial: dict[int, list[str]] = dataclasses.field(default_factory=dict)
    count: int = 0

    def add(self, now_s: float, severity: int, text: str, chunk_id: int, seq: int) -> None:
        if chunk_id == 0:
            self._emit(now_s, severity, text)
            return
        parts = self.partial.setdefault(chunk_id, [])
        if seq != len(parts):  # a lost chunk: keep what came, in order
            parts.append("…")
        parts.append(text)
        if len(text.encode("utf-8")) < 50:
            self._emit(now_s, severity, "".join(self.partial.pop(chunk_id)))

    def _emit(self, now_s: float, severity: int, text: str) -> None:
        self.done.append((now_s, severity, text))
        self.count += 1

    def since(self, count: int) -> list[tuple[float, int, str]]:
        """The texts that arrived after the ``count``-th (oldest first)."""
        n = max(0, min(len(self.done), self.count - count))
        return list(self.done)[len(self.done) - n:]

    def about(self, command: int, since: int) -> str:
        """The payload's latest warning (or worse) about ``command`` after text number
        ``since`` ("" if none): it starts them with the command's name. Its INFO texts
        ("ARM_SET_CONFIGURATION: done") are no explanation of a failure."""
        name = COMMAND_NAMES.get(command, str(command))
        return next((t for _s, sev, t in reversed(self.since(since))
                     if sev <= SEVERITY_WARNING and t.startswith(name)), "")


def text_of(msg: Any) -> str:
    """STATUSTEXT.text as a str."""
    raw = msg.text
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("utf-8", errors="replace")
    return str(raw).split("\x00", 1)[0]


def param_name_of(msg: Any) -> str:
    """PARAM_VALUE.param_id as a str."""
    raw = msg.param_id
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


def param_value_of(msg: Any) -> tuple[str, float]:
    """A PARAM_VALUE's (name, value): the payload's INT32 parameters travel byte-wise in the
    float (its own :func:`~mavlink_bridge.params.decode_param_set` rule)."""
    name = param_name_of(msg)
    spec = _SPECS.get(name)
    if spec is not None and spec.type is ParamType.INT32:
        return name, decode_param_set(spec, msg.param_value, msg.param_type)
    return name, float(msg.param_value)


_SPECS: dict[str, ParamSpec] = {s.name: s for s in PARAM_TABLE}


def param_spec(name: str) -> ParamSpec:
    """The payload's parameter of that name (from its own table)."""
    try:
        return _SPECS[name.upper()]
    except KeyError:
        raise UnknownParamError(f"the payload has no parameter {name!r} (it has "
                                f"{', '.join(_SPECS)})") from None


#: What a complete snapshot has heard (ARM_STATUS carries all of it at once).
_TELEMETRY_PARTS = frozenset({FORCE_VECT_NAME, NVF_THETA, NVF_DELTA, NVF_FMAG, NVF_CONTACT,
                              NVF_PERCH_STATE})
