"""What the service publishes and records: the latest estimate, the telemetry snapshot, the
status for the live view, the sample-log rows and their writer, the loop accounting of the run
summary.

Change the telemetry the bridge streams in :func:`telemetry_state`, a sample-log column in
:data:`APP_COLUMNS` and :func:`sample_log_row`, a run-summary figure in :func:`loops_report`
(or :meth:`payload_app.service_report.ServiceReport.run_summary`, which assembles the rest),
the HEARTBEAT's health in :func:`service_health`.

Threads: the IMU loop offers rows to a :class:`SampleLogRows` (appends only: a deque append is
atomic), its writer thread takes them in batches; nothing else here holds state.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from arm.controller import ControllerSnapshot
from continuum_payload.errors import FailureTally
from estimation.estimators import ForceSample
from estimation.replay import log_columns, sample_log_fields
from mavlink_bridge.api import Health, TelemetryState
from payload_app.failsafe import MAV_STATE_CRITICAL, MAV_STATE_EMERGENCY
from payload_app.loop_stats import LoopStats
from payload_app.perch import PerchState

log = logging.getLogger("payload_app")

LOG_BATCH_S = 0.1  # the sample-log writer wakes this often and writes what has come
LOG_ROWS_MAX = 4096  # rows waiting for the writer beyond this are dropped (and counted)


@dataclass(frozen=True, slots=True)
class EstimateState:
    t_s: float
    force_base_n: tuple[float, float, float]
    fmag_n: float
    valid: bool
    reason: str
    psi_measured: tuple[float, float]
    contact: bool
    # the estimator's 1σ of this sample's estimate (before the low-pass), N; NaN when invalid
    sigma_n: tuple[float, float, float] = (math.nan, math.nan, math.nan)


@dataclass(frozen=True, slots=True)
class ServiceStatus:
    """A snapshot for the live view and the demo's summary."""

    t_s: float
    ready: bool
    health: Health
    perch_state: PerchState
    commanded_psi_deg: tuple[float, float]
    measured_psi_deg: tuple[float, float] | None
    force_base_n: tuple[float, float, float]
    fmag_n: float
    estimate_valid: bool
    contact: bool
    failsafe: str
    autopilot_up: bool
    gcs_up: bool
    link: dict[str, int]
    imu_samples: int
    deadline_misses: dict[str, int]
    true_force_n: float | None
    last_text: str
    # the autopilot's acceleration input: "ok", why it is not used now (stale, none received),
    # or "not used (massless arm)"
    accel_input: str = ""


def telemetry_state(est: EstimateState, perch_state: PerchState, health: Health
                    ) -> TelemetryState:
    """The bridge's telemetry from the latest estimate; θ and δ are the configuration the
    estimator measured (from the tip attitude), not the servos' reading."""
    psi = est.psi_measured
    return TelemetryState(
        force_base_n=est.force_base_n,
        theta_deg=math.degrees(psi[0]),
        delta_deg=math.degrees(psi[1]),
        fmag_n=est.fmag_n,
        contact=est.contact,
        perch_state=int(perch_state),
        health=health,
        sample_time_s=est.t_s if est.t_s > 0.0 else None,
    )


def service_health(system_status: int, ready: bool) -> Health:
    """The HEARTBEAT's health: BOOT while starting (before the tare: no IMU sample yet, or too
    few), EMERGENCY whenever a failsafe is active (``system_status`` MAV_STATE_EMERGENCY, also
    while starting: an IMU that never sends, no autopilot), else CRITICAL while a cause is
    present but not yet raised (MAV_STATE_CRITICAL), ACTIVE."""
    if system_status == MAV_STATE_EMERGENCY:
        return Health.EMERGENCY
    if not ready:
        return Health.BOOT
    if system_status == MAV_STATE_CRITICAL:
        return Health.CRITICAL
    return Health.ACTIVE


