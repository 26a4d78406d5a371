"""The service's status and run summary (payload_app.service_report) read off its parts, with
no controller and no bridge up: no service, no sockets."""

from __future__ import annotations

import logging
import math
from types import SimpleNamespace
from typing import Any, ClassVar

import pytest

from continuum_payload.errors import FailureTally
from estimation.base_accel import AutopilotClock, BaseAccelInput
from estimation.frames import AttitudeBuffer
from mavlink_bridge.api import Health
from payload_app.loop_stats import LatencyWindow, LoopStats
from payload_app.perch import PerchState
from payload_app.service_report import ServiceReport
from payload_app.telemetry import EstimateState, SampleLogRows

URL = "udpout:127.0.0.1:14560"


class Estimation:
    """The figures ServiceReport reads of payload_app.force_estimate.ForceEstimation."""

    imu_samples = 12
    estimates = 10
    samples_unpaired = 2
    unpaired_reasons: ClassVar[dict[str, int]] = {"no servo reading near the sample": 2}
    accel_reason = "ok"
    tares: ClassVar[list[dict[str, object]]] = [
        {"samples": 50, "from_t_s": 1.0, "to_t_s": 1.49, "commanded": False,
         "applied_t_s": 1.52}]

    def __init__(self) -> None:
        self.publish_latency = LatencyWindow()
        for latency_s in (0.0008, 0.0009, 0.0031):
            self.publish_latency.note(latency_s)

    def latest(self) -> tuple[EstimateState, float | None]:
        return EstimateState(3.0, (0.1, 0.2, 0.3), 0.37, True, "ok", (0.0, 0.0), False), 3.0


def report(**kw: Any) -> tuple[ServiceReport, LoopStats, LoopStats]:
    sup, imu = LoopStats("supervisor", 0.02), LoopStats("imu", 0.01)
    attitude = AttitudeBuffer(max_extrapolation_s=0.1, max_gap_s=0.5)
    args: dict[str, Any] = dict(
        controller=lambda: None, bridge=lambda: None, true_force_n=lambda: None,
        estimation=Estimation(), supervisor_stats=sup, imu_stats=imu,
        sample_rows=SampleLogRows(4), log_flushes=FailureTally(logging.getLogger("t"), "x"),
        accel=BaseAccelInput(attitude, AutopilotClock(), stale_s=0.2), connection=URL,
        autopilot_ever_heard=lambda: False, ready=lambda: True, health=lambda: Health.ACTIVE,
        perch_state=lambda: PerchState.IDLE, failsafe_text=lambda: "none",
        last_text=lambda: "Arm ready: tared, holding", now=lambda: 4.25)
    args.update(kw)
    return ServiceReport(**args), sup, imu


def test_the_status_is_the_published_estimate_and_state_without_servos_or_link() -> None:
    r, _sup, _imu = report()
    st = r.status()
    assert st.t_s == 4.25 and st.ready and st.health is Health.ACTIVE
    assert st.perch_state is PerchState.IDLE and st.failsafe == "none"
    assert st.force_base_n == (0.1, 0.2, 0.3) and st.estimate_valid and st.imu_samples == 12
    assert st.commanded_psi_deg == (0.0, 0.0) and st.measured_psi_deg is None
    assert not st.autopilot_up and not st.gcs_up and st.link == {}
    assert st.last_text == "Arm ready: tared, holding" and st.true_force_n is None


def test_the_run_summary_counts_the_loops_and_misses_since_ready() -> None:
    r, sup, imu = report()
    sup.record(0.0, 0.05, 0.06)  # late by more than its period: a miss before ready
    r.mark_ready()
    imu.record(1.0, 1.0, 1.02)  # busy for longer than its period: a miss after ready
    s = r.run_summary()
    assert s["t_s"] == 4.25 and s["imu_samples"] == 12 and s["estimates"] == 10
    assert s["loops"]["supervisor"]["deadline_misses"] == 1
    assert s["loops"]["supervisor"]["deadline_misses_since_ready"] == 0
    assert s["loops"]["imu"]["deadline_misses_since_ready"] == 1
    assert "controller" not in s["loops"]
    assert s["imu_samples_unpaired"] == 2 and s["log_write_errors"] == 0
    assert s["tares"] == Estimation.tares and s["tares"] is not Estimation.tares  # a copy
    assert s["imu_read_to_published_ms"] == {"n": 3, "p50": 0.9, "p99": 3.1, "max": 3.1}
    assert s["accel_samples"] == {"accepted": 0, "refused": 0}
    assert s["link_state"] == {"url": URL, "connected": False, "ever_opened": False,
                               "autopilot_heard": False, "last_error": ""}


def test_an_arm_without_mass_reports_no_acceleration_samples() -> None:
    r, _sup, _imu = report(accel=None)
    assert "accel_samples" not in r.run_summary()


def test_the_controllers_snapshot_gives_the_commanded_and_measured_bend() -> None:
    snap = SimpleNamespace(commanded_psi=(0.5, 0.0), measured_psi=(0.25, 0.0), deadline_misses=3,
                           ticks=40)
    controller = SimpleNamespace(snapshot=lambda: snap)
    r, _sup, _imu = report(controller=lambda: controller)
    st = r.status()
    assert st.commanded_psi_deg[0] == pytest.approx(math.degrees(0.5))
    assert st.measured_psi_deg is not None and st.deadline_misses["controller"] == 3
    assert r.run_summary()["loops"]["controller"] == {"iterations": 40, "deadline_misses": 3}
