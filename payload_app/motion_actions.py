"""The arm's running actions: the perch sequence's outputs applied to the controller, the
compliant approach, and the COMMAND_ACK progress of the motion or perch a commander started.

Change how a perch step moves the arm in :meth:`MotionActions.apply_perch`, the compliant
approach in :meth:`MotionActions.comply` (its law is :mod:`payload_app.compliance`), what a
commander is told while a move or a perch runs in :meth:`MotionActions.report`.

Threads: owned by the supervisor loop (:meth:`MotionActions.tick`); command handlers (bridge
thread) and the failsafe actions call in only under the service's ``_lock``. The perch state
it publishes (:attr:`MotionActions.perch_state`) is read by other threads without the lock.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from arm.controller import ArmController, ControllerSnapshot, Mode, MotionState, psi_to_w, w_to_psi
from arm.errors import ArmError
from arm.servo_bus import ServoBusError
from continuum_payload.errors import best_effort
from mavlink_bridge.api import (
    ActionReporter,
    CommandOutcome,
    CommandResult,
    DenyReason,
    PerchAction,
    PerchRequest,
)
from mavlink_bridge.bridge import Severity
from payload_app.compliance import ApproachCompliance
from payload_app.perch import PROGRESS as PERCH_PROGRESS
from payload_app.perch import (
    AbortPerch,
    Hold,
    Limp,
    MoveTo,
    Observation,
    PerchMachine,
    PerchOutput,
    PerchRejected,
    PerchState,
    ReleasePerch,
    StartPerch,
    StateChanged,
    StatusText,
    Stow,
)
from payload_app.telemetry import EstimateState

log = logging.getLogger("payload_app")


@dataclass
class MotionAction:
    reporter: ActionReporter | None
    motion_id: int
    last_pct: int = -1


@dataclass
class PerchActionState:
    reporter: ActionReporter | None
    kind: str  # "start" or "release"
    last_pct: int = -1


class NullReporter:
    """For commands a mission item started: nobody to ACK."""

    command_id = 0
    sender = (0, 0)
    finished = False

    def progress(self, progress_pct: int) -> None:
        return None

    def finish(self, result: CommandResult, reason: DenyReason = DenyReason.NONE,
               message: str = "") -> None:
        return None


class MotionActions:
    """The perch machine's outputs, the compliant approach and the running actions' ACKs.

    Args:
        perch: the perch state machine (its state is published as :attr:`perch_state`).
        compliance: the compliant approach's law.
        controller: the arm controller (None only before the servos are up: then nothing
            here is called).
        theta_max_rad: the compliant approach bends the arm no further.
        say: a STATUSTEXT (and log line) for the operator.
        now: the service's time, s since start (the perch and contact logs).
        on_state_changed: called first on every perch state change (the emulated world's
            bar follows the sequence); then every listener of :attr:`listeners`.
    """

    def __init__(self, perch: PerchMachine, compliance: ApproachCompliance, *,
                 controller: Callable[[], ArmController | None], theta_max_rad: float,
                 say: Callable[[str, int], None], now: Callable[[], float],
                 on_state_changed: Callable[[PerchState], None] | None = None) -> None:
        self.perch = perch
        self.compliance = compliance
        self._controller = controller
        self._theta_max_rad = theta_max_rad
        self._say = say
        self._now = now
        self._on_state_changed = on_state_changed
        #: the perch state as the supervisor (its owner) last published it, for other threads
        self.perch_state: PerchState = perch.state
        self.listeners: list[Callable[[PerchState], None]] = []
        self.perch_log: list[tuple[float, str, str]] = []  # (t, old, new)
        self.contact_events: list[tuple[float, float]] = []  # (t since start, force)
        #: the largest force estimated while in contact (ARM_CONT = 1), as the flight report
        #: reads it from the sample log (there from every row, here at the supervisor's rate)
        self.peak_force_n = 0.0
        # while the compliant approach runs: (w_approach, the reference we last set)
        self.compliant: tuple[tuple[float, float], tuple[float, float]] | None = None
        self.motion_action: MotionAction | None = None
        self.perch_action: PerchActionState | None = None
        self._perch_motion_id: int | None = None
        self._perch_motion_done = True

    @property
    def controller(self) -> ArmController:
        ctl = self._controller()
        assert ctl is not None
        return ctl

    # ------------------------------------------------------------------ the supervisor tick
    def tick(self, now: float, snap: ControllerSnapshot, est: EstimateState,
             failsafe_active: bool) -> None:
        """One supervisor step: the perch machine sees the estimate and its motion, its
        outputs are applied (else the compliant approach steps), the commanders hear of
        their actions, and the perch state is published."""
        motion_done = self._perch_motion_finished(snap)
        if est.contact and est.fmag_n > self.peak_force_n:  # while ARM_CONT is 1
            self.peak_force_n = est.fmag_n
        outputs = self.perch.update(now, Observation(est.fmag_n, est.valid, motion_done))
        self.apply_perch(outputs)
        if self.compliant is not None and not outputs:
            self.comply(est, failsafe_active)
        self.report_motion_action(snap)
        self.report_perch_action()
        self.perch_state = self.perch.state  # published for the IMU loop

    def _perch_motion_finished(self, snap: ControllerSnapshot) -> bool:
        if self._perch_motion_id is None:
            return self._perch_motion_done
        m = snap.motion
        if m is not None and m.motion_id == self._perch_motion_id:
            if m.finished:
                self._perch_motion_done = m.state is MotionState.DONE
                self._perch_motion_id = None
                return self._perch_motion_done
            return False
        if m is not None and m.motion_id > self._perch_motion_id:
            self._perch_motion_id = None
            self._perch_motion_done = False
        return False

    def comply(self, est: EstimateState, failsafe_active: bool) -> None:
        """One step of the compliant approach (:mod:`payload_app.compliance`): move the held
        reference along the arm's measured deflection. Stops for good when anything else
        commanded the arm (a GCS command, a failsafe action, a new perch step), and skips a
        tick while the perch is frozen by a failsafe or the estimate is invalid."""
        assert self.compliant is not None
        ctl = self.controller
        w_approach, w_last = self.compliant
        mode, psi_ref = ctl.reference()
        w_ref = _w(psi_ref)
        if (self.perch.state is not PerchState.APPROACH or mode is not Mode.HOLD
                or math.dist(w_ref, w_last) > 1e-9):
            self.compliant = None
            return
        if self.perch.frozen or failsafe_active or not est.valid:
            return
        w_new = self.compliance.step(w_approach, w_ref, _w(est.psi_measured))
        theta, delta = w_to_psi(w_new, delta_if_straight=psi_ref[1]).tolist()
        theta = min(theta, self._theta_max_rad)
        try:
            ctl.track(theta, delta)
        except (ArmError, ServoBusError) as exc:
            self.compliant = None
            self._say(f"Perch: compliance off: {exc}", Severity.WARNING)
            return
        self.compliant = (w_approach, _w((theta, delta)))

    def apply_perch(self, outputs: list[PerchOutput]) -> None:
        ctl = self.controller
        for out in outputs:
            if isinstance(out, MoveTo | Stow | Hold | Limp):
                self.compliant = None
            try:
                if isinstance(out, MoveTo):
                    st = ctl.set_configuration(out.theta_rad, out.delta_rad, out.duration_s)
                    self._perch_motion_id, self._perch_motion_done = st.motion_id, False
                elif isinstance(out, Stow):
                    st = ctl.stow(out.duration_s)
                    self._perch_motion_id, self._perch_motion_done = st.motion_id, False
                elif isinstance(out, Hold):
                    ctl.hold()
                    self._perch_motion_id, self._perch_motion_done = None, True
                    if out.compliant and self.compliance.active:
                        held = _w(ctl.reference()[1])
                        self.compliant = (held, held)
                elif isinstance(out, Limp):
                    ctl.limp()
                    self._perch_motion_id, self._perch_motion_done = None, True
                elif isinstance(out, StatusText):
                    self._say(out.text, out.severity)
                elif isinstance(out, StateChanged):
                    self._state_changed(out)
            except (ArmError, ServoBusError) as exc:
                self._say(f"Perch: arm command failed: {exc}", Severity.ERROR)
                self._perch_motion_id, self._perch_motion_done = None, False

    def _state_changed(self, out: StateChanged) -> None:
        self.perch_state = out.new
        self.perch_log.append((self._now(), out.old.name, out.new.name))
        if out.new is PerchState.CONTACT and self.perch.contact_force_n is not None:
            self.contact_events.append((self._now(), self.perch.contact_force_n))
        if self._on_state_changed is not None:
            self._on_state_changed(out.new)
        for cb in list(self.listeners):
            best_effort(log, "a perch state listener", cb, out.new)

    def abort_perch(self, why: str, now: float) -> None:
        """Abort a running perch without an arm action of its own (the caller's follows:
        shutting down, a failsafe's, a mode command's)."""
        if self.perch.busy:
            self.apply_perch(self.perch.handle(AbortPerch(why, action="none"), now))

    # ------------------------------------------------------------------ commanders' actions
    def report_perch_action(self) -> None:
        act = self.perch_action
        if act is None or act.reporter is None:
            return
        st = self.perch.state
        pct = PERCH_PROGRESS.get(st, act.last_pct)
        if act.kind == "start":
            if st is PerchState.PERCHED:
                act.reporter.finish(CommandResult.ACCEPTED)
                self.perch_action = None
                return
            if st in (PerchState.ABORT, PerchState.IDLE, PerchState.RELEASE, PerchState.STOW):
                act.reporter.finish(CommandResult.FAILED, DenyReason.NONE,
                                    f"perch ended in {st.name}")
                self.perch_action = None
                return
        elif st is PerchState.IDLE:
            act.reporter.finish(CommandResult.ACCEPTED)
            self.perch_action = None
            return
        elif st is PerchState.ABORT:
            act.reporter.finish(CommandResult.FAILED, DenyReason.NONE, "release aborted")
            self.perch_action = None
            return
        if pct != act.last_pct and pct < 100:
            act.last_pct = pct
            act.reporter.progress(pct)

    def report_motion_action(self, snap: ControllerSnapshot) -> None:
        act = self.motion_action
        if act is None:
            return
        m = snap.motion
        if m is None or m.motion_id < act.motion_id:
            return
        if m.motion_id > act.motion_id:
            if act.reporter is not None:
                act.reporter.finish(CommandResult.CANCELLED, message="superseded")
            self.motion_action = None
            return
        if m.finished:
            if act.reporter is not None:
                result = {MotionState.DONE: CommandResult.ACCEPTED,
                          MotionState.CANCELLED: CommandResult.CANCELLED}.get(
                              m.state, CommandResult.FAILED)
                act.reporter.finish(result, message=m.message)
            self.motion_action = None
            return
        pct = int(m.progress * 100)
        if act.reporter is not None and pct // 10 != act.last_pct // 10 and pct < 100:
            act.last_pct = pct
            act.reporter.progress(pct)

    def cancel_perch_action(self, why: str) -> None:
        """The running perch command ends CANCELLED (``why``), e.g. a mode command ended it."""
        act = self.perch_action
        if act is not None and act.reporter is not None:
            act.reporter.finish(CommandResult.CANCELLED, message=why)
        self.perch_action = None

    def cancel_motion_action(self, why: str) -> None:
        act = self.motion_action
        if act is not None:
            if act.reporter is not None:
                act.reporter.finish(CommandResult.CANCELLED, message=why)
            self.motion_action = None

    def start_motion_action(self, action: ActionReporter | None, motion_id: int,
                            why: str = "superseded") -> None:
        """A commanded motion started: the one before it is cancelled (``why``)."""
        self.cancel_motion_action(why)
        self.motion_action = MotionAction(action, motion_id)

    def perch_command(self, request: PerchRequest, action: ActionReporter | None,
                      now: float, hold_s: float | None = None) -> CommandOutcome:
        if request.action is PerchAction.ABORT:
            try:
                self.apply_perch(self.perch.handle(AbortPerch("abort command"), now))
            except PerchRejected as exc:
                return CommandOutcome.denied(DenyReason.WRONG_STATE, str(exc))
            if self.perch_action is not None and self.perch_action.reporter is not None:
                self.perch_action.reporter.finish(CommandResult.CANCELLED, message="aborted")
            self.perch_action = None
            return CommandOutcome.accepted()
        try:
            if request.action is PerchAction.START:
                if self.motion_action is not None:
                    self.cancel_motion_action("perch started")
                ev = StartPerch(
                    contact_threshold_n=request.contact_threshold_n,
                    approach_theta_rad=_rad_or_none(request.approach_theta_deg),
                    approach_delta_rad=_rad_or_none(request.approach_delta_deg),
                    hold_s=hold_s,
                    source="gripper" if request.via_gripper else "command")
                outputs = self.perch.handle(ev, now)
                kind = "start"
            else:
                outputs = self.perch.handle(ReleasePerch(), now)
                kind = "release"
        except PerchRejected as exc:
            return CommandOutcome.denied(DenyReason.WRONG_STATE, str(exc))
        self.apply_perch(outputs)
        if self.perch_action is not None and self.perch_action.reporter is not None:
            self.perch_action.reporter.finish(CommandResult.CANCELLED, message="superseded")
        self.perch_action = PerchActionState(action, kind)
        return CommandOutcome.in_progress(PERCH_PROGRESS.get(self.perch.state, 0))

    def cancel(self, action: ActionReporter, now: float) -> bool:
        """A commander cancels its running motion (the arm holds) or perch (aborted); False
        when ``action`` is neither."""
        if self.motion_action is not None and self.motion_action.reporter is action:
            self.controller.hold()
            self.motion_action = None
            return True
        if self.perch_action is not None and self.perch_action.reporter is action:
            with contextlib.suppress(PerchRejected):
                self.apply_perch(self.perch.handle(AbortPerch("cancelled"), now))
            self.perch_action = None
            return True
        return False


def _w(psi: Any) -> tuple[float, float]:
    """(u, v) = (θ cos δ, θ sin δ) of a configuration, as floats."""
    u, v = psi_to_w(psi).tolist()
    return u, v


def _rad_or_none(deg: float | None) -> float | None:
    return None if deg is None or not math.isfinite(deg) else math.radians(deg)
