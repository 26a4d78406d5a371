"""The command protocol: decoding COMMAND_LONG / COMMAND_INT into checked requests, duplicate
detection, COMMAND_ACK for every attempt, long actions (IN_PROGRESS … final) and
COMMAND_CANCEL.

Parsing (:func:`parse_request`) is pure. :class:`CommandProcessor` holds the protocol state and
emits ACKs through a ``send_ack`` callable; it runs on the bridge's I/O thread only, except
:class:`Action` methods, which post work to that thread.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from continuum_payload.errors import PayloadOperationError
from mavlink_bridge import dialect
from mavlink_bridge.api import (
    CommandOutcome,
    CommandRequest,
    CommandResult,
    DenyReason,
    DriveMode,
    ModeRequest,
    PayloadHandler,
    PerchAction,
    PerchRequest,
    SetConfigurationRequest,
    SetTipPositionRequest,
    TareRequest,
    wrap_deg,
)


class CommandRequestError(PayloadOperationError, ValueError):
    """A command request that cannot be sent as built (a DO_GRIPPER abort, a perch start
    without its settings, an unknown drive mode name)."""


# The ids are the dialect's (xml/continuum.xml, which includes common.xml): one place.
_mav = dialect.load()
CMD_ARM_SET_CONFIGURATION: int = _mav.ARM_CMD_SET_CONFIGURATION  # MAV_CMD_USER_1
CMD_ARM_SET_TIP_POSITION: int = _mav.ARM_CMD_SET_TIP_POSITION  # MAV_CMD_USER_2
CMD_ARM_PERCH: int = _mav.ARM_CMD_PERCH  # MAV_CMD_USER_3
CMD_ARM_TARE: int = _mav.ARM_CMD_TARE  # MAV_CMD_USER_4
CMD_ARM_MODE: int = _mav.ARM_CMD_MODE  # MAV_CMD_USER_5
CMD_ARM_CONTROL: int = _mav.ARM_CMD_CONTROL  # dialect only: take/release the control lock
MAV_CMD_DO_GRIPPER: int = _mav.MAV_CMD_DO_GRIPPER
MAV_CMD_SET_MESSAGE_INTERVAL: int = _mav.MAV_CMD_SET_MESSAGE_INTERVAL
MAV_CMD_REQUEST_MESSAGE: int = _mav.MAV_CMD_REQUEST_MESSAGE

#: Commands of our dialect: handled even when sent to component 0 (broadcast).
DIALECT_COMMANDS = frozenset(
    {CMD_ARM_SET_CONFIGURATION, CMD_ARM_SET_TIP_POSITION, CMD_ARM_PERCH, CMD_ARM_TARE,
     CMD_ARM_MODE, CMD_ARM_CONTROL}
)
#: Commands that move the arm or change its state: need the control lock.
MOTION_COMMANDS = frozenset(
    {CMD_ARM_SET_CONFIGURATION, CMD_ARM_SET_TIP_POSITION, CMD_ARM_PERCH, CMD_ARM_TARE,
     CMD_ARM_MODE, MAV_CMD_DO_GRIPPER}
)
BRIDGE_COMMANDS = frozenset({MAV_CMD_SET_MESSAGE_INTERVAL, MAV_CMD_REQUEST_MESSAGE,
                             CMD_ARM_CONTROL})
SUPPORTED_COMMANDS = MOTION_COMMANDS | BRIDGE_COMMANDS

COMMAND_NAMES = {
    CMD_ARM_SET_CONFIGURATION: "ARM_SET_CONFIGURATION",
    CMD_ARM_SET_TIP_POSITION: "ARM_SET_TIP_POSITION",
    CMD_ARM_PERCH: "ARM_PERCH",
    CMD_ARM_TARE: "ARM_TARE",
    CMD_ARM_MODE: "ARM_MODE",
    CMD_ARM_CONTROL: "ARM_CONTROL",
    MAV_CMD_DO_GRIPPER: "DO_GRIPPER",
    MAV_CMD_SET_MESSAGE_INTERVAL: "SET_MESSAGE_INTERVAL",
    MAV_CMD_REQUEST_MESSAGE: "REQUEST_MESSAGE",
}

# What a STATUSTEXT calls a command it runs for a mission item ("Mission item 4: perch").
COMMAND_SHORT_NAMES = {
    CMD_ARM_SET_CONFIGURATION: "set configuration",
    CMD_ARM_SET_TIP_POSITION: "tip",
    CMD_ARM_PERCH: "perch",
    CMD_ARM_TARE: "tare",
    CMD_ARM_MODE: "mode",
}

DUPLICATE_WINDOW_S = 10.0
MAX_CONTACT_THRESHOLD_N = 50.0


@dataclass(frozen=True, slots=True)
class CommandIn:
    """A COMMAND_LONG or COMMAND_INT, decoded. ``params`` are param1..7 (COMMAND_INT x, y as
    ints, z as float)."""

    sender: tuple[int, int]
    target: tuple[int, int]
    command: int
    params: tuple[float, float, float, float, float, float, float]
    confirmation: int = 0
    is_int: bool = False

    @classmethod
    def from_message(cls, msg: Any) -> CommandIn:
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        target = (msg.target_system, msg.target_component)
        if msg.get_type() == "COMMAND_INT":
            if msg.command == CMD_ARM_SET_TIP_POSITION:
                # positional: the tip position travels in x, y (int32 mm) and z (float mm),
                # as MAVLink puts positions in COMMAND_INT; p4 is still the move time
                params = (float(msg.x), float(msg.y), msg.z, msg.param4, 0.0, 0.0, 0.0)
            else:
                params = (msg.param1, msg.param2, msg.param3, msg.param4,
                          float(msg.x), float(msg.y), msg.z)
            return cls(sender, target, msg.command, params, 0, True)
        params = (msg.param1, msg.param2, msg.param3, msg.param4,
                  msg.param5, msg.param6, msg.param7)
        return cls(sender, target, msg.command, params, msg.confirmation, False)

    def same_params(self, other: CommandIn) -> bool:
        """Bit-exact comparison (NaN equals NaN)."""
        return struct.pack("<7f", *self.params) == struct.pack("<7f", *other.params)


@dataclass(frozen=True, slots=True)
class CommandLimits:
    """Ranges commands are checked against (from ArmParams and the parameter table)."""

    theta_max_deg: float = 90.0
    move_time_max_s: float = 30.0
    arm_length_m: float = 0.222
    contact_threshold_max_n: float = MAX_CONTACT_THRESHOLD_N


@dataclass(frozen=True, slots=True)
class Denial:
    reason: DenyReason
    message: str
    result: CommandResult = CommandResult.DENIED


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _check_theta(theta_deg: float, limits: CommandLimits, what: str) -> Denial | None:
    if not 0.0 <= theta_deg <= limits.theta_max_deg:
        return Denial(
            DenyReason.THETA_RANGE,
            f"{what} {theta_deg:g} deg outside 0..{limits.theta_max_deg:g} deg",
        )
    return None


def _check_move_time(t_s: float, limits: CommandLimits) -> Denial | None:
    if not 0.0 < t_s <= limits.move_time_max_s:
        return Denial(
            DenyReason.MOVE_TIME_RANGE,
            f"move time {t_s:g} s outside (0, {limits.move_time_max_s:g}] s",
        )
    return None


def _enum_value(value: float, allowed: range) -> int | None:
    if not math.isfinite(value) or value != math.floor(value) or int(value) not in allowed:
        return None
    return int(value)


def parse_request(cmd: CommandIn, limits: CommandLimits) -> CommandRequest | Denial:
    """Decode and range-check one of the app's commands. Pure."""
    p1, p2, p3, p4 = cmd.params[:4]
    name = COMMAND_NAMES.get(cmd.command, str(cmd.command))
    if cmd.command == CMD_ARM_SET_CONFIGURATION:
        if not _finite(p1, p2, p3):
            return Denial(DenyReason.NOT_A_NUMBER, f"{name}: p1..p3 must be finite")
        bad = _check_theta(p1, limits, "theta") or _check_move_time(p3, limits)
        return bad or SetConfigurationRequest(float(p1), wrap_deg(float(p2)), float(p3))
    if cmd.command == CMD_ARM_SET_TIP_POSITION:
        if not _finite(p1, p2, p3, p4):
            return Denial(DenyReason.NOT_A_NUMBER, f"{name}: p1..p4 must be finite")
        reach_mm = limits.arm_length_m * 1000.0
        if math.hypot(p1, p2, p3) > reach_mm * (1.0 + 1e-9):
            return Denial(
                DenyReason.WORKSPACE,
                f"tip ({p1:g}, {p2:g}, {p3:g}) mm is beyond the arm length {reach_mm:g} mm",
            )
        bad = _check_move_time(p4, limits)
        return bad or SetTipPositionRequest(float(p1), float(p2), float(p3), float(p4))
    if cmd.command == CMD_ARM_PERCH:
        action = _enum_value(p1, range(3))
        if action is None:
            return Denial(
                DenyReason.BAD_ENUM, f"{name}: p1 {p1:g} is not 0 abort/1 start/2 release"
            )
        if action != PerchAction.START:
            return PerchRequest(PerchAction(action))
        if not _finite(p2, p3, p4):
            return Denial(DenyReason.NOT_A_NUMBER, f"{name}: p2..p4 must be finite")
        if not 0.0 < p2 <= limits.contact_threshold_max_n:
            return Denial(
                DenyReason.THRESHOLD_RANGE,
                f"contact threshold {p2:g} N outside (0, {limits.contact_threshold_max_n:g}] N",
            )
        bad = _check_theta(p3, limits, "approach theta")
        return bad or PerchRequest(PerchAction.START, float(p2), float(p3), wrap_deg(float(p4)))
    if cmd.command == CMD_ARM_TARE:
        return TareRequest()
    if cmd.command == CMD_ARM_MODE:
        mode = _enum_value(p1, range(3))
        if mode is None:
            return Denial(DenyReason.BAD_ENUM, f"{name}: p1 {p1:g} is not 0 limp/1 hold/2 stow")
        return ModeRequest(DriveMode(mode))
    if cmd.command == MAV_CMD_DO_GRIPPER:
        action = _enum_value(p2, range(2))
        if action is None:
            return Denial(DenyReason.BAD_ENUM, f"DO_GRIPPER: p2 {p2:g} is not 0 release/1 grab")
        return PerchRequest(
            PerchAction.START if action == 1 else PerchAction.RELEASE, via_gripper=True
        )
    return Denial(DenyReason.NONE, f"command {cmd.command} unsupported", CommandResult.UNSUPPORTED)


