"""The ground side: a client of the payload for ground-station scripts and tools.

:class:`PayloadClient` talks to component 191 over any link the payload's own
:class:`~mavlink_bridge.link.MavLink` opens (``udpin:``, ``udpout:``, ``tcp:``, a serial
device), directly or through an autopilot or a router, and speaks the payload's own codec:
command ids and request types from :mod:`mavlink_bridge.commands` / :mod:`mavlink_bridge.api`,
the parameter table from :mod:`mavlink_bridge.params`, telemetry names from
:mod:`mavlink_bridge.telemetry`, perch states from :mod:`payload_app.perch`, signing from
:mod:`mavlink_bridge.security`. Nothing here re-types a number the payload defines.

Threads: one I/O thread owns the link (pymavlink has no locking): it sends our GCS heartbeat
at 1 Hz (an autopilot forwards broadcasts only to links it has heard from), reads everything,
keeps the latest telemetry and hands COMMAND_ACK / PARAM_VALUE / STATUSTEXT to the calls
waiting for them. Calls are blocking and may come from any thread.

The command protocol, as the payload implements it (README, "Commands"): every attempt gets
one COMMAND_ACK; with no ACK within ``ack_timeout_s`` the command is sent again with
``confirmation`` incremented (the payload re-ACKs a retransmission and never runs it twice);
a long action answers IN_PROGRESS with a progress and ends with one final ACK. While an action
runs and the payload is silent for ``poll_s``, the client sends the same retransmission again:
the payload answers it with the current state, so a lost final ACK is recovered. It stops
polling before the payload could have forgotten the command (``DUPLICATE_WINDOW_S``), so a
poll can never start an action a second time. Every failure is its own exception type (below),
with a message in the user's units.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import select
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mavlink_bridge.api import (
    CommandRequest,
    CommandResult,
    DenyReason,
    DriveMode,
    Health,
    ModeRequest,
    PerchAction,
    PerchRequest,
    SetConfigurationRequest,
    SetTipPositionRequest,
    TareRequest,
)
from mavlink_bridge.commands import (
    CMD_ARM_CONTROL,
    COMMAND_NAMES,
    DUPLICATE_WINDOW_S,
    MOTION_COMMANDS,
    encode_request,
)
from mavlink_bridge.link import MavLink
from mavlink_bridge.params import (
    PARAM_TABLE,
    ParamSpec,
    ParamType,
    UnknownParamError,
    decode_param_set,
    encode_param_value,
)
from mavlink_bridge.security import Security, load_key
from mavlink_bridge.telemetry import (
    FORCE_VECT_NAME,
    NVF_CONTACT,
    NVF_DELTA,
    NVF_FMAG,
    NVF_PERCH_STATE,
    NVF_THETA,
)
from payload_app.perch import PerchState

__all__ = [
    "DEFAULT_URL", "ActionTimeoutError", "ArmTelemetry", "CommandCancelledError",
    "CommandDeniedError", "CommandError", "CommandFailedError", "CommandReply",
    "CommandTemporarilyRejectedError", "CommandTimeoutError", "CommandUnsupportedError",
    "ParamRejectedError", "ParamTimeoutError", "PayloadClient", "PayloadClientError",
    "PayloadLinkError", "PayloadNotFoundError",
]

#: Where a ground station listens by default (the demo and MAVProxy's convention).
DEFAULT_URL = "udpin:0.0.0.0:14550"
PAYLOAD_COMPONENT_ID = 191
GCS_IDS = (255, 190)  # MAVProxy's/QGC's usual system id, MAV_COMP_ID_MISSIONPLANNER
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
MAX_CONFIRMATION = 255  # COMMAND_LONG.confirmation is uint8
PAYLOAD_SWITCH_S = 3.0  # silence after which another system's component 191 is followed


# --- errors -----------------------------------------------------------------------------------
class PayloadClientError(RuntimeError):
    """Base class of the client's errors."""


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


# --- protocol state ---------------------------------------------------------------------------
@dataclass(slots=True)
class _Exchange:
    """One command in flight, updated by the I/O thread from its ACKs."""

    command: int
    params: tuple[float, ...]
    confirmation: int = 0
    result: CommandResult | None = None
    progress: int = 0
    reason: int = 0
    last_ack_s: float = -math.inf
    acks: int = 0