def loops_report(snap: ControllerSnapshot | None, stats: tuple[LoopStats, ...],
                 misses_at_ready: Mapping[str, int] | None,
                 misses_now: Mapping[str, int]) -> dict[str, Any]:
    """The run summary's ``loops``: per loop its iterations, deadline misses (in all, and
    since "Arm ready" when ``misses_at_ready`` is known) and start jitter."""
    loops: dict[str, Any] = {}
    if snap is not None:
        loops["controller"] = {"iterations": snap.ticks,
                               "deadline_misses": snap.deadline_misses}
    for s in stats:
        loops[s.name] = s.report().as_dict()
    if misses_at_ready is not None:
        for name, loop in loops.items():
            if name in misses_now and name in misses_at_ready:
                loop["deadline_misses_since_ready"] = misses_now[name] - misses_at_ready[name]
    return loops


# ------------------------------------------------------------------------------------------
# Sample log (the estim part's log format, plus the app's columns at the end)
# ------------------------------------------------------------------------------------------
APP_COLUMNS = ("fx_n", "fy_n", "fz_n", "fmag_n", "sigma_x_n", "sigma_y_n", "sigma_z_n",
               "valid", "contact", "perch_state", "theta_meas_rad", "delta_meas_rad")


def sample_log_columns(n_tendons: int) -> list[str]:
    """The estimator log's columns (what ``continuum-payload estimate`` replays), then ours."""
    return log_columns(n_tendons) + list(APP_COLUMNS)


def sample_log_row(fs: ForceSample, est: EstimateState, perch_state: PerchState,
                   n: int) -> list[str]:
    row = sample_log_fields(fs, n)
    row += [_g(v) for v in est.force_base_n] + [_g(est.fmag_n)] + [_g(v) for v in est.sigma_n]
    row += [str(int(est.valid)), str(int(est.contact)), str(int(perch_state)),
            _g(est.psi_measured[0]), _g(est.psi_measured[1])]
    return row


def _g(v: float) -> str:
    return f"{float(v):.9g}"


def csv_line(fields: list[str]) -> bytes:
    """One CSV line. Every field here is a number, a column name or "nan": none needs quoting
    (tests/app check the column names, where a future one could)."""
    return (",".join(fields) + "\n").encode()


class LineSink(Protocol):
    def write(self, data: bytes) -> object: ...


class SampleLogRows:
    """The sample-log rows between the IMU loop (:meth:`offer`, never blocks) and the log
    writer thread (:meth:`run`), which formats and writes them in batches every
    ``LOG_BATCH_S`` (a per-row queue hand-off woke the writer 100 times/s). Rows beyond
    ``max_rows`` waiting are dropped and counted (a full or slow disk must not stall the
    loop); writes that fail are tallied (the first is logged)."""

    def __init__(self, n_tendons: int, *, max_rows: int = LOG_ROWS_MAX,
                 batch_s: float = LOG_BATCH_S) -> None:
        self.n_tendons = n_tendons
        self.max_rows = max_rows
        self.batch_s = batch_s
        self.rows: deque[tuple[ForceSample, EstimateState, PerchState]] = deque()
        #: set to make the writer write what is left and return
        self.wake = threading.Event()
        self.dropped = 0
        self.writes = FailureTally(log, "sample log write")

    def offer(self, fs: ForceSample, state: EstimateState, perch_state: PerchState) -> None:
        if len(self.rows) < self.max_rows:
            self.rows.append((fs, state, perch_state))
        else:  # the writer is stuck (a full or slow disk): count, never block the loop
            self.dropped += 1

    def run(self, sink: LineSink | None) -> None:
        """The writer thread: writes to ``sink`` (rows are only taken when it is None) until
        :attr:`wake` is set, then writes what is left and returns."""
        rows = self.rows
        while True:
            stopping = self.wake.wait(self.batch_s)
            while rows:
                fs, state, perch_state = rows.popleft()
                if sink is not None:
                    self.writes.call(sink.write, csv_line(
                        sample_log_row(fs, state, perch_state, self.n_tendons)))
            if stopping:
                return