def encode_request(request: CommandRequest) -> tuple[int, tuple[float, ...]]:
    """The COMMAND_LONG (command id, param1..7) a commander sends for ``request``: the inverse
    of :func:`parse_request` (a ground station's side of the same codec). Pure; ranges are
    left to the payload, which knows its limits (its ARM_THETA_MAX may differ)."""
    nan = math.nan
    if isinstance(request, SetConfigurationRequest):
        cmd, p = CMD_ARM_SET_CONFIGURATION, (request.theta_deg, request.delta_deg,
                                             request.move_time_s, 0.0)
    elif isinstance(request, SetTipPositionRequest):
        cmd, p = CMD_ARM_SET_TIP_POSITION, (request.x_mm, request.y_mm, request.z_mm,
                                            request.move_time_s)
    elif isinstance(request, PerchRequest):
        if request.via_gripper:
            if request.action is PerchAction.ABORT:
                raise CommandRequestError("DO_GRIPPER has no abort: use ARM_PERCH action 0")
            grab = 1.0 if request.action is PerchAction.START else 0.0
            return MAV_CMD_DO_GRIPPER, (0.0, grab, 0.0, 0.0, 0.0, 0.0, 0.0)
        extra = (request.contact_threshold_n, request.approach_theta_deg,
                 request.approach_delta_deg)
        if request.action is PerchAction.START and any(v is None for v in extra):
            raise CommandRequestError("ARM_PERCH start needs the threshold and the approach "
                                      "θ, δ (the payload's defaults are its PERCH_* parameters)")
        cmd, p = CMD_ARM_PERCH, (float(request.action),
                                 *(nan if v is None else float(v) for v in extra))
        if request.action is not PerchAction.START:
            p = (p[0], 0.0, 0.0, 0.0)
    elif isinstance(request, TareRequest):
        cmd, p = CMD_ARM_TARE, (0.0, 0.0, 0.0, 0.0)
    elif isinstance(request, ModeRequest):
        cmd, p = CMD_ARM_MODE, (float(request.mode), 0.0, 0.0, 0.0)
    else:
        raise TypeError(f"not a command request: {request!r}")
    return cmd, (*(float(v) for v in p), 0.0, 0.0, 0.0)


