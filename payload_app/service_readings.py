"""What the service's users read of it: the perch's log and listeners, the contacts, the
peak force, the counts of the IMU loop, readiness, health and the telemetry snapshot.

:class:`ServiceReadings` is the read-only face of :class:`payload_app.runtime.PayloadService`
(its base class): each reading is the part's own published value, so reading never takes the
service's lock. A new figure the demos, the tests or the bridge read of the service goes here;
the status for the live view and the run summary go to :mod:`payload_app.service_report`.
"""

from __future__ import annotations

from collections.abc import Callable

from mavlink_bridge.api import Health, TelemetryState
from payload_app.failsafe import FailsafeManager
from payload_app.force_estimate import ForceEstimation
from payload_app.motion_actions import MotionActions
from payload_app.perch import PerchState
from payload_app.supervision import Supervision
from payload_app.telemetry import service_health, telemetry_state


class ServiceReadings:
    """The readings (see the module docstring) of the parts the service holds."""

    actions: MotionActions
    supervision: Supervision
    estimation: ForceEstimation
    failsafe: FailsafeManager
    _ready: bool

    @property
    def on_perch_state(self) -> list[Callable[[PerchState], None]]:
        """Listeners called on every perch state change (the supervisor's thread)."""
        return self.actions.listeners

    @property
    def perch_log(self) -> list[tuple[float, str, str]]:
        """(t since start, old state, new state) of every perch state change."""
        return self.actions.perch_log

    @property
    def contact_events(self) -> list[tuple[float, float]]:
        """(t since start, force) of every contact the perch sequence detected."""
        return self.actions.contact_events

    @property
    def peak_force_n(self) -> float:
        """The largest force estimated while in contact (ARM_CONT = 1), N."""
        return self.actions.peak_force_n

    @property
    def autopilot_ever_heard(self) -> bool:
        """True once an autopilot's heartbeat has been heard since start."""
        return self.supervision.autopilot_ever_heard

    @property
    def ready(self) -> bool:
        return self._ready

    @property
    def imu_samples(self) -> int:
        """IMU samples read since start."""
        return self.estimation.imu_samples

    @property
    def estimates(self) -> int:
        """Force estimates published since start."""
        return self.estimation.estimates

    @property
    def samples_unpaired(self) -> int:
        """IMU samples skipped as too far from any servo reading."""
        return self.estimation.samples_unpaired

    @property
    def health(self) -> Health:
        """:func:`payload_app.telemetry.service_health` of the failsafes and readiness."""
        return service_health(self.failsafe.system_status, self._ready)

    def telemetry_snapshot(self) -> TelemetryState:
        est = self.estimation.latest()[0]
        return telemetry_state(est, self.actions.perch_state, self.health)
