"""What the service takes from the autopilot about the vehicle: its attitude (ATTITUDE_QUATERNION)
and, for an arm with mass, the base's acceleration (HIGHRES_IMU/SCALED_IMU rotated into NED with
the attitude at the autopilot time it was measured, issue 12), and what the service says when
that acceleration goes stale or comes back.

Change how an attitude or an accelerometer sample is taken in here; what the force estimate
does with them is :mod:`payload_app.force_estimate`.

Threads: the bridge's I/O thread pushes the samples (the buffers are thread-safe); the IMU loop
reads them; :meth:`VehicleInputs.announce_accel` runs on the supervisor loop.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from estimation.base_accel import AutopilotClock, BaseAccelInput
from estimation.frames import AttitudeBuffer
from mavlink_bridge.api import AccelerometerSample, AttitudeSample
from mavlink_bridge.bridge import Severity

log = logging.getLogger("payload_app")


class VehicleInputs:
    """The vehicle's attitude and acceleration as received (see the module docstring).

    Args:
        accel_stale_s: ``estimator.accel_stale_s``.
        uses_accel: the arm has mass (its self-load needs the base's acceleration); without
            it accelerometer samples are ignored and nothing is announced.
    """

    def __init__(self, *, accel_stale_s: float, uses_accel: bool) -> None:
        self.attitude = AttitudeBuffer(max_extrapolation_s=0.1, max_gap_s=0.5)
        self.autopilot_clock = AutopilotClock()
        self.accel = BaseAccelInput(self.attitude, self.autopilot_clock, stale_s=accel_stale_s)
        self.uses_accel = uses_accel
        self._latest_attitude: NDArray[np.float64] | None = None
        self._accel_said = ""  # the last acceleration state announced (STATUSTEXT, log)

    def on_attitude(self, sample: AttitudeSample) -> None:
        q = np.asarray(sample.q_wxyz, dtype=float)
        if self.attitude.push(sample.t_monotonic_s, q):
            self._latest_attitude = q
            self.autopilot_clock.observe(sample.time_boot_ms * 1e-3, sample.t_monotonic_s)

    def on_acceleration(self, sample: AccelerometerSample) -> None:
        if self.uses_accel:
            self.accel.push(sample.t_monotonic_s, sample.time_boot_s,
                            sample.specific_force_body_mps2)

    def latest_attitude(self) -> NDArray[np.float64] | None:
        """The last attitude accepted, q_ned_body (w, x, y, z); None before the first."""
        return self._latest_attitude

    def announce_accel(self, *, tared: bool, accel_reason: str,
                       say: Callable[[str, int], None]) -> None:
        """Say when the acceleration input goes stale or comes back (STATUSTEXT and log): the
        force estimate's covariance is wider meanwhile (``estimation.selfload``).
        ``accel_reason``: the force estimate's (``"ok"`` when it used the acceleration)."""
        if not self.uses_accel or not tared:
            return
        ok = accel_reason == "ok"
        state = "ok" if ok else "stale"
        if state == self._accel_said:
            return
        first = not self._accel_said
        self._accel_said = state
        if first and ok:
            return  # the normal start: nothing to say
        if ok:
            log.info("acceleration input back: self-load estimated with it")
            say("Accel input back", Severity.INFO)
        else:
            log.warning("acceleration input unusable (%s): force covariance widened",
                        accel_reason)
            say("Accel input stale: force sigma widened", Severity.WARNING)
