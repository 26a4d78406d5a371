"""Commanding: a command (a GCS's COMMAND_LONG, or a mission item's payload command) carried
out on the arm, and a parameter a GCS sets applied to the running parts.

Change what a command does, or when it is refused, in :meth:`Commanding.execute` (the codec
and its range checks are :mod:`mavlink_bridge.commands`); how a mission item becomes a
command in :func:`mission_request`; what a parameter changes in
:meth:`Commanding.param_changed` (the parameters are :data:`payload_app.config.PARAM_TABLE`).

Threads: the bridge's thread (commands, parameters) and the supervisor's mission follower
call in under the service's ``_lock``; nothing here takes a lock.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable

from arm.controller import ArmController, DriveFaultError
from arm.errors import ArmError, OutOfWorkspaceError, UnreachableError
from arm.servo_bus import ServoBusError
from estimation.contact import ContactDetector
from mavlink_bridge.api import (
    ActionReporter,
    CommandOutcome,
    CommandRequest,
    CommandResult,
    DenyReason,
    DriveMode,
    ModeRequest,
    PerchAction,
    PerchRequest,
    SetConfigurationRequest,
    SetTipPositionRequest,
    TareRequest,
)
from mavlink_bridge.bridge import Severity
from mavlink_bridge.commands import (
    CMD_ARM_PERCH,
    CMD_ARM_SET_CONFIGURATION,
    CMD_ARM_SET_TIP_POSITION,
    COMMAND_NAMES,
    COMMAND_SHORT_NAMES,
    CommandIn,
    CommandLimits,
    Denial,
    parse_request,
)
from payload_app.config import Config
from payload_app.failsafe import FailsafeManager
from payload_app.mission_follow import PayloadCommand
from payload_app.motion_actions import MotionActions, NullReporter
from payload_app.perch import PerchMachine, PerchSettings

log = logging.getLogger("payload_app")

#: A mission item refused for a passing reason (a failsafe, still starting up) runs once
#: that reason is gone, while the mission is still on the item it came due with, for at most
#: this long (s).
MISSION_RETRY_S = 30.0
_PASSING = frozenset({DenyReason.FAILSAFE, DenyReason.NOT_READY})


@dataclasses.dataclass(frozen=True, slots=True)
class DeferredItem:
    """A mission item's command that waits: ``current_seq`` is the MISSION_CURRENT it came due
    with, ``until_s`` (service time) when waiting ends."""

    cmd: PayloadCommand
    current_seq: int
    until_s: float


class Commanding:
    """Commands and parameter changes.

    Args:
        cfg: the validated config (defaults and limits).
        perch, failsafe, actions: the perch machine, the failsafe manager and the running
            actions a command starts, stops or is refused by.
        contact: the contact flag (EST_CONT_THR).
        ready, stopping: whether the service accepts commands now, and why not.
        command_limits: the limits COMMAND_LONGs are checked against now.
        request_tare: a tare was commanded; its reporter hears the result.
        swap_estimator: builds an estimator of that kind in place of the running one (tared
            like it); False if it cannot.
        set_filter_cutoff: the force low-pass's cut-off, Hz (EST_FILT_HZ).
        say: a STATUSTEXT (and log line) for the operator.
        now: the service's time, s since start.
    """

    def __init__(self, cfg: Config, perch: PerchMachine, failsafe: FailsafeManager,
                 actions: MotionActions, contact: ContactDetector, *,
                 ready: Callable[[], bool], stopping: Callable[[], bool],
                 command_limits: Callable[[], CommandLimits],
                 request_tare: Callable[[ActionReporter], None],
                 swap_estimator: Callable[[str], bool],
                 set_filter_cutoff: Callable[[float], None],
                 say: Callable[[str, int], None], now: Callable[[], float]) -> None:
        self.cfg = cfg
        self.perch = perch
        self.failsafe = failsafe
        self.actions = actions
        self.contact = contact
        self._ready = ready
        self._stopping = stopping
        self._command_limits = command_limits
        self._request_tare = request_tare
        self._swap_estimator = swap_estimator
        self._set_filter_cutoff = set_filter_cutoff
        self._say = say
        self.now = now
        #: mission items refused for a passing reason, oldest first (:meth:`retry_deferred`)
        self.deferred: list[DeferredItem] = []

    @property
    def controller(self) -> ArmController:
        """The arm controller (the running actions' own)."""
        return self.actions.controller

    def execute(self, request: CommandRequest, action: ActionReporter | None
                ) -> CommandOutcome:
        """Carry out a command (a commander's, or a mission item's with no ``action``)."""
        if not self._ready():
            return CommandOutcome.rejected(DenyReason.NOT_READY,
                                           "starting up" if not self._stopping() else "stopping")
        now = self.now()
        in_failsafe = self.failsafe.action is not None
        if isinstance(request, ModeRequest):
            return self._mode(request, action, now)
        if in_failsafe and not (isinstance(request, PerchRequest)
                                and request.action is PerchAction.ABORT):
            return CommandOutcome.denied(DenyReason.FAILSAFE,
                                         f"failsafe active: {self.failsafe.describe()}")
        if isinstance(request, SetConfigurationRequest | SetTipPositionRequest):
            if self.perch.busy:
                return CommandOutcome.denied(DenyReason.BUSY,
                                             f"perching ({self.perch.state.name})")
            try:
                if isinstance(request, SetConfigurationRequest):
                    cur = self.controller.snapshot().commanded_psi
                    th = request.theta_deg
                    dl = request.delta_deg
                    theta = math.radians(th) if math.isfinite(th) else cur[0]
                    delta = math.radians(dl) if math.isfinite(dl) else cur[1]
                    t = request.move_time_s if math.isfinite(request.move_time_s) else \
                        self.cfg.servos.move_time_default_s
                    st = self.controller.set_configuration(theta, delta, t)
                else:
                    st = self.controller.set_tip_position(request.p_base_m, request.move_time_s)
            except UnreachableError as exc:
                return CommandOutcome.denied(DenyReason.UNREACHABLE, str(exc))
            except OutOfWorkspaceError as exc:
                return CommandOutcome.denied(DenyReason.THETA_RANGE, str(exc))
            except DriveFaultError as exc:
                return CommandOutcome.denied(DenyReason.FAULT, str(exc))
            except ArmError as exc:
                return CommandOutcome.denied(DenyReason.WORKSPACE, str(exc))
            self.actions.start_motion_action(action, st.motion_id)
            return CommandOutcome.in_progress(0)
        if isinstance(request, PerchRequest):
            return self.actions.perch_command(request, action, now)
        if isinstance(request, TareRequest):
            if self.perch.busy:
                return CommandOutcome.denied(DenyReason.WRONG_STATE, "perching: not unloaded")
            self._request_tare(action if action is not None else NullReporter())
            return CommandOutcome.in_progress(0)
        return CommandOutcome(CommandResult.UNSUPPORTED)

    def _mode(self, request: ModeRequest, action: ActionReporter | None, now: float
              ) -> CommandOutcome:
        if request.mode is not DriveMode.HOLD and self.actions.perch.busy:
            self.actions.abort_perch("mode command", now)
            self.actions.cancel_perch_action(f"ARM_MODE {request.mode.name.lower()}")
        try:
            if request.mode is DriveMode.LIMP:
                self.actions.cancel_motion_action("limp")
                self.controller.limp()
                return CommandOutcome.accepted()
            if request.mode is DriveMode.HOLD:
                self.actions.cancel_motion_action("hold")
                if self.perch.busy:
                    self.perch.freeze(now)
                self.controller.hold()
                return CommandOutcome.accepted()
            st = self.controller.stow()
        except DriveFaultError as exc:
            return CommandOutcome.denied(DenyReason.FAULT, str(exc))
        except (ArmError, ServoBusError) as exc:
            return CommandOutcome.failed(DenyReason.INTERNAL, str(exc))
        self.actions.start_motion_action(action, st.motion_id, why="stow")
        return CommandOutcome.in_progress(0)

    def param_changed(self, name: str, value: float) -> bool:
        """A parameter set by a GCS: False refuses the value (the bridge keeps the old one)."""
        s = self.perch.settings
        if name == "ARM_THETA_MAX":
            return value <= self.cfg.arm.theta_max_deg + 1e-9
        if name == "EST_KIND":
            if self.perch.busy:
                return False
            kind = ("paper", "directional", "observer")[int(value)]
            if not self._swap_estimator(kind):
                return False
        elif name == "EST_CONT_THR":
            if value <= self.contact.off_threshold_n:
                return False
            self.contact.on_threshold_n = value
        elif name == "EST_FILT_HZ":
            self._set_filter_cutoff(value)
        elif name == "PERCH_TIMEOUT":
            self.perch.settings = dataclasses.replace(s, approach_timeout_s=value)
        elif name == "PERCH_CONT_THR":
            if value >= self.failsafe.settings.force_limit_n:
                return False
            self.perch.settings = dataclasses.replace(s, contact_threshold_n=value)
        elif name in ("PERCH_APPR_TH", "PERCH_GRIP_TH"):
            if value > self.cfg.arm.theta_max_deg:
                return False
            key = "approach_theta_rad" if name == "PERCH_APPR_TH" else "wrap_theta_rad"
            self.perch.settings = dataclasses.replace(s, **{key: math.radians(value)})
        elif name == "PERCH_APPR_DL":
            self.perch.settings = dataclasses.replace(s, approach_delta_rad=math.radians(
                value))
        elif name == "LINK_TIMEOUT":
            self.failsafe.settings = dataclasses.replace(self.failsafe.settings,
                                                         heartbeat_timeout_s=value)
        return True

    def mission_request(self, cmd: PayloadCommand) -> CommandRequest | Denial:
        """:func:`mission_request` with the current configuration and settings."""
        return mission_request(cmd, self.cfg,
                               commanded_psi=lambda: self.controller.snapshot().commanded_psi,
                               perch=self.perch.settings, limits=self._command_limits())

    def run_mission_command(self, cmd: PayloadCommand, current_seq: int | None = None) -> None:
        """A payload command of the mission item that is due: run like a command nobody ACKs;
        a refusal is told in a STATUSTEXT. One refused for a passing reason (a failsafe, not
        ready yet) waits (:attr:`deferred`) if ``current_seq``, the MISSION_CURRENT it came
        due with, is given: :meth:`retry_deferred` runs it once the reason is gone."""
        request = self.mission_request(cmd)
        name = COMMAND_SHORT_NAMES.get(cmd.command, str(cmd.command))
        if isinstance(request, Denial):
            log.warning("mission item %s (%s) refused: %s", cmd.seq, name, request.message)
            # whole: the bridge sends a long text in chunks, and the reason is the point
            self._say(f"Mission item {cmd.seq} refused: {request.message}", Severity.WARNING)
            return
        out = self._passing_refusal(request)
        if out is None:
            self._say(f"Mission item {cmd.seq}: {name}"[:50], Severity.INFO)
            if isinstance(request, PerchRequest):
                out = self.actions.perch_command(request, None, self.now(), hold_s=cmd.hold_s)
            else:
                out = self.execute(request, None)
        if out.result in (CommandResult.ACCEPTED, CommandResult.IN_PROGRESS):
            return
        if out.reason in _PASSING and current_seq is not None:
            self.deferred.append(DeferredItem(cmd, current_seq, self.now() + MISSION_RETRY_S))
            log.warning("mission item %s (%s) waits: %s", cmd.seq, name, out.message)
            self._say(f"Mission item {cmd.seq} waits: {out.message}", Severity.WARNING)
            return
        self._say(f"Mission item {cmd.seq} refused: {out.message}", Severity.WARNING)

    def _passing_refusal(self, request: CommandRequest) -> CommandOutcome | None:
        """The refusal of a mission request that may pass (not ready, a failsafe), or None. A
        perch item is held to a command's rule too: nothing but an abort in a failsafe."""
        if not self._ready():
            return CommandOutcome.rejected(DenyReason.NOT_READY,
                                           "starting up" if not self._stopping() else "stopping")
        if self.failsafe.action is not None and not (
                isinstance(request, PerchRequest) and request.action is PerchAction.ABORT):
            return CommandOutcome.denied(DenyReason.FAILSAFE,
                                         f"failsafe active: {self.failsafe.describe()}")
        return None

    def retry_deferred(self, current_seq: int) -> None:
        """Run the waiting mission items whose reason has passed, while MISSION_CURRENT is
        still ``current_seq``, the item they came due with; drop (and say so) the ones the
        mission moved on from or that waited :data:`MISSION_RETRY_S`."""
        if not self.deferred:
            return
        now = self.now()
        waiting, self.deferred = self.deferred, []
        for d in waiting:
            if d.current_seq != current_seq or now > d.until_s:
                why = ("the mission moved on" if d.current_seq != current_seq
                       else f"still refused after {MISSION_RETRY_S:g} s")
                log.warning("mission item %s not run: %s", d.cmd.seq, why)
                self._say(f"Mission item {d.cmd.seq} not run: {why}", Severity.WARNING)
            elif self._still_passing(d.cmd):
                self.deferred.append(d)
            else:
                self.run_mission_command(d.cmd, d.current_seq)

    def _still_passing(self, cmd: PayloadCommand) -> bool:
        """Is a waiting item still refused for the passing reason it waits for?"""
        request = self.mission_request(cmd)
        return not isinstance(request, Denial) and self._passing_refusal(request) is not None


def mission_request(cmd: PayloadCommand, cfg: Config, *,
                    commanded_psi: Callable[[], tuple[float, float]],
                    perch: PerchSettings, limits: CommandLimits) -> CommandRequest | Denial:
    """A mission item's command, through the bridge's own codec (``parse_request``): the
    finiteness and range checks of a COMMAND_LONG, whatever the source. NaN in a mission
    field means "not given" (DO_SET_ACTUATOR's unchanged δ, a perch item without a
    threshold, no move time): it stands for the current configuration or the configured
    default. Every other value is checked as it came (θ = 500°, a negative move time, an
    infinity: refused). ``commanded_psi`` is asked only for a configuration item."""
    p1, p2, p3, p4 = cmd.params
    nan = math.isnan
    if any(nan(v) and not ok for v, ok in zip(cmd.params, cmd.defaultable, strict=True)):
        return Denial(DenyReason.NOT_A_NUMBER,
                      f"{COMMAND_NAMES.get(cmd.command, cmd.command)}: params must be "
                      "finite")
    params = [p1, p2, p3, p4]
    perch_defaults: list[bool] = []
    if cmd.command == CMD_ARM_SET_CONFIGURATION:
        theta_rad, delta_rad = commanded_psi()
        params[0] = math.degrees(theta_rad) if nan(p1) else p1
        params[1] = math.degrees(delta_rad) if nan(p2) else p2
        params[2] = cfg.servos.move_time_default_s if nan(p3) else p3
    elif cmd.command == CMD_ARM_SET_TIP_POSITION:
        params[3] = cfg.servos.move_time_default_s if nan(p4) else p4
    elif cmd.command == CMD_ARM_PERCH:
        defaults = (cfg.perch.contact_threshold_n, math.degrees(perch.approach_theta_rad),
                    math.degrees(perch.approach_delta_rad))
        perch_defaults = [nan(v) for v in (p2, p3, p4)]
        for i, (given, default) in enumerate(zip((p2, p3, p4), defaults, strict=True)):
            params[i + 1] = default if nan(given) else given
    parsed = parse_request(CommandIn(sender=(0, 0), target=(0, 0), command=cmd.command,
                                     params=(*params, 0.0, 0.0, 0.0)), limits)
    if isinstance(parsed, PerchRequest) and parsed.action is PerchAction.START:
        # what was not given stays "the configured default" (a parameter set later wins)
        given = (parsed.contact_threshold_n, parsed.approach_theta_deg,
                 parsed.approach_delta_deg)
        thr, th, dl = (None if d else v for d, v in zip(perch_defaults, given, strict=True))
        parsed = PerchRequest(PerchAction.START, thr, th, dl)
    return parsed


def as_payload_command(request: CommandRequest) -> PayloadCommand | None:
    """A COMMAND_LONG as the mission follower compares it (PX4 re-sends a mission item's
    command we already ran); None for commands no mission item carries."""
    nan = float("nan")
    if isinstance(request, PerchRequest):
        return PayloadCommand(CMD_ARM_PERCH, (float(request.action), nan, nan, nan), "command")
    if isinstance(request, SetConfigurationRequest):
        return PayloadCommand(CMD_ARM_SET_CONFIGURATION,
                              (request.theta_deg, request.delta_deg, nan, nan), "command")
    return None