# --- protocol state -------------------------------------------------------------------------
AckSender = Callable[[tuple[int, int], int, CommandResult, int, int], None]
"""send_ack(target (sys, comp), command, result, progress, result_param2)"""


class Action:
    """A long-running command (implements :class:`mavlink_bridge.api.ActionReporter`)."""

    def __init__(self, cmd: CommandIn, post: Callable[[Callable[[], None]], None],
                 processor: CommandProcessor) -> None:
        self._cmd = cmd
        self._post = post
        self._processor = processor
        self._lock = threading.Lock()
        self._finished = False
        self.last_progress = 0

    @property
    def command_id(self) -> int:
        return self._cmd.command

    @property
    def sender(self) -> tuple[int, int]:
        return self._cmd.sender

    @property
    def finished(self) -> bool:
        return self._finished

    def progress(self, progress_pct: int) -> None:
        pct = max(0, min(100, int(progress_pct)))
        with self._lock:
            if self._finished:
                return
        self._post(lambda: self._processor._progress(self, pct))

    def finish(self, result: CommandResult, reason: Any = DenyReason.NONE,
               message: str = "") -> None:
        with self._lock:
            if self._finished:
                return
            self._finished = True
        self._post(lambda: self._processor._finish(self, CommandResult(result), int(reason),
                                                   message))


