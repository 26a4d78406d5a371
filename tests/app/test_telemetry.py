"""The service's telemetry and sample-log parts (payload_app.telemetry) on their own: no
service, no sockets."""

from __future__ import annotations

import math

import numpy as np

from estimation.estimators import ForceSample
from estimation.force import tip_rotation_uv
from mavlink_bridge.api import Health
from payload_app.failsafe import MAV_STATE_ACTIVE, MAV_STATE_CRITICAL, MAV_STATE_EMERGENCY
from payload_app.loop_stats import LoopStats
from payload_app.perch import PerchState
from payload_app.telemetry import (
    EstimateState,
    SampleLogRows,
    loops_report,
    sample_log_columns,
    service_health,
    telemetry_state,
)


def _row(t: float) -> tuple[ForceSample, EstimateState]:
    fs = ForceSample.make(t, tip_rotation_uv([0.3, 0.0]), np.array([0.3, 0.0]))
    est = EstimateState(t, (0.1, 0.0, 0.2), math.hypot(0.1, 0.2), True, "", (0.3, 0.0), False)
    return fs, est


class Sink:
    def __init__(self, fail: bool = False) -> None:
        self.lines: list[bytes] = []
        self.fail = fail

    def write(self, data: bytes) -> None:
        if self.fail:
            raise OSError(28, "No space left on device")
        self.lines.append(data)


def test_the_writer_writes_every_offered_row_as_a_line_of_the_logs_columns() -> None:
    rows = SampleLogRows(4, batch_s=0.001)
    for i in range(5):
        rows.offer(*_row(1.0 + i), PerchState.APPROACH)
    rows.wake.set()  # stopping: the writer writes what is left and returns
    sink = Sink()
    rows.run(sink)
    assert len(sink.lines) == 5 and not rows.rows
    fields = sink.lines[0].decode().rstrip("\n").split(",")
    cols = sample_log_columns(4)
    assert len(fields) == len(cols)
    assert fields[cols.index("perch_state")] == str(int(PerchState.APPROACH))


def test_rows_beyond_the_limit_are_dropped_and_failed_writes_counted() -> None:
    rows = SampleLogRows(4, max_rows=3, batch_s=0.001)
    for i in range(5):
        rows.offer(*_row(float(i)), PerchState.IDLE)
    assert len(rows.rows) == 3 and rows.dropped == 2
    rows.wake.set()
    rows.run(Sink(fail=True))
    assert rows.writes.failures == 3 and not rows.rows


def test_telemetry_is_the_latest_estimate_with_the_published_perch_state() -> None:
    _fs, est = _row(2.5)
    tel = telemetry_state(est, PerchState.CONTACT, Health.ACTIVE)
    assert tel.theta_deg == math.degrees(0.3) and tel.fmag_n == est.fmag_n
    assert tel.perch_state == int(PerchState.CONTACT) and tel.sample_time_s == 2.5
    starting = EstimateState(0.0, (0.0, 0.0, 0.0), 0.0, False, "starting", (0.0, 0.0), False)
    assert telemetry_state(starting, PerchState.IDLE, Health.BOOT).sample_time_s is None


def test_deadline_misses_since_ready_are_counted_from_the_ready_figures() -> None:
    stats = LoopStats("imu", 0.01)
    loops = loops_report(None, (stats,), {"imu": 2}, {"imu": 5})
    assert loops["imu"]["deadline_misses_since_ready"] == 3 and "controller" not in loops
    assert "deadline_misses_since_ready" not in loops_report(None, (stats,), None, {})["imu"]


def test_the_health_is_boot_until_ready_and_emergency_in_a_failsafe() -> None:
    assert service_health(MAV_STATE_ACTIVE, ready=False) is Health.BOOT
    assert service_health(MAV_STATE_EMERGENCY, ready=False) is Health.EMERGENCY
    assert service_health(MAV_STATE_CRITICAL, ready=True) is Health.CRITICAL
    assert service_health(MAV_STATE_ACTIVE, ready=True) is Health.ACTIVE
