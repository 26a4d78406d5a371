"""What the supervisor loop does every control period (:mod:`payload_app.loops` drives it):
watch the autopilot link, hold a GCS-commanded move while the GCS is lost, take the tare, update
the failsafes, announce the acceleration input and readiness, step the perch sequence and the
running actions, ask for the mission again when due, and in emulation send the true force.

Change the order of a tick, or what it reads, here; what each step does lives in its part
(:mod:`payload_app.supervision`, :mod:`payload_app.force_estimate`,
:mod:`payload_app.motion_actions`, :mod:`payload_app.mavlink_handler`).

Threads: the supervisor loop only. It takes the service's ``lock`` around the parts the
MAVLink callbacks also touch.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from arm.controller import ArmController
from mavlink_bridge.bridge import MavlinkBridge
from payload_app.force_estimate import ForceEstimation
from payload_app.mavlink_handler import ServiceHandler
from payload_app.motion_actions import MotionActions
from payload_app.supervision import Supervision
from payload_app.vehicle_inputs import VehicleInputs

#: how often the true force (emulation, ``sim.report_true_force``) is sent, s
TRUE_FORCE_PERIOD_S = 0.1


class SupervisorTick:
    """One supervisor step per call (module docstring).

    Args:
        lock: the service's lock.
        clock, t0: the service's clock and its time at the start (``now = clock() - t0``).
        controller, bridge: the parts once they are up.
        imu_started_s: when the IMU loop started reading (None: not yet; ``t0`` is used).
        ready: the service is ready; ``become_ready`` is called when it gets ready (tared,
            no failsafe active).
        true_force_n: in emulation with ``sim.report_true_force``, the world's true force
            (None: nothing is sent).
        say: a STATUSTEXT (and log line).
    """

    def __init__(self, *, lock: threading.Lock, clock: Callable[[], float], t0: float,
                 controller: Callable[[], ArmController | None],
                 bridge: Callable[[], MavlinkBridge | None], estimation: ForceEstimation,
                 supervision: Supervision, actions: MotionActions, handler: ServiceHandler,
                 inputs: VehicleInputs, imu_started_s: Callable[[], float | None],
                 ready: Callable[[], bool], become_ready: Callable[[], None],
                 true_force_n: Callable[[], float | None],
                 say: Callable[[str, int], None]) -> None:
        self._lock = lock
        self._clock = clock
        self._t0 = t0
        self._controller = controller
        self._bridge = bridge
        self._estimation = estimation
        self._supervision = supervision
        self._actions = actions
        self._handler = handler
        self._inputs = inputs
        self._imu_started_s = imu_started_s
        self._ready = ready
        self._become_ready = become_ready
        self._true_force_n = true_force_n
        self._say = say
        self._next_true_force = 0.0

    def watch_link(self, now_abs: float) -> None:
        bridge = self._bridge()
        if bridge is not None:
            self._supervision.watch_link(now_abs, bridge.status())

    def __call__(self) -> None:
        controller = self._controller()
        assert controller is not None
        now_abs = self._clock()
        self.watch_link(now_abs)
        if self._handler.gcs_link_down:
            self._handler.hold_commanded_motion("GCS link lost")
        now = now_abs - self._t0
        snap = controller.snapshot()
        estimation = self._estimation
        est, last_valid = estimation.latest()
        with self._lock:
            if not estimation.tared:
                estimation.try_initial_tare()
            if estimation.tare_pending is not None:
                estimation.finish_tare()
            bridge = self._bridge()
            up = bridge.status().autopilot_up if bridge is not None else False
            imu_started_s = self._imu_started_s()
            self._supervision.update(
                now_abs, now, snap, est, last_valid, autopilot_up=up,
                last_imu_s=estimation.last_imu_s, imu_gap_s=estimation.imu_gaps.take_max(),
                imu_started_s=imu_started_s if imu_started_s is not None else self._t0,
                tared=estimation.tared)
            self._inputs.announce_accel(tared=estimation.tared,
                                        accel_reason=estimation.accel_reason, say=self._say)
            # ready = tared with no failsafe active: what a commander is told it may command
            # now (a command in a failsafe is DENIED)
            if estimation.tared and not self._ready() and self._supervision.failsafe.action is None:
                self._become_ready()
            self._actions.tick(now, snap, est, self._supervision.action is not None)
        self._handler.ask_for_mission_if_due(now_abs, now)
        if now_abs >= self._next_true_force:
            true_force_n = self._true_force_n()
            if true_force_n is not None:
                self._next_true_force = now_abs + TRUE_FORCE_PERIOD_S
                self._send_named_float("SIM_FTRU", true_force_n)

    def _send_named_float(self, name: str, value: float) -> None:
        """An extra NAMED_VALUE_FLOAT from the I/O thread (emulation only: the true force)."""
        bridge = self._bridge()
        if bridge is None or bridge.system_id is None:
            return
        ms = int((self._clock() - self._t0) * 1000) & 0xFFFFFFFF
        msg = bridge.m.MAVLink_named_value_float_message(ms, name.encode(), float(value))
        bridge.post(lambda: bridge.link.send(msg))
