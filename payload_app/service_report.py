"""What the service reports about itself: the status for the live view and the demo
(:meth:`ServiceReport.status`), the run summary logged on stop (:meth:`ServiceReport.run_summary`),
the autopilot link for ``run``'s exit message (:meth:`ServiceReport.link_summary`) and the
deadline misses counted from "Arm ready" (:meth:`ServiceReport.mark_ready`).

Change a figure of the run summary or the status here (a loop figure in
:func:`payload_app.telemetry.loops_report`). Everything here reads published values (the
controller's snapshot, the bridge's status, counters): any thread may call it.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Sequence
from typing import Any

from arm.controller import ArmController, ControllerSnapshot, DriveFaultError
from continuum_payload.errors import FailureTally
from estimation.base_accel import BaseAccelInput
from mavlink_bridge.api import Health
from mavlink_bridge.bridge import MavlinkBridge
from payload_app.force_estimate import ForceEstimation
from payload_app.loop_stats import LoopStats
from payload_app.perch import PerchState
from payload_app.telemetry import SampleLogRows, ServiceStatus, loops_report


class ServiceReport:
    """The service's status and run summary, read off its parts (module docstring).

    Args:
        controller, bridge, true_force_n: the parts once they are up (None before, and the
            true force only in emulation).
        estimation: the force estimation (IMU samples, estimates, pairing, acceleration).
        supervisor_stats, imu_stats: the two loops' accounting.
        sample_rows, log_flushes: the sample log's rows and the failed log flushes.
        accel: the base acceleration input, for an arm with mass (None: not used).
        connection: ``mavlink.connection``.
        autopilot_ever_heard, ready, health, perch_state, failsafe_text, last_text: the
            service's published state (``failsafe_text``: what the failsafe manager says is
            active).
        now: the service's time, s since it was built.
    """

    def __init__(self, *, controller: Callable[[], ArmController | None],
                 bridge: Callable[[], MavlinkBridge | None],
                 true_force_n: Callable[[], float | None], estimation: ForceEstimation,
                 supervisor_stats: LoopStats, imu_stats: LoopStats, sample_rows: SampleLogRows,
                 log_flushes: FailureTally, accel: BaseAccelInput | None, connection: str,
                 autopilot_ever_heard: Callable[[], bool], ready: Callable[[], bool],
                 health: Callable[[], Health], perch_state: Callable[[], PerchState],
                 failsafe_text: Callable[[], str], last_text: Callable[[], str],
                 now: Callable[[], float]) -> None:
        self._controller = controller
        self._bridge = bridge
        self._true_force_n = true_force_n
        self._estimation = estimation
        self._stats: Sequence[LoopStats] = (supervisor_stats, imu_stats)
        self._sample_rows = sample_rows
        self._log_flushes = log_flushes
        self._accel = accel
        self._connection = connection
        self._autopilot_ever_heard = autopilot_ever_heard
        self._ready = ready
        self._health = health
        self._perch_state = perch_state
        self._failsafe_text = failsafe_text
        self._last_text = last_text
        self._now = now
        self._misses_at_ready: dict[str, int] | None = None

    def mark_ready(self) -> None:
        """"Arm ready": the deadline misses from now on are counted apart (start-up moves and
        the bus bring-up excluded)."""
        self._misses_at_ready = self.deadline_misses()

    def _snapshot(self) -> ControllerSnapshot | None:
        controller = self._controller()
        if controller is None:
            return None
        with contextlib.suppress(DriveFaultError):
            return controller.snapshot()
        return None

    def deadline_misses(self) -> dict[str, int]:
        sup, imu = self._stats
        out = {"supervisor": sup.deadline_misses, "imu": imu.deadline_misses}
        snap = self._snapshot()
        if snap is not None:
            out["controller"] = snap.deadline_misses
        return out

    def status(self) -> ServiceStatus:
        est = self._estimation.latest()[0]
        cmd_deg: tuple[float, float] = (0.0, 0.0)
        meas_deg: tuple[float, float] | None = None
        ctrl_misses = 0
        snap = self._snapshot()
        if snap is not None:
            cmd_deg = (math.degrees(snap.commanded_psi[0]), math.degrees(snap.commanded_psi[1]))
            if snap.measured_psi is not None:
                meas_deg = (math.degrees(snap.measured_psi[0]),
                            math.degrees(snap.measured_psi[1]))
            ctrl_misses = snap.deadline_misses
        bridge = self._bridge()
        bs = bridge.status() if bridge is not None else None
        sup, imu = self._stats
        perch_state = self._perch_state()
        return ServiceStatus(
            t_s=self._now(), ready=self._ready(), health=self._health(),
            perch_state=perch_state, commanded_psi_deg=cmd_deg, measured_psi_deg=meas_deg,
            force_base_n=est.force_base_n, fmag_n=est.fmag_n, estimate_valid=est.valid,
            contact=est.contact, failsafe=self._failsafe_text(),
            autopilot_up=bs.autopilot_up if bs else False, gcs_up=bs.gcs_up if bs else False,
            link=bs.counters if bs else {}, imu_samples=self._estimation.imu_samples,
            deadline_misses={"controller": ctrl_misses, "supervisor": sup.deadline_misses,
                             "imu": imu.deadline_misses},
            true_force_n=self._true_force_n(), last_text=self._last_text(),
            accel_input=self._estimation.accel_reason,
        )

    def link_summary(self) -> dict[str, Any]:
        """The autopilot link for the run summary: URL, open now / ever, autopilot heard."""
        bridge = self._bridge()
        bs = bridge.status() if bridge is not None else None
        return {"url": self._connection,
                "connected": bool(bs and bs.connected),
                "ever_opened": bool(bridge is not None and bridge.link.ever_connected),
                "autopilot_heard": self._autopilot_ever_heard(),
                "last_error": bs.last_error if bs is not None else ""}

    def run_summary(self) -> dict[str, Any]:
        """Loop accounting since start (logged at INFO as ``run summary: {json}`` on stop):
        per loop its iterations, deadline misses (in all, and since "Arm ready": start-up
        moves and the bus bring-up excluded) and start jitter; IMU samples and estimates;
        IMU samples skipped as too far from any servo reading (``imu_samples_unpaired``, and
        ``imu_samples_unpaired_by_reason``: see
        :meth:`~payload_app.force_estimate.ForceEstimation.pairing_problem`); the tares
        applied (``tares``: the samples' span, the first sample estimated with each, whether
        commanded; times on the host clock of the sample log's ``t_s``);
        sample-log rows dropped and log writes/flushes that failed; link counters; for an arm
        with mass, the accelerometer samples converted and refused (no attitude at their
        time); from an IMU sample's bytes read to its estimate published (and its ARM_FORCE
        sent, with ``mavlink.force_on_sample``), over the last 2048 samples read from a port
        (``imu_read_to_published_ms``: n, p50, p99, max)."""
        snap = self._snapshot()
        loops = loops_report(snap, tuple(self._stats), self._misses_at_ready,
                             self.deadline_misses())
        bridge = self._bridge()
        bs = bridge.status() if bridge is not None else None
        est = self._estimation
        accel = self._accel
        return {"t_s": round(self._now(), 3), "loops": loops,
                "imu_samples": est.imu_samples,
                "estimates": est.estimates, "log_rows_dropped": self._sample_rows.dropped,
                "imu_samples_unpaired": est.samples_unpaired,
                "imu_samples_unpaired_by_reason": dict(est.unpaired_reasons),
                "imu_read_to_published_ms": est.publish_latency.summary_ms(),
                "tares": list(est.tares),
                "log_write_errors": (self._sample_rows.writes.failures
                                     + self._log_flushes.failures),
                "link": bs.counters if bs is not None else {},
                "link_state": self.link_summary(),
                **({"accel_samples": {"accepted": accel.accepted, "refused": accel.rejected}}
                   if accel is not None else {})}
