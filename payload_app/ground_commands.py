"""The ground side of the payload's command protocol, with no I/O.

- :class:`CommandExchange`: one COMMAND_LONG seen from the commander: when to (re)send it, its
  ACKs, its final result, and :func:`command_error` for one that did not end ACCEPTED;
- :func:`cancel_fallbacks`: what stops an action a COMMAND_CANCEL did not reach;
- :func:`describe_request`: a command in the user's units.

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
from dataclasses import dataclass
from typing import Any

from mavlink_bridge.api import (
    CommandRequest,
    CommandResult,
    DenyReason,
    DriveMode,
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
from payload_app.ground_errors import (
    ActionTimeoutError,
    CommandCancelledError,
    CommandDeniedError,
    CommandError,
    CommandFailedError,
    CommandTemporarilyRejectedError,
    CommandTimeoutError,
    CommandUnsupportedError,
)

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


# --- results ----------------------------------------------------------------------------------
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