@dataclass(slots=True)
class _Texts:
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


def _text_of(msg: Any) -> str:
    raw = msg.text
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("utf-8", errors="replace")
    return str(raw).split("\x00", 1)[0]


def _param_name(msg: Any) -> str:
    raw = msg.param_id
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


_SPECS: dict[str, ParamSpec] = {s.name: s for s in PARAM_TABLE}


def param_spec(name: str) -> ParamSpec:
    """The payload's parameter of that name (from its own table)."""
    try:
        return _SPECS[name.upper()]
    except KeyError:
        raise UnknownParamError(f"the payload has no parameter {name!r} (it has "
                                f"{', '.join(_SPECS)})") from None


class PayloadClient:
    """A ground-side client of the continuum-arm payload (component 191).

    ::

        with PayloadClient("udpin:0.0.0.0:14550", key_file=None) as arm:
            arm.connect(timeout_s=10)
            arm.set_configuration(theta_deg=30, delta_deg=0, move_time_s=2)
            arm.perch(threshold_n=0.3, approach_theta_deg=30,
                      on_progress=lambda pct: print(pct, "%"))
            print(arm.telemetry().fmag_n)
            arm.release()
    """

    def __init__(
        self,
        url: str = DEFAULT_URL,
        *,
        baud: int = 57600,
        key_file: str | Path | None = None,
        source_system: int = GCS_IDS[0],
        source_component: int = GCS_IDS[1],
        target_system: int | None = None,
        ack_timeout_s: float = 1.0,
        retries: int = 3,
        poll_s: float = 2.0,
        heartbeat_hz: float = 1.0,
        tlog_path: Path | None = None,
    ) -> None:
        self._link = MavLink(url, baud=baud, source_system=source_system,
                             source_component=source_component, tlog_path=tlog_path)
        self._m = self._link.module
        self._security: Security | None = None
        if key_file is not None:
            self._security = Security(key=load_key(Path(key_file)))
            self._security.apply(self._link.mav)
        self.url = url
        self.source = (source_system, source_component)
        self._want_system = target_system
        self.ack_timeout_s = ack_timeout_s
        self.retries = retries
        self.poll_s = poll_s
        self._heartbeat_period_s = 1.0 / heartbeat_hz
        self._cond = threading.Condition()
        self._outbox: deque[Any] = deque()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._io_error = ""
        # state below is written by the I/O thread under _cond
        self._payload: tuple[int, int] | None = None
        self._heartbeat_s = -math.inf
        self._health: Health | int | None = None
        self._telemetry_s = -math.inf
        self._force = (math.nan, math.nan, math.nan)
        self._fmag = math.nan
        self._contact = False
        self._theta = math.nan
        self._delta = math.nan
        self._perch: PerchState | int = PerchState.IDLE
        self._updates = 0
        self._heard: set[str] = set()  # which of _TELEMETRY_PARTS have arrived
        self._exchanges: dict[int, _Exchange] = {}
        self._params: dict[str, tuple[float, int, int, float]] = {}  # value, index, count, t
        self._param_updates = 0
        self._texts = _Texts()
        self._listeners: list[Callable[[ArmTelemetry], None]] = []

    # --- lifetime ---------------------------------------------------------------------------
    def __enter__(self) -> PayloadClient:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Open the link and start the I/O thread (``connect`` does it if needed)."""
        if self._thread is not None:
            return
        if not self._link.open():
            raise PayloadLinkError(f"{self._link.last_error}: check the connection URL "
                                   "(udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or "
                                   "a serial device)")
        self._thread = threading.Thread(target=self._run, name="payload-client-io",
                                        daemon=True)
        self._thread.start()

    def connect(self, timeout_s: float = 10.0) -> tuple[int, int]:
        """Open the link and wait for the payload's heartbeat; returns its (system, component).
        Raises :class:`PayloadNotFoundError` if none arrives within ``timeout_s``."""
        self.open()
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._payload is None:
                self._check_io()
                left = deadline - time.monotonic()
                if left <= 0:
                    who = (f"system {self._want_system}, component {PAYLOAD_COMPONENT_ID}"
                           if self._want_system else f"component {PAYLOAD_COMPONENT_ID}")
                    raise PayloadNotFoundError(
                        f"no heartbeat of the payload ({who}) on {self.url} within "
                        f"{timeout_s:g} s: is the payload running, and does this link reach "
                        "it (an autopilot forwards it to the GCS links it has heard from)?")
                self._cond.wait(min(left, 0.1))
            return self._payload

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._link.close()
        self._wake_r.close()
        self._wake_w.close()

    @property
    def payload_ids(self) -> tuple[int, int] | None:
        with self._cond:
            return self._payload

    # --- typed commands -----------------------------------------------------------------------
    def set_configuration(self, theta_deg: float, delta_deg: float, move_time_s: float, *,
                          timeout_s: float | None = None,
                          on_progress: Callable[[int], None] | None = None) -> CommandReply:
        """ARM_SET_CONFIGURATION; returns when the arm got there (final ACK)."""
        return self.execute(SetConfigurationRequest(theta_deg, delta_deg, move_time_s),
                            timeout_s=timeout_s if timeout_s is not None else move_time_s + 15.0,
                            on_progress=on_progress)

    def tip_position(self, x_mm: float, y_mm: float, z_mm: float, move_time_s: float, *,
                     timeout_s: float | None = None,
                     on_progress: Callable[[int], None] | None = None) -> CommandReply:
        """ARM_SET_TIP_POSITION (arm base frame, mm)."""
        return self.execute(SetTipPositionRequest(x_mm, y_mm, z_mm, move_time_s),
                            timeout_s=timeout_s if timeout_s is not None else move_time_s + 15.0,
                            on_progress=on_progress)

    def perch(self, threshold_n: float | None = None, approach_theta_deg: float | None = None,
              approach_delta_deg: float | None = None, *, timeout_s: float = 180.0,
              on_progress: Callable[[int], None] | None = None) -> CommandReply:
        """ARM_PERCH start; returns once PERCHED. A value left out is the payload's own
        default (its PERCH_CONT_THR, PERCH_APPR_TH, PERCH_APPR_DL parameters, read first)."""
        if threshold_n is None:
            threshold_n = self.param_get("PERCH_CONT_THR")
        if approach_theta_deg is None:
            approach_theta_deg = self.param_get("PERCH_APPR_TH")
        if approach_delta_deg is None:
            approach_delta_deg = self.param_get("PERCH_APPR_DL")
        return self.execute(PerchRequest(PerchAction.START, threshold_n, approach_theta_deg,
                                         approach_delta_deg),
                            timeout_s=timeout_s, on_progress=on_progress)

    def release(self, *, timeout_s: float = 60.0,
                on_progress: Callable[[int], None] | None = None) -> CommandReply:
        """ARM_PERCH release; returns once stowed (IDLE)."""
        return self.execute(PerchRequest(PerchAction.RELEASE), timeout_s=timeout_s,
                            on_progress=on_progress)

    def abort(self, *, timeout_s: float = 10.0) -> CommandReply:
        """ARM_PERCH abort (the payload's abort action, then IDLE)."""
        return self.execute(PerchRequest(PerchAction.ABORT), timeout_s=timeout_s)

    def tare(self, *, timeout_s: float = 15.0) -> CommandReply:
        """ARM_TARE: zero the force estimate (the arm must be unloaded)."""
        return self.execute(TareRequest(), timeout_s=timeout_s)

    def mode(self, mode: DriveMode | str, *, timeout_s: float = 30.0,
             on_progress: Callable[[int], None] | None = None) -> CommandReply:
        """ARM_MODE: ``"limp"`` (torque off), ``"hold"`` or ``"stow"`` (or a DriveMode)."""
        if isinstance(mode, str):
            try:
                mode = DriveMode[mode.upper()]
            except KeyError:
                raise ValueError(f"mode {mode!r}: use one of "
                                 f"{', '.join(m.name.lower() for m in DriveMode)}") from None
        return self.execute(ModeRequest(mode), timeout_s=timeout_s, on_progress=on_progress)

    def take_control(self, *, timeout_s: float = 5.0) -> CommandReply:
        """ARM_CONTROL 1: hold the arm's control lock (motion commands take it implicitly)."""
        return self.command(CMD_ARM_CONTROL, (1.0,), timeout_s=timeout_s)

    def release_control(self, *, timeout_s: float = 5.0) -> CommandReply:
        """ARM_CONTROL 0: let other ground stations command the arm."""
        return self.command(CMD_ARM_CONTROL, (0.0,), timeout_s=timeout_s)

    def execute(self, request: CommandRequest, *, timeout_s: float,
                on_progress: Callable[[int], None] | None = None) -> CommandReply:
        """Send one of the payload's command requests (the bridge's own types) and wait for
        its final result."""
        command, params = encode_request(request)
        return self.command(command, params, timeout_s=timeout_s, on_progress=on_progress,
                            what=describe_request(request))

    # --- the command protocol ---------------------------------------------------------------
    def command(self, command: int, params: Sequence[float], *, timeout_s: float,
                on_progress: Callable[[int], None] | None = None,
                what: str | None = None) -> CommandReply:
        """COMMAND_LONG to the payload with retries, progress and a final result. Returns on
        ACCEPTED; raises one of the :class:`CommandError` types otherwise."""
        target = self._require_payload()
        p = (*(float(v) for v in params), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)[:7]
        what = what or COMMAND_NAMES.get(command, f"command {command}")
        t0 = time.monotonic()
        ex = _Exchange(command, p)
        with self._cond:
            texts_before = self._texts.count
            self._exchanges[command] = ex
        try:
            self._send_command(target, ex)
            self._wait_final(target, ex, what, t0 + timeout_s, timeout_s, texts_before,
                             on_progress)
        finally:
            with self._cond:
                if self._exchanges.get(command) is ex:
                    del self._exchanges[command]
        elapsed = time.monotonic() - t0
        assert ex.result is not None
        if ex.result is CommandResult.ACCEPTED:
            return CommandReply(command, ex.result, ex.progress, ex.confirmation + 1, elapsed)
        raise self._rejection(ex, what, texts_before)

    def _wait_final(self, target: tuple[int, int], ex: _Exchange, what: str, deadline: float,
                    timeout_s: float, texts_before: int,
                    on_progress: Callable[[int], None] | None) -> None:
        """Until the final ACK: retransmit while unanswered, poll while IN_PROGRESS."""
        resend_at = time.monotonic() + self.ack_timeout_s
        last_poll_s = -math.inf
        seen_progress = -1
        with self._cond:
            while True:
                self._check_io()
                now = time.monotonic()
                if ex.result is not None and ex.result is not CommandResult.IN_PROGRESS:
                    return
                if now >= deadline:
                    raise self._timeout(ex, what, timeout_s, texts_before)
                if ex.result is None:  # unanswered: retransmit, confirmation + 1
                    if now >= resend_at:
                        if ex.confirmation >= self.retries:
                            raise self._timeout(ex, what, timeout_s, texts_before)
                        ex.confirmation += 1
                        self._send_command(target, ex)
                        resend_at = now + self.ack_timeout_s
                    wake = resend_at
                else:  # IN_PROGRESS
                    if ex.progress != seen_progress:
                        seen_progress = ex.progress
                        if on_progress is not None:
                            self._cond.release()
                            try:
                                on_progress(ex.progress)
                            finally:
                                self._cond.acquire()
                    quiet_since = max(ex.last_ack_s, last_poll_s)
                    wake = quiet_since + self.poll_s
                    # poll only while the payload surely still remembers the command (it
                    # forgets a finished one DUPLICATE_WINDOW_S after its final ACK, and the
                    # finish is no earlier than the last ACK heard): never a second run
                    if (now >= wake and ex.confirmation < MAX_CONFIRMATION
                            and now - ex.last_ack_s < DUPLICATE_WINDOW_S - self.poll_s):
                        ex.confirmation += 1
                        self._send_command(target, ex)
                        last_poll_s = now
                        wake = now + self.poll_s
                    elif now >= wake:
                        wake = deadline
                self._cond.wait(max(0.01, min(wake, deadline) - now))

    def cancel(self, command: int | None = None) -> list[int]:
        """COMMAND_CANCEL for ``command`` (default: each of this client's commands in
        flight, else every long command of the payload). The action ends with ACK CANCELLED
        to the commander that started it: the same system/component ids as ours. The cancel
        itself gets no ACK. Returns the command ids a cancel was sent for."""
        target = self._require_payload()
        with self._cond:
            running = list(self._exchanges)
        if command is not None:
            ids = [command]
        elif running:
            ids = running
        else:
            ids = sorted(MOTION_COMMANDS)
        for c in ids:
            self._post(self._m.MAVLink_command_cancel_message(target[0], target[1], c))
        return ids

    def _send_command(self, target: tuple[int, int], ex: _Exchange) -> None:
        self._post(self._m.MAVLink_command_long_message(
            target[0], target[1], ex.command, ex.confirmation, *ex.params))

    def _timeout(self, ex: _Exchange, what: str, timeout_s: float,
                 texts_before: int) -> CommandError:
        who = self._who()
        if ex.result is None:
            return CommandTimeoutError(
                f"{what}: no COMMAND_ACK from {who} after {ex.confirmation + 1} attempts "
                f"{self.ack_timeout_s:g} s apart: is the payload still there?",
                command=ex.command, result=None)
        text = self._payload_text(ex.command, texts_before)
        return ActionTimeoutError(
            f"{what}: still in progress ({ex.progress} %) after {timeout_s:g} s; it keeps "
            "running on the payload (cancel stops it)" + (f"; payload: {text}" if text else ""),
            command=ex.command, result=ex.result, text=text, progress=ex.progress)

    def _rejection(self, ex: _Exchange, what: str, texts_before: int) -> CommandError:
        result = ex.result
        assert result is not None
        # the payload explains a denial in a STATUSTEXT sent just after the ACK
        end = time.monotonic() + 0.5
        with self._cond:
            text = self._payload_text(ex.command, texts_before)
            while not text and time.monotonic() < end:
                self._cond.wait(0.05)
                text = self._payload_text(ex.command, texts_before)
        try:
            reason = DenyReason(ex.reason)
        except ValueError:
            reason = DenyReason.NONE
        message = f"{what}: {result.name}"
        if ex.reason:
            message += f" ({_deny_description(self._m, ex.reason)})"
        if text:
            message += f'; the payload says "{text}"'
        if reason in _HINTS:
            message += f" ({_HINTS[reason]})"
        return _RESULT_ERRORS.get(result, CommandError)(
            message, command=ex.command, result=result, reason=reason, text=text,
            progress=ex.progress)

    def _payload_text(self, command: int, since: int) -> str:
        """The payload's latest STATUSTEXT about ``command`` since text number ``since``."""
        name = COMMAND_NAMES.get(command, str(command))
        new = list(self._texts.done)[max(0, len(self._texts.done)
                                         - (self._texts.count - since)):]
        for _t, _sev, text in reversed(new):
            if text.startswith(name):
                return text
        return ""

    # --- parameters -------------------------------------------------------------------------
    def param_get(self, name: str, *, timeout_s: float = 3.0) -> float:
        """One parameter's value (PARAM_REQUEST_READ; INT32 values decoded byte-wise)."""
        spec = param_spec(name)
        target = self._require_payload()
        t_sent = time.monotonic()
        for _ in range(max(1, self.retries)):
            self._post(self._m.MAVLink_param_request_read_message(
                target[0], target[1], spec.name.encode("ascii"), -1))
            got = self._wait_param(spec.name, t_sent, timeout_s / max(1, self.retries))
            if got is not None:
                return got
        raise ParamTimeoutError(f"no PARAM_VALUE for {spec.name} from {self._who()} within "
                                f"{timeout_s:g} s")

    def param_set(self, name: str, value: float, *, timeout_s: float = 3.0) -> float:
        """Set a parameter; returns the value in force. Checks the name and range against
        the payload's table first (:class:`~mavlink_bridge.params.ParamRangeError`), raises
        :class:`ParamRejectedError` if the payload kept another value and
        :class:`ParamTimeoutError` if it did not answer (an unsigned or unauthorised set
        gets no answer)."""
        spec = param_spec(name)
        checked = spec.check(value)
        target = self._require_payload()
        texts_before = self._texts.count
        t_sent = time.monotonic()
        got: float | None = None
        for _ in range(max(1, self.retries)):
            self._post(self._m.MAVLink_param_set_message(
                target[0], target[1], spec.name.encode("ascii"),
                encode_param_value(spec, checked), int(spec.type)))
            got = self._wait_param(spec.name, t_sent, timeout_s / max(1, self.retries))
            if got is not None:
                break
        if got is None:
            raise ParamTimeoutError(
                f"no PARAM_VALUE for {spec.name} from {self._who()} within {timeout_s:g} s "
                "after PARAM_SET: a payload with signing on ignores an unsigned set or one "
                "from a commander it does not allow")
        if not _same_float32(got, checked):
            with self._cond:
                end = time.monotonic() + 0.5
                text = self._param_text(texts_before)
                while not text and time.monotonic() < end:
                    self._cond.wait(0.05)
                    text = self._param_text(texts_before)
            raise ParamRejectedError(
                f"{spec.name} = {_with_unit(checked, spec.unit)}: the payload kept "
                f"{_with_unit(got, spec.unit)}" + (f" ({text})" if text else ""),
                name=spec.name, value_in_force=got)
        return got

    def params(self, *, timeout_s: float = 5.0) -> dict[str, float]:
        """Every parameter (PARAM_REQUEST_LIST; the missing ones asked by index)."""
        target = self._require_payload()
        t_sent = time.monotonic()
        self._post(self._m.MAVLink_param_request_list_message(target[0], target[1]))
        deadline = t_sent + timeout_s
        quiet_s = 0.5
        with self._cond:
            while True:
                fresh = {k: v for k, v in self._params.items() if v[3] >= t_sent}
                count = max((v[2] for v in fresh.values()), default=len(PARAM_TABLE))
                if fresh and len(fresh) >= count:
                    break
                last = max((v[3] for v in fresh.values()), default=t_sent)
                now = time.monotonic()
                if now >= deadline:
                    missing = sorted({s.name for s in PARAM_TABLE} - set(fresh))
                    raise ParamTimeoutError(
                        f"only {len(fresh)} of {count} parameters from {self._who()} within "
                        f"{timeout_s:g} s" + (f" (missing {', '.join(missing)})"
                                               if missing else ""))
                if now - last >= quiet_s:  # ask for the missing ones by index
                    have = {v[1] for v in fresh.values()}
                    for index in range(count):
                        if index not in have:
                            self._post(self._m.MAVLink_param_request_read_message(
                                target[0], target[1], b"", index))
                    quiet_s += 0.5
                self._cond.wait(0.05)
            ordered = sorted(fresh.items(), key=lambda kv: kv[1][1])
        return {k: v[0] for k, v in ordered}

    def _wait_param(self, name: str, since_s: float, timeout_s: float) -> float | None:
        end = time.monotonic() + timeout_s
        with self._cond:
            while True:
                self._check_io()
                got = self._params.get(name)
                if got is not None and got[3] >= since_s:
                    return got[0]
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(min(left, 0.1))

    def _param_text(self, since: int) -> str:
        new = list(self._texts.done)[max(0, len(self._texts.done)
                                         - (self._texts.count - since)):]
        return next((t for _s, _v, t in reversed(new) if t.startswith("param")), "")

    # --- telemetry ----------------------------------------------------------------------------
    def telemetry(self) -> ArmTelemetry:
        """The latest state (NaN where nothing was heard yet)."""
        with self._cond:
            return self._snapshot(time.monotonic())

    def wait_telemetry(self, timeout_s: float = 5.0,
                       pred: Callable[[ArmTelemetry], bool] | None = None) -> ArmTelemetry:
        """The next telemetry update (that satisfies ``pred``); TimeoutError otherwise."""
        end = time.monotonic() + timeout_s
        with self._cond:
            seen = self._updates
            while True:
                self._check_io()
                if self._updates != seen:
                    seen = self._updates
                    snap = self._snapshot(time.monotonic())
                    if pred is None or pred(snap):
                        return snap
                left = end - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no telemetry update from {self._who()} within "
                                       f"{timeout_s:g} s")
                self._cond.wait(min(left, 0.1))

    def stream(self, duration_s: float = math.inf, *,
               period_s: float = 0.0) -> Iterator[ArmTelemetry]:
        """Snapshots as telemetry arrives (at most one per ``period_s``), for ``duration_s``.
        Ends early if the link's I/O stops."""
        end = time.monotonic() + duration_s
        next_s = 0.0
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            try:
                snap = self.wait_telemetry(min(left, 1.0))
            except TimeoutError:
                continue
            if time.monotonic() >= next_s:
                next_s = time.monotonic() + period_s
                yield snap

    def on_telemetry(self, callback: Callable[[ArmTelemetry], None]) -> None:
        """Call ``callback`` (on the I/O thread: return quickly) with every update."""
        with self._cond:
            self._listeners.append(callback)

    def texts(self, since_s: float = -math.inf) -> list[tuple[float, int, str]]:
        """The payload's STATUSTEXTs (monotonic time, MAV_SEVERITY, text), oldest first."""
        with self._cond:
            return [t for t in self._texts.done if t[0] >= since_s]

    def _snapshot(self, now_s: float) -> ArmTelemetry:
        comp = self._payload[1] if self._payload else PAYLOAD_COMPONENT_ID
        c = self._link.counters
        return ArmTelemetry(
            force_base_n=self._force, fmag_n=self._fmag, contact=self._contact,
            theta_deg=self._theta, delta_deg=self._delta, perch_state=self._perch,
            health=self._health, system_id=self._payload[0] if self._payload else None,
            component_id=comp, telemetry_age_s=now_s - self._telemetry_s,
            heartbeat_age_s=now_s - self._heartbeat_s, messages_in=c.messages_in,
            drops=c.drops, complete=self._heard >= _TELEMETRY_PARTS)

    # --- I/O thread -----------------------------------------------------------------------
    def _post(self, msg: Any) -> None:
        with self._cond:
            self._outbox.append(msg)
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")

    def _require_payload(self) -> tuple[int, int]:
        with self._cond:
            self._check_io()
            if self._payload is None:
                raise PayloadNotFoundError("not connected: call connect() first")
            return self._payload

    def _check_io(self) -> None:
        if self._io_error:
            raise PayloadLinkError(self._io_error)
        if self._thread is None:
            raise PayloadLinkError("the client is not open (call connect())")

    def _who(self) -> str:
        ids = self._payload
        return f"{ids[0]}:{ids[1]}" if ids else f"component {PAYLOAD_COMPONENT_ID}"

    def _run(self) -> None:
        next_hb = 0.0
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if not self._link.maintain():
                    self._stop.wait(0.1)
                    continue
                if now >= next_hb:
                    next_hb = now + self._heartbeat_period_s
                    self._link.send(self._m.MAVLink_heartbeat_message(
                        MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3))
                while True:
                    with self._cond:
                        msg = self._outbox.popleft() if self._outbox else None
                    if msg is None:
                        break
                    self._link.send(msg)
                fds: list[Any] = [self._wake_r]
                fd = self._link.fileno()
                if fd is not None:
                    fds.append(fd)
                wait_s = max(0.0, min(0.05, next_hb - time.monotonic()))
                ready, _, _ = select.select(fds, [], [], wait_s)
                if self._wake_r in ready:
                    with contextlib.suppress(BlockingIOError):
                        self._wake_r.recv(4096)
                for m in self._link.receive():
                    self._on_message(m)
            with self._cond:  # closing: what was posted last (a cancel) still goes out
                pending, self._outbox = list(self._outbox), deque()
            for msg in pending:
                self._link.send(msg)
        except Exception as exc:  # the I/O thread ends: every waiting call is told why
            with self._cond:
                self._io_error = f"link {self.url} stopped: {exc}"
                self._cond.notify_all()
        if self._security is not None:
            with contextlib.suppress(OSError):
                self._security.persist_timestamp()

    def _on_message(self, msg: Any) -> None:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        now = time.monotonic()
        listeners: list[Callable[[ArmTelemetry], None]] = []
        snap: ArmTelemetry | None = None
        with self._cond:
            if kind == "HEARTBEAT" and src[1] == PAYLOAD_COMPONENT_ID and (
                    self._want_system is None or src[0] == self._want_system):
                if self._payload is None or (
                        src != self._payload and now - self._heartbeat_s > PAYLOAD_SWITCH_S):
                    # the first payload heard; another system's 191 only once the first one
                    # fell silent (with system_id "auto" the payload changes its id once it
                    # has heard the autopilot)
                    self._payload = src
                elif src != self._payload:
                    return
                self._heartbeat_s = now
                self._health = _health(msg.system_status)
                self._cond.notify_all()
                return
            if src != self._payload:
                return
            if kind == "COMMAND_ACK":
                self._on_ack(msg, now)
            elif kind == "PARAM_VALUE":
                name = _param_name(msg)
                spec = _SPECS.get(name)
                value = (decode_param_set(spec, msg.param_value, msg.param_type)
                         if spec is not None and spec.type is ParamType.INT32
                         else float(msg.param_value))
                self._params[name] = (value, msg.param_index, msg.param_count, now)
            elif kind == "STATUSTEXT":
                self._texts.add(now, msg.severity, _text_of(msg), getattr(msg, "id", 0),
                                getattr(msg, "chunk_seq", 0))
            elif self._on_telemetry_message(kind, msg):
                self._telemetry_s = now
                self._updates += 1
                listeners = list(self._listeners)
                if listeners:
                    snap = self._snapshot(now)
            else:
                return
            self._cond.notify_all()
        for cb in listeners:
            assert snap is not None
            with contextlib.suppress(Exception):
                cb(snap)

    def _on_ack(self, msg: Any, now: float) -> None:
        if msg.target_system not in (0, self.source[0]) or \
                msg.target_component not in (0, self.source[1]):
            return
        ex = self._exchanges.get(msg.command)
        if ex is None:
            return
        try:
            ex.result = CommandResult(msg.result)
        except ValueError:
            ex.result = CommandResult.FAILED
        ex.progress = int(msg.progress)
        ex.reason = int(msg.result_param2)
        ex.last_ack_s = now
        ex.acks += 1

    def _on_telemetry_message(self, kind: str, msg: Any) -> bool:
        if kind == "ARM_STATUS":
            self._force = tuple(float(v) for v in msg.force)  # type: ignore[assignment]
            self._theta, self._delta, self._fmag = msg.theta, msg.delta, msg.fmag
            self._contact = bool(msg.contact)
            self._perch = _perch_state(msg.perch_state)
            self._heard |= _TELEMETRY_PARTS
            return True
        if kind == "DEBUG_VECT" and msg.name == FORCE_VECT_NAME:
            self._force = (msg.x, msg.y, msg.z)
            self._heard.add(FORCE_VECT_NAME)
            return True
        if kind == "NAMED_VALUE_FLOAT":
            self._heard.add(msg.name)
            name, v = msg.name, float(msg.value)
            if name == NVF_THETA:
                self._theta = v
            elif name == NVF_DELTA:
                self._delta = v
            elif name == NVF_FMAG:
                self._fmag = v
            elif name == NVF_CONTACT:
                self._contact = v >= 0.5
            elif name == NVF_PERCH_STATE:
                self._perch = _perch_state(v)
            else:
                return False
            return True
        return False


#: What a complete snapshot has heard (ARM_STATUS carries all of it at once).
_TELEMETRY_PARTS = frozenset({FORCE_VECT_NAME, NVF_THETA, NVF_DELTA, NVF_FMAG, NVF_CONTACT,
                              NVF_PERCH_STATE})


def _with_unit(value: float, unit: str) -> str:
    return f"{value:g} {unit}" if unit else f"{value:g}"


def _same_float32(a: float, b: float) -> bool:
    return struct.pack("<f", a) == struct.pack("<f", b)