@dataclass(slots=True)
class _Record:
    cmd: CommandIn
    t_s: float
    result: CommandResult
    progress: int = 0
    reason: int = 0
    action: Action | None = None


@dataclass(slots=True)
class CommandStats:
    received: int = 0  # addressed to us
    answered: int = 0  # of those, given their first COMMAND_ACK (every one, by design)
    acks_sent: int = 0  # every ACK, IN_PROGRESS and final results included
    duplicates: int = 0
    executed: int = 0
    denied: int = 0
    ignored: int = 0
    per_command: dict[int, int] = field(default_factory=dict)


class CommandProcessor:
    """COMMAND_LONG/INT/CANCEL protocol on our component."""

    def __init__(
        self,
        handler: PayloadHandler,
        send_ack: AckSender,
        post: Callable[[Callable[[], None]], None],
        *,
        our_ids: Callable[[], tuple[int, int]],
        limits: Callable[[], CommandLimits],
        authorized: Callable[[Any], bool],
        lock_take: Callable[[tuple[int, int], float], bool],
        bridge_command: Callable[[CommandIn, float], Denial | None],
        on_message: Callable[[str, int], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        run_posted: Callable[[], None] | None = None,
    ) -> None:
        self._clock = clock
        self._run_posted = run_posted
        self._handler = handler
        self._send_ack = send_ack
        self._post = post
        self._our_ids = our_ids
        self._limits = limits
        self._authorized = authorized
        self._lock_take = lock_take
        self._bridge_command = bridge_command
        self._on_message = on_message
        self._recent: dict[tuple[tuple[int, int], int], _Record] = {}
        # Running actions whose record a newer attempt of the same command from the same
        # sender replaced (an ARM_PERCH abort while ARM_PERCH start runs, a second
        # ARM_SET_CONFIGURATION): their final ACK is still owed.
        self._displaced: list[_Record] = []
        self.stats = CommandStats()

    # addressing -----------------------------------------------------------------------------
    def addressed_to_us(self, target: tuple[int, int], command: int) -> bool:
        our_sys, our_comp = self._our_ids()
        if target[0] not in (0, our_sys):
            return False
        if target[1] == our_comp:
            return True
        return target[1] == 0 and command in DIALECT_COMMANDS

    def _records(self) -> list[_Record]:
        return [*self._recent.values(), *self._displaced]

    def _store(self, key: tuple[tuple[int, int], int], rec: _Record) -> None:
        old = self._recent.get(key)
        if old is not None and old.action is not None and \
                old.result is CommandResult.IN_PROGRESS:
            self._displaced.append(old)
        self._recent[key] = rec

    # entry points ---------------------------------------------------------------------------
    def handle_command(self, msg: Any, now_s: float) -> None:
        cmd = CommandIn.from_message(msg)
        if not self.addressed_to_us(cmd.target, cmd.command):
            self.stats.ignored += 1
            return
        self.stats.received += 1
        self.stats.per_command[cmd.command] = self.stats.per_command.get(cmd.command, 0) + 1
        if not self._authorized(msg):
            self._ack(cmd, CommandResult.DENIED, 0, DenyReason.NOT_AUTHORIZED)
            self.stats.denied += 1
            return
        self._prune(now_s)
        key = (cmd.sender, cmd.command)
        rec = self._recent.get(key)
        if rec is not None and cmd.confirmation > 0 and cmd.same_params(rec.cmd):
            # a retransmission: re-ACK what we answered, do not execute again
            self.stats.duplicates += 1
            self._ack(cmd, rec.result, rec.progress, rec.reason)
            return
        if cmd.command not in SUPPORTED_COMMANDS:
            self._ack(cmd, CommandResult.UNSUPPORTED, 0, 0)
            return
        if cmd.command in BRIDGE_COMMANDS:
            denial = self._bridge_command(cmd, now_s)
            self._answer(cmd, key, now_s, denial)
            return
        request = parse_request(cmd, self._limits())
        if isinstance(request, Denial):
            self._answer(cmd, key, now_s, request)
            return
        if not self._lock_take(cmd.sender, now_s):
            self._answer(cmd, key, now_s, Denial(
                DenyReason.LOCKED, "another commander holds the arm",
                CommandResult.TEMPORARILY_REJECTED))
            return
        action = Action(cmd, self._post, self)
        try:
            outcome = self._handler.on_command(request, action)
        except Exception as exc:  # the app failed: never leave a command un-ACKed
            outcome = CommandOutcome.failed(DenyReason.INTERNAL, f"{type(exc).__name__}: {exc}")
        self.stats.executed += 1
        result = CommandResult(outcome.result)
        rec = _Record(cmd, now_s, result, outcome.progress_pct, int(outcome.reason),
                      action if result is CommandResult.IN_PROGRESS else None)
        self._store(key, rec)
        if result is not CommandResult.IN_PROGRESS:
            action._finished = True  # a finished command has no reporter any more
        if outcome.message and self._on_message is not None:
            self._on_message(f"{COMMAND_NAMES.get(cmd.command, cmd.command)}: {outcome.message}",
                             4 if result not in (CommandResult.ACCEPTED,
                                                 CommandResult.IN_PROGRESS) else 6)
        if self._run_posted is not None and result is not CommandResult.IN_PROGRESS:
            # a command answered at once (an ARM_PERCH abort ending the running start
            # CANCELLED): the final ACKs it caused go out before its own, so a ground tool
            # waiting for the start, which the ACK names only by command id, sees CANCELLED
            # and not the abort's ACCEPTED. A command that runs on (a move superseding a move)
            # is answered IN_PROGRESS first: its sender's first answer is its own
            self._run_posted()
        self._ack(cmd, result, rec.progress, rec.reason)

    def handle_cancel(self, msg: Any, now_s: float) -> None:
        """COMMAND_CANCEL: stop a running action with that command id, started by the same
        commander (no ACK for the cancel itself; the action ends with ACK CANCELLED)."""
        target = (msg.target_system, msg.target_component)
        if not self.addressed_to_us(target, msg.command) or not self._authorized(msg):
            return
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        for rec in self._records():
            action = rec.action
            if (action is None or rec.cmd.command != msg.command or action.sender != sender
                    or rec.result is not CommandResult.IN_PROGRESS or action.finished):
                continue
            try:
                stopped = self._handler.on_cancel(action)
            except Exception:
                stopped = False
            if stopped:
                with action._lock:
                    already = action._finished
                    action._finished = True
                if not already:
                    self._finish(action, CommandResult.CANCELLED, 0, "")

    # internals ------------------------------------------------------------------------------
    def _answer(self, cmd: CommandIn, key: tuple[tuple[int, int], int], now_s: float,
                denial: Denial | None) -> None:
        if denial is None:
            self._store(key, _Record(cmd, now_s, CommandResult.ACCEPTED))
            self._ack(cmd, CommandResult.ACCEPTED, 0, 0)
            return
        self.stats.denied += 1
        self._store(key, _Record(cmd, now_s, denial.result, 0, int(denial.reason)))
        if denial.message and self._on_message is not None:
            name = COMMAND_NAMES.get(cmd.command, str(cmd.command))
            self._on_message(f"{name} {denial.result.name.lower()}: {denial.message}", 4)
        self._ack(cmd, denial.result, 0, int(denial.reason))

    def _ack(self, cmd: CommandIn, result: CommandResult, progress: int, reason: int,
             first: bool = True) -> None:
        self.stats.acks_sent += 1
        self.stats.answered += first
        self._send_ack(cmd.sender, cmd.command, result, progress, reason)

    def _record_of(self, action: Action) -> _Record | None:
        rec = self._recent.get((action.sender, action.command_id))
        if rec is not None and rec.action is action:
            return rec
        return next((r for r in self._displaced if r.action is action), None)

    def _progress(self, action: Action, pct: int) -> None:
        rec = self._record_of(action)
        if rec is None or rec.result is not CommandResult.IN_PROGRESS:
            return
        rec.progress = pct
        action.last_progress = pct
        self._ack(rec.cmd, CommandResult.IN_PROGRESS, pct, 0, first=False)

    def _finish(self, action: Action, result: CommandResult, reason: int, message: str) -> None:
        rec = self._record_of(action)
        if rec is None or rec.result is not CommandResult.IN_PROGRESS:
            return
        rec.result = result
        rec.reason = reason
        rec.progress = 100 if result is CommandResult.ACCEPTED else rec.progress
        rec.t_s = self._clock()
        self._displaced = [r for r in self._displaced if r is not rec]
        if message and self._on_message is not None:
            name = COMMAND_NAMES.get(rec.cmd.command, str(rec.cmd.command))
            self._on_message(f"{name}: {message}",
                             6 if result is CommandResult.ACCEPTED else 4)
        self._ack(rec.cmd, result, rec.progress, reason, first=False)

    def _prune(self, now_s: float) -> None:
        stale = [
            k for k, r in self._recent.items()
            if r.result is not CommandResult.IN_PROGRESS and now_s - r.t_s > DUPLICATE_WINDOW_S
        ]
        for k in stale:
            del self._recent[k]

