"""Supervision: the failsafes' inputs each supervisor tick, the arm action a failsafe takes
and undoes, the thread rule's failsafe, the hold when the GCS link is lost, and what the log
says about the autopilot link.

Change when a failsafe raises in :mod:`payload_app.failsafe` (the manager and its settings);
what the arm does when one is raised or cleared in :meth:`Supervision.apply_action`; how the
link's state is told in :meth:`Supervision.watch_link`.

Threads: called by the supervisor loop under the service's ``_lock``, and from the thread
guard's listener and the bridge's link-lost callback under that lock too.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from arm.controller import ArmController, ControllerSnapshot, DriveFaultError, Mode
from arm.errors import ArmError
from arm.servo_bus import ServoBusError
from continuum_payload.errors import best_effort
from mavlink_bridge.bridge import BridgeStatus, Severity
from payload_app.failsafe import Cause as FailsafeCause
from payload_app.failsafe import (
    FailsafeCleared,
    FailsafeManager,
    FailsafeRaised,
    HealthInputs,
    servo_fault,
)
from payload_app.motion_actions import MotionActions
from payload_app.perch import PerchMachine
from payload_app.telemetry import EstimateState
from payload_app.thread_guard import ThreadFault

log = logging.getLogger("payload_app")


class Supervision:
    """The failsafes and their arm actions.

    Args:
        failsafe: the failsafe manager (its settings follow parameter changes).
        perch: the perch machine (frozen by a hold, thawed on recovery).
        actions: the running actions (cancelled by a failsafe; a perch is aborted).
        controller: the arm controller as it is now (None before it is up).
        restart_estimate: restarts the force estimate from a known pose (after limp or stow:
            the estimator's filter state and the low-pass), which the IMU loop, their owner,
            does before its next sample
            (:meth:`payload_app.force_estimate.ForceEstimation.request_restart`).
        say: a STATUSTEXT (and log line) for the operator.
        servo_fault_after_failures: ``failsafe.servo_fault_after_failures``.
        connection: ``mavlink.connection``, as the log names it.
        link_timeout_s: ``mavlink.link_timeout_s``: no autopilot heard this long after the
            link started is said in the log.
    """

    def __init__(self, failsafe: FailsafeManager, perch: PerchMachine, actions: MotionActions,
                 *, controller: Callable[[], ArmController | None],
                 restart_estimate: Callable[[], None], say: Callable[[str, int], None],
                 servo_fault_after_failures: int, connection: str,
                 link_timeout_s: float) -> None:
        self.failsafe = failsafe
        self.perch = perch
        self.actions = actions
        self._controller = controller
        self._restart_estimate = restart_estimate
        self._say = say
        self._servo_fault_after = servo_fault_after_failures
        self._connection = connection
        self._link_timeout_s = link_timeout_s
        #: the failsafe action the arm carries out now (None: no failsafe)
        self.action: str | None = None
        self.servo_fault: str | None = None
        self.autopilot_up = False
        self.autopilot_last_up_s: float | None = None
        #: when the MAVLink link started: an autopilot not heard yet is start-up until
        #: LINK_TIMEOUT after it (bringing up servos and IMU first can take seconds)
        self.link_started_s: float | None = None
        self._link_error_logged = ""  # last link error said in the log (said once each)
        self._link_was_connected: bool | None = None
        self._no_autopilot_warned = False

    @property
    def autopilot_ever_heard(self) -> bool:
        """True once an autopilot's heartbeat has been heard since start."""
        return self.autopilot_last_up_s is not None

    # ------------------------------------------------------------------ the autopilot link
    def watch_link(self, now_abs: float, st: BridgeStatus) -> None:
        """Say plainly in the log when the autopilot link cannot open, opens, is lost, or
        opens yet no autopilot is heard within ``mavlink.link_timeout_s`` (each said once)."""
        url = self._connection
        if st.connected != self._link_was_connected:
            if st.connected:
                log.info("mavlink: link %s open", url)
                self._link_error_logged = ""
            self._link_was_connected = st.connected
        if not st.connected and st.last_error and st.last_error != self._link_error_logged:
            log.warning("mavlink: %s; retrying with back-off (up to 8 s)", st.last_error)
            self._link_error_logged = st.last_error
        if (not self._no_autopilot_warned and not self.autopilot_ever_heard
                and not st.autopilot_up
                and self.link_started_s is not None
                and now_abs - self.link_started_s > self._link_timeout_s):
            self._no_autopilot_warned = True
            state = "open" if st.connected else "not open"
            log.warning("mavlink: no autopilot heard on %s in %.0f s (link %s); check "
                        "mavlink.connection, the wiring and the autopilot's SERIALn_PROTOCOL",
                        url, now_abs - self.link_started_s, state)

    # ------------------------------------------------------------------ the failsafes
    def update(self, now_abs: float, now: float, snap: ControllerSnapshot, est: EstimateState,
               last_valid: float | None, *, autopilot_up: bool, last_imu_s: float | None,
               imu_gap_s: float, imu_started_s: float, tared: bool) -> None:
        """One supervisor tick: the failsafe manager's inputs (ages on the monotonic clock
        ``now_abs``; ``now`` is the service's time), its events said, the action carried
        out when it changed. ``imu_gap_s`` is the worst gap between IMU samples since the
        last tick; ``imu_started_s`` when the IMU loop started reading."""
        timeout = self.failsafe.settings.heartbeat_timeout_s
        if autopilot_up:
            self.autopilot_last_up_s = now_abs
            ap_age = 0.0
        elif self.autopilot_last_up_s is None:  # never heard: start-up, then lost
            ap_age = 0.0 if self.link_started_s is None else now_abs - self.link_started_s
        else:
            # the bridge declares the link lost after LINK_TIMEOUT of silence already
            ap_age = now_abs - self.autopilot_last_up_s + timeout
        self.autopilot_up = autopilot_up
        imu_seen = last_imu_s is not None
        if last_imu_s is not None:
            imu_age = max(now_abs - last_imu_s, imu_gap_s)
        else:  # starting: the failsafe manager allows failsafe.imu_startup_grace_s
            imu_age = now_abs - imu_started_s
        est_invalid = 0.0 if est.valid else (
            now_abs - last_valid if last_valid is not None else now)
        limp = snap.mode is Mode.LIMP
        if not tared or limp:
            est_invalid = 0.0  # starting, or limp (no force to estimate): not a fault
        fault = servo_fault(snap.servo_health.values(), self._servo_fault_after)
        self.servo_fault = fault
        force = est.fmag_n if est.valid and not limp else 0.0
        events = self.failsafe.update(HealthInputs(now, ap_age, imu_age, est_invalid, force,
                                                   fault, imu_seen=imu_seen))
        for ev in events:
            if isinstance(ev, FailsafeRaised):
                self._say(ev.text, Severity.CRITICAL)
            elif isinstance(ev, FailsafeCleared):
                self._say(ev.text, Severity.NOTICE)
        action = self.failsafe.action
        if action != self.action:
            self.apply_action(action, now)
            self.action = action

    def on_thread_fault(self, fault: ThreadFault, now: float) -> None:
        """The thread rule's failsafe: ``internal_fault`` (hold) with STATUSTEXTs."""
        then = "restarted" if fault.restarted else "stopping"
        self._say(f"{fault.thread} died, {then}: {fault.error}", Severity.CRITICAL)
        ev = self.failsafe.raise_fault(FailsafeCause.INTERNAL_FAULT, fault.text, now)
        if ev is not None:
            self._say(ev.text, Severity.CRITICAL)
        action = self.failsafe.action
        if action != self.action and self._controller() is not None:
            try:
                self.apply_action(action, now)
            finally:
                self.action = action

    def apply_action(self, action: str | None, now: float) -> None:
        """Carry out the failsafe action that is now due (None: recovered)."""
        controller = self._controller()
        assert controller is not None
        previous = self.action
        try:
            if action is None:
                # recovered: a frozen perch resumes; a limp/stowed arm holds where it is
                if self.perch.frozen:
                    self.perch.thaw(now)
                if previous in ("limp", "stow"):
                    # from a known pose again: torque on, straighten, estimator restarted
                    self._restart_estimate()
                    controller.stow()
                return
            self.actions.cancel_motion_action("failsafe")
            if action == "hold":
                self.perch.freeze(now)
                controller.hold()
                return
            self.actions.abort_perch(f"failsafe {action}", now)
            if action == "stow":
                controller.stow()
            else:
                controller.limp()
        except (ArmError, ServoBusError) as exc:
            # the whole text (the bridge chunks it): what failed is what the operator must fix
            what = f"Failsafe action {action}" if action is not None else \
                f"Recovery from {previous}: stow"
            self._say(f"{what} failed, arm limp: {exc}", Severity.ERROR)
            best_effort(log, f"limp after the failed {what.lower()}", controller.limp)

    # ------------------------------------------------------------------ the GCS link
    def hold_commanded_motion(self, why: str, silent: Callable[[tuple[int, int]], bool] | None
                              ) -> bool | None:
        """The GCS link is lost: stop where the arm is if the commander of a running motion
        is ``silent`` too (None: no link to ask). True when the arm now holds, False when the
        commander is still heard, None when there is no commanded motion to hold."""
        act = self.actions.motion_action
        controller = self._controller()
        if act is None or act.reporter is None or controller is None:
            return None
        if silent is not None and not silent(act.reporter.sender):
            return False
        try:
            controller.hold()
        except DriveFaultError as exc:
            log.warning("%s: could not hold: %s", why, exc)
        self.actions.cancel_motion_action(why)
        return True

