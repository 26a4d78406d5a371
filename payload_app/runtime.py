"""The payload service: owns the parts, runs the loops, implements the MAVLink handler.

:class:`PayloadService` is the facade: it builds the parts, starts and stops them in order,
runs the IMU and supervisor loops, and hands each MAVLink callback to the part it is for.
Where a change goes:

- :mod:`payload_app.commanding` — what a command does or why it is refused, a mission item's
  command, what a parameter change applies;
- :mod:`payload_app.motion_actions` — the perch sequence's arm moves, the compliant approach,
  the COMMAND_ACK progress of a running move or perch;
- :mod:`payload_app.supervision` — the failsafes' inputs and the arm action each takes, the
  thread rule's failsafe, the hold on GCS loss, what the log says about the autopilot link;
- :mod:`payload_app.telemetry` — the published estimate, the telemetry and status snapshots,
  the sample-log rows and their writer, the run summary's loop figures;
- :mod:`payload_app.force_estimate` — the force estimate of each IMU sample, the published
  estimate, the tare;
- here — start-up and shut-down, the loops, the MAVLink callbacks handed to those parts.

Parts and their owners (one owner per piece of state):

- servo bus + :class:`arm.controller.ArmController` — the controller's own thread at
  ``servos.control_rate_hz``; everyone else only calls its thread-safe command methods;
- IMU source, estimator, low-pass, contact flag, sample log — the **IMU loop** thread (one
  estimate per IMU sample, :mod:`payload_app.force_estimate`); it publishes the latest
  estimate under that part's lock;
- perch state machine, failsafe manager, mission follower, running command actions — the
  **supervisor loop** at the control rate; command handlers (bridge thread) touch them only
  under ``_lock``;
- the MAVLink link, heartbeat (1 Hz), telemetry streams, params — the
  :class:`mavlink_bridge.MavlinkBridge` I/O thread; ``telemetry_snapshot()`` reads published
  values only;
- between them only published values: the controller's immutable snapshot (read without its
  lock), the latest estimate (``ForceEstimation.latest``), the perch state the supervisor
  publishes (:attr:`~payload_app.motion_actions.MotionActions.perch_state`), and the IMU gaps
  the IMU loop notes for the supervisor (a :class:`~payload_app.loop_stats.GapLog`, which
  loses no update);
- the emulated world (servo emulator with the plant, IMU emulator, bar) when the drivers are
  ``emulated``.

Threads that die (:mod:`payload_app.thread_guard`): an uncaught exception in any thread is
logged with its traceback and raises the ``internal_fault`` failsafe (hold, STATUSTEXT). The
IMU loop, the supervisor, the log writer and the MAVLink I/O thread are then restarted (at most
3 times a minute each); the arm controller, the emulators, the sim world and any other thread
end the process (``run`` exits 70 after the safe stop; systemd restarts it).

Start-up order: logs → servos (bus configured, controller holding, arm stowed at rest) → IMU →
estimator → MAVLink (heartbeats from now on, health BOOT; commands are TEMPORARILY_REJECTED
until ready) → loops → tare of the unloaded arm → ready (ACTIVE). Shut-down (:meth:`stop`,
called on SIGINT/SIGTERM by ``run``): stop accepting commands, abort a perch, finish or cancel
the motion, stow or limp per ``failsafe.shutdown_action``, torque off, stop the loops, close the
link and flush the logs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from arm.controller import (
    ArmController,
    ControllerSnapshot,
    DriveFaultError,
)
from arm.errors import ArmError
from arm.servo_bus import ServoBusError, open_servo_bus
from continuum_payload.errors import (
    ContinuumPayloadError,
    FailureTally,
    PayloadInitError,
    best_effort,
)
from estimation.base_accel import AutopilotClock, BaseAccelInput
from estimation.contact import ContactDetector
from estimation.estimators import ForceEstimator
from estimation.frames import AttitudeBuffer
from estimation.imu import ImuSource, create_imu_source
from estimation.selfload import has_self_load
from mavlink_bridge.api import (
    AccelerometerSample,
    ActionReporter,
    AttitudeSample,
    AutopilotState,
    CommandOutcome,
    CommandRequest,
    CommandResult,
    Health,
    Mission,
    MissionCurrent,
    PayloadHandlerBase,
    PeerKind,
    TelemetryState,
)
from mavlink_bridge.autopilot import MISSION_CURRENT_INTERVAL_S
from mavlink_bridge.bridge import BridgeConfig, MavlinkBridge, Severity
from mavlink_bridge.commands import (
    CommandLimits,
)
from mavlink_bridge.link import TlogWriter
from mavlink_bridge.params import ParamStore
from mavlink_bridge.security import Commander
from payload_app.assembly import (
    StartupError,
    frame_calibration_from_config,
    servo_bus_config,
    tendon_mapping_from_config,
    world_for,
)
from payload_app.commanding import Commanding, as_payload_command
from payload_app.compliance import ApproachCompliance
from payload_app.config import PARAM_TABLE, Config, ConfigError, effective_mapping, with_values
from payload_app.failsafe import (
    MAV_STATE_CRITICAL,
    MAV_STATE_EMERGENCY,
    FailsafeManager,
    FailsafeSettings,
)
from payload_app.force_estimate import ForceEstimation
from payload_app.log_files import RotatingLog, RunRecord
from payload_app.loop_stats import LoopStats
from payload_app.mission_follow import (
    MissionEntry,
    MissionFollower,
)
from payload_app.motion_actions import MotionAction, MotionActions, PerchActionState
from payload_app.perch import (
    PerchMachine,
    PerchSettings,
    PerchState,
)
from payload_app.supervision import Supervision
from payload_app.telemetry import (
    EstimateState,
    SampleLogRows,
    ServiceStatus,
    loops_report,
    sample_log_columns,
    telemetry_state,
)
from payload_app.telemetry import csv_line as _csv_line
from payload_app.thread_guard import ThreadFault, ThreadGuard

log = logging.getLogger("payload_app")


T = TypeVar("T")



# ------------------------------------------------------------------------------------------
# Small pure helpers
# ------------------------------------------------------------------------------------------
class LowPass3:
    """First-order low-pass on a 3-vector with a cut-off in Hz (time-step aware)."""

    def __init__(self, cutoff_hz: float) -> None:
        self.cutoff_hz = cutoff_hz
        self._y: tuple[float, float, float] | None = None
        self._t: float | None = None

    def reset(self) -> None:
        self._y = self._t = None

    def __call__(self, t_s: float, x: Any) -> tuple[float, float, float]:
        x0, x1, x2 = (float(v) for v in x)
        if self._y is None or self._t is None or t_s <= self._t:
            self._y, self._t = (x0, x1, x2), t_s
            return self._y
        a = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * (t_s - self._t))
        y0, y1, y2 = self._y
        self._y = (y0 + a * (x0 - y0), y1 + a * (x1 - y1), y2 + a * (x2 - y2))
        self._t = t_s
        return self._y


def config_values_for_params(cfg: Config) -> dict[str, Any]:
    """Our effective config as ``{"section.key": value}``, the form
    :class:`mavlink_bridge.params.ParamStore` takes (each parameter names its config key)."""
    out: dict[str, Any] = {}
    for section, values in effective_mapping(cfg).items():
        for key, value in values.items():
            out[f"{section}.{key}"] = value
    return out


def with_persisted_params(cfg: Config) -> Config:
    """``cfg`` with the parameter values a GCS set, as ``mavlink.param_file`` persisted them:
    they win over the config file at start (README, Parameters), so that what a GCS reads
    back is also what the perch, estimator and failsafes use. Values the config's cross-key
    rules refuse leave ``cfg`` as it is, with a warning."""
    m = cfg.mavlink
    if not m.param_file or not Path(m.param_file).exists():
        return cfg
    configured = config_values_for_params(cfg)
    store = ParamStore(PARAM_TABLE, path=Path(m.param_file), config_values=configured)
    changed = {key: value for key, value in store.config_overrides().items()
               if value != configured.get(key)}
    if not changed:
        return cfg
    try:
        out = with_values(cfg, changed)
    except ConfigError as exc:
        log.warning("%s: the persisted parameters are not applied (%s); the config's values "
                    "are used", m.param_file, exc)
        return cfg
    log.info("parameters persisted in %s applied: %s", m.param_file,
             ", ".join(f"{k} = {v}" for k, v in changed.items()))
    return out


def retry_startup(part: str, step: Callable[[], T], *, attempts: int = 3,
                  retry_delay_s: float = 0.5, undo: Callable[[], object] | None = None) -> T:
    """Run the start-up ``step`` of ``part``, and again (up to ``attempts`` times in all) when
    it fails in a way a second try may not: servos still powering up, or an emulator thread
    not yet scheduled, miss the first PINGs. Before each retry ``undo`` cleans up what the
    failed attempt left. An init error (:class:`PayloadInitError`: a bad setting, a missing
    port, the wrong servo model) is not retried: the same step fails the same way. Operation
    errors (a servo that did not answer, a request outside the workspace) and OS errors are.
    Raises :class:`StartupError` ``"<part>: <error>"``."""
    attempt = 1
    while True:
        try:
            return step()
        except (ContinuumPayloadError, OSError, ValueError) as exc:
            if undo is not None:
                best_effort(log, f"{part}: clean-up after a failed attempt", undo)
            if attempt >= attempts or isinstance(exc, PayloadInitError):
                raise StartupError(f"{part}: {exc}") from None
            log.warning("%s: %s; retrying (%d/%d)", part, exc, attempt, attempts)
            attempt += 1
            time.sleep(retry_delay_s)


def bridge_config(cfg: Config, connection: str | None = None) -> BridgeConfig:
    m = cfg.mavlink
    return BridgeConfig(
        connection=connection or m.connection,
        baud=m.baud,
        system_id=None if m.system_id == "auto" else int(m.system_id),
        component_id=m.component_id,
        signing_key_file=Path(m.signing_key_file) if m.signing_key_file else None,
        allowed_commanders=tuple(Commander.parse(c.replace(":*", "")) for c in
                                 m.allowed_commanders),
        heartbeat_hz=m.heartbeat_rate_hz,
        download_mission=True,
        # the base's acceleration only matters for an arm with mass (its self-load)
        request_acceleration=has_self_load(cfg.arm),
    )


def estimator_options(cfg: Config) -> dict[str, Any]:
    e = cfg.estimator
    opts: dict[str, Any] = {"imu_sigma_deg": e.imu_sigma_deg, "unseen_sigma_n": e.unseen_sigma_n,
                            "pretension_n": cfg.servos.pretension_n}
    if e.kind in ("paper", "directional"):
        opts["average_n"] = e.average_samples
    if e.kind in ("directional", "observer") and e.prior != "none":
        opts["prior"] = e.prior
    return opts


class PayloadService(PayloadHandlerBase):
    """The whole service (see the module docstring).

    Args:
        cfg: the validated config.
        connection: overrides ``mavlink.connection`` (the demo's mocked autopilot).
        attitude_for_sim: in emulation, where the IMU emulator gets the vehicle attitude;
            default: the latest attitude received from the autopilot.
        guard: the process's :class:`ThreadGuard` (``run`` and ``demo`` pass theirs and end
            the process when it turns fatal); default: one of its own, installed from
            :meth:`start` to :meth:`stop` unless another is installed already.
    """

    RESTARTED_THREADS = ("log-writer", "imu-loop", "supervisor", "mavlink-io")

    def __init__(self, cfg: Config, *, connection: str | None = None,
                 attitude_for_sim: Callable[[], NDArray[np.float64] | None] | None = None,
                 vehicle_for_sim: Any = None,
                 clock: Callable[[], float] = time.monotonic,
                 guard: ThreadGuard | None = None) -> None:
        cfg = with_persisted_params(cfg)
        self.cfg = cfg
        self._own_guard = guard is None
        self.guard = guard if guard is not None else ThreadGuard()
        self._installed_guard = False
        self._connection = connection
        self._clock = clock
        self._t0 = clock()
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._ready = False
        self._stopping = False
        self.calibration = frame_calibration_from_config(cfg)
        self.attitude = AttitudeBuffer(max_extrapolation_s=0.1, max_gap_s=0.5)
        # the base's acceleration for the arm's self-load (issue 12): HIGHRES_IMU/SCALED_IMU
        # rotated into NED with the attitude at the autopilot time it was measured
        self.autopilot_clock = AutopilotClock()
        self.accel = BaseAccelInput(self.attitude, self.autopilot_clock,
                                    stale_s=cfg.estimator.accel_stale_s)
        self._uses_accel = has_self_load(cfg.arm)
        self._accel_said = ""  # the last acceleration state announced (STATUSTEXT, log)
        self._latest_attitude: NDArray[np.float64] | None = None
        self._attitude_for_sim = attitude_for_sim
        # the emulated world's vehicle (attitude, acceleration): assembly.VehicleProvider
        self._vehicle_for_sim = vehicle_for_sim
        self.perch = PerchMachine(PerchSettings.from_config(cfg))
        self.compliance = ApproachCompliance(
            gain=cfg.perch.approach_compliance,
            max_yield_rad=math.radians(cfg.perch.approach_max_yield_deg))
        self.actions = MotionActions(self.perch, self.compliance,
                                     controller=lambda: self.controller,
                                     theta_max_rad=cfg.arm.theta_max_deg * math.pi / 180.0,
                                     say=self._text, now=self.now,
                                     on_state_changed=self._sim_perch_state)
        self.failsafe = FailsafeManager(FailsafeSettings.from_config(cfg))
        self.supervision = Supervision(
            self.failsafe, self.perch, self.actions, controller=lambda: self.controller,
            estimator=lambda: self.estimator, reset_filter=lambda: self.lowpass.reset(),
            say=self._text, servo_fault_after_failures=cfg.failsafe.servo_fault_after_failures,
            connection=cfg.mavlink.connection, link_timeout_s=cfg.mavlink.link_timeout_s)
        self.follower = MissionFollower(
            theta_max_deg=cfg.arm.theta_max_deg,
            # release + stow, and the MISSION_CURRENT period: the item may have started up to
            # that long before we saw it (the flight test stowed just after the item ended)
            release_time_s=2.0 * cfg.perch.move_time_s + 1.0 + MISSION_CURRENT_INTERVAL_S,
            refresh_s=cfg.mavlink.mission_refresh_s)
        self.lowpass = LowPass3(cfg.estimator.filter_cutoff_hz)
        self.contact = ContactDetector(cfg.estimator.contact_threshold_n,
                                       cfg.estimator.release_threshold_n,
                                       debounce_on_s=cfg.estimator.contact_debounce_s,
                                       debounce_off_s=cfg.estimator.contact_debounce_s)
        self.commanding = Commanding(
            cfg, self.perch, self.failsafe, self.actions, self.contact,
            ready=lambda: self._ready, stopping=lambda: self._stopping,
            command_limits=self._command_limits,
            request_tare=lambda a: self.estimation.request_tare(a),
            swap_estimator=self._swap_estimator, set_filter_cutoff=self._set_filter_cutoff,
            say=self._text, now=self.now)
        self.mapping = tendon_mapping_from_config(cfg)
        self.sim: Any = None
        self.servo_emulator: Any = None
        self.controller: ArmController | None = None
        self._opened_bus: Any = None
        self.imu: ImuSource | None = None
        self.estimator: ForceEstimator | None = None
        self.bridge: MavlinkBridge | None = None
        self._tlog: TlogWriter | None = None
        self._samples_log: RotatingLog | None = None
        self._run_record: RunRecord | None = None
        self._run_started: dict[str, Any] = {}
        self._threads: list[threading.Thread] = []
        # when the IMU loop started reading: the IMU's start-up grace counts from here (the
        # bring-up before it, servos and link, can take a second on a loaded machine)
        self._imu_started_s: float | None = None
        #: no GCS heartbeat for LINK_TIMEOUT (bridge thread writes, supervisor reads)
        self._gcs_link_down = False
        self._misses_at_ready: dict[str, int] | None = None
        # Sample-log rows, appended by the IMU loop and written in batches by the log writer
        self._sample_rows = SampleLogRows(cfg.arm.n_tendons)
        self._writer_thread: threading.Thread | None = None
        # log flushes (IMU loop) that failed: the first of a run is logged, the rest counted
        # (run summary: log_write_errors, with the sample-log writes that failed)
        self._log_flushes = FailureTally(log, "log flush")
        self._next_sim = 0.0
        self._next_mission_check = 0.0
        self.messages_text: deque[str] = deque(maxlen=50)
        period = 1.0 / cfg.servos.control_rate_hz
        self.supervisor_stats = LoopStats("supervisor", period)
        self.imu_stats = LoopStats("imu", 1.0 / cfg.imu.rate_hz)
        self.latency_probe: Callable[[float], None] | None = None  # bench: IMU sample t_host_s
        self.estimation = ForceEstimation(
            cfg.arm, attitude=self.attitude, calibration=self.calibration, accel=self.accel,
            uses_accel=self._uses_accel, lowpass=self.lowpass, contact=self.contact,
            controller=lambda: self.controller, estimator=lambda: self.estimator,
            control_rate_hz=cfg.servos.control_rate_hz,
            tare_samples=cfg.estimator.tare_samples, sample_rows=self._sample_rows,
            logging=lambda: self._samples_log is not None,
            perch_state=lambda: self._perch_state, on_estimate=self._send_force_now,
            latency_probe=lambda: self.latency_probe, say=self._text)

    # ------------------------------------------------------------------ config adapters
    def now(self) -> float:
        return self._clock() - self._t0

    # ------------------------------------------------------------------ the running actions
    # (payload_app.motion_actions owns them; these name what other modules and stop() read)
    @property
    def _perch_state(self) -> PerchState:
        """The perch state as the supervisor last published it, for other threads."""
        return self.actions.perch_state

    @property
    def _motion_action(self) -> MotionAction | None:
        return self.actions.motion_action

    @property
    def _perch_action(self) -> PerchActionState | None:
        return self.actions.perch_action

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
        """The largest force estimated while in contact or perched."""
        return self.actions.peak_force_n

    # (payload_app.supervision owns the failsafe action and the link's state)
    @property
    def _failsafe_action(self) -> str | None:
        return self.supervision.action

    @property
    def _link_started_s(self) -> float | None:
        """When the MAVLink link started (the autopilot's start-up grace counts from it)."""
        return self.supervision.link_started_s

    @_link_started_s.setter
    def _link_started_s(self, t: float | None) -> None:
        self.supervision.link_started_s = t

    def _sim_perch_state(self, state: PerchState) -> None:
        if self.sim is not None:
            self.sim.on_perch_state(state.name)

    # ------------------------------------------------------------------ start-up
    def start(self) -> None:
        """Bring the parts up in order; raises :class:`StartupError` naming the part."""
        if not self.guard.installed and self._own_guard:
            self._installed_guard = True
            self.guard.install()
        self.guard.add_listener(self._on_thread_fault)
        try:
            for name, step in (("logs", self._start_logs), ("servos", self._start_servos),
                               ("imu", self._start_imu), ("estimator", self._start_estimator),
                               ("mavlink", self._start_mavlink), ("loops", self._start_loops)):
                log.debug("start-up: %s ...", name)
                step()
                log.debug("start-up: %s up after %.3f s", name, self._clock() - self._t0)
        except StartupError:
            self.stop()
            raise
        except Exception as exc:
            self.stop()
            raise StartupError(f"start-up failed: {exc}") from exc

    def _start_logs(self) -> None:
        lc = self.cfg.log
        mb = 1024 * 1024
        try:
            if lc.tlog or lc.samples_csv:
                # first: its name marks where this run's files start (`report` reads it)
                self._run_record = RunRecord(lc.directory)
                self._run_started = {"started_unix_s": time.time(),
                                     "started_monotonic_s": time.monotonic(),
                                     "config": effective_mapping(self.cfg)}
                self._run_record.write(self._run_started)
            if lc.tlog:
                self._tlog = TlogWriter(RotatingLog(
                    lc.directory, "mavlink", "tlog", max_file_bytes=int(lc.max_file_mb * mb),
                    max_total_bytes=int(lc.max_total_mb * mb)))
            if lc.samples_csv:
                self._samples_log = RotatingLog(
                    lc.directory, "samples", "csv", max_file_bytes=int(lc.max_file_mb * mb),
                    max_total_bytes=int(lc.max_total_mb * mb),
                    header=_csv_line(sample_log_columns(self.cfg.arm.n_tendons)))
        except OSError as exc:
            raise StartupError(f"logs: cannot write to {lc.directory}: {exc.strerror}") from None

    def _start_servos(self) -> None:
        s = self.cfg.servos
        plant = None
        world = world_for(s.driver)
        if world is not None:
            self.sim = world(self.cfg, self.mapping, self.calibration,
                             attitude=self._attitude_for_sim or self.latest_attitude,
                             vehicle=self._vehicle_for_sim)
            plant = self.sim.plant

        def bring_up() -> None:  # the whole bus bring-up, tried again by retry_startup
            # emulated: the plant follows the pulleys at the control rate (not every 5 ms)
            self._opened_bus = open_servo_bus(s.driver, servo_bus_config(s), plant=plant,
                                              plant_period_s=1.0 / s.control_rate_hz)
            self.servo_emulator = self._opened_bus.emulator
            self.controller = ArmController(
                self._opened_bus.bus, self.mapping,
                self.cfg.arm, rate_hz=s.control_rate_hz, pretension_n=s.pretension_n,
                stow_duration_s=s.move_time_default_s, speed_fraction=s.speed_fraction)
            self.controller.start()

        def undo() -> None:
            self.controller = None
            opened, self._opened_bus = self._opened_bus, None
            if opened is not None:
                opened.close()

        retry_startup("servos", bring_up, undo=undo)
        if self.sim is not None:
            self.sim.attach_servos(self.servo_emulator)
            self.sim.schedule_servo_silence(self.servo_emulator)
            self.sim.start()
        snap = self.controller.snapshot()
        measured = snap.measured_psi
        if measured is None or measured[0] > math.radians(1.0):
            try:
                motion = self.controller.stow(self.cfg.servos.move_time_default_s)
                self.controller.wait_motion(motion.motion_id, 30.0)
            except (ArmError, ServoBusError, TimeoutError) as exc:
                raise StartupError(f"servos: cannot bring the arm to rest: {exc}") from None

    def _start_imu(self) -> None:
        trajectory = self.sim.imu_orientation if self.sim is not None else None
        faults = None
        sim = self.cfg.sim
        if self.cfg.imu.driver == "emulated" and sim.imu_vanish_after_s > 0:
            from estimation.imu.emulator import FaultModel

            faults = FaultModel(vanish_after_s=sim.imu_vanish_after_s,
                                return_after_s=sim.imu_return_after_s or None)
        try:
            self.imu = create_imu_source(self.cfg.imu,
                                         trajectory=trajectory, faults=faults)
        except Exception as exc:
            raise StartupError(f"imu: {exc}") from None

    def _start_estimator(self) -> None:
        try:
            self.estimator = ForceEstimator.create(self.cfg.estimator.kind, self.cfg.arm,
                                                   **estimator_options(self.cfg))
        except Exception as exc:
            raise StartupError(f"estimator: {exc}") from None

    def _start_mavlink(self) -> None:
        m = self.cfg.mavlink
        try:
            store = ParamStore(PARAM_TABLE, path=Path(m.param_file) if m.param_file else None,
                               config_values=config_values_for_params(self.cfg))
            for w in store.warnings:
                log.warning("%s", w)
            # every packet in and out goes to our tlog writer (rotating, disk-bounded)
            self.bridge = MavlinkBridge(bridge_config(self.cfg, self._connection), self, store,
                                        arm=self.cfg.arm, tlog=self._tlog)
        except Exception as exc:
            raise StartupError(f"mavlink: {exc}") from None
        try:
            self.bridge.start()
        except Exception as exc:
            raise StartupError(f"mavlink: cannot open {m.connection}: {exc}") from None
        self._link_started_s = self._clock()
        self._watch_link(self._clock())
        self.guard.restartable("mavlink-io", self.bridge.restart_io_thread)

    def _log_writer(self) -> None:
        """The log-writer thread (:meth:`payload_app.telemetry.SampleLogRows.run`)."""
        self._sample_rows.run(self._samples_log)

    @property
    def _log_wake(self) -> threading.Event:
        """Set on stop: the log writer writes what is left and returns."""
        return self._sample_rows.wake

    @property
    def log_rows_dropped(self) -> int:
        return self._sample_rows.dropped

    def _start_loops(self) -> None:
        self._imu_started_s = self._clock()
        # started through the guard: restarted when they die (see the module docstring)
        self._writer_thread = self.guard.start("log-writer", self._log_writer,
                                               on_start=self._track_writer)
        for name, target in (("imu-loop", self._imu_loop), ("supervisor", self._supervisor_loop)):
            self.guard.start(name, target, on_start=self._threads.append)

    def _track_writer(self, t: threading.Thread) -> None:
        self._writer_thread = t

    def _on_thread_fault(self, fault: ThreadFault) -> None:
        """The thread rule's failsafe (:meth:`Supervision.on_thread_fault`)."""
        now = self.now()
        with self._lock:
            self.supervision.on_thread_fault(fault, now)

    # ------------------------------------------------------------------ shut-down
    def stop(self) -> None:
        """Safe stop (idempotent): see the module docstring. Every step runs even if one
        before it failed; a step that fails is logged at WARNING with its traceback."""
        with self._lock:
            if self._stopping:
                return
            self._stopping = True
            self._ready = False
            best_effort(log, "abort the perch on stop", self._abort_perch_on_stop)
            for act in (self._motion_action, self._perch_action):
                if act is not None and act.reporter is not None:
                    act.reporter.finish(CommandResult.CANCELLED, message="shutting down")
        for name in self.RESTARTED_THREADS:
            self.guard.forget(name)  # a loop that dies while stopping stays dead
        self._stop.set()
        for t in list(self._threads):
            t.join(timeout=3.0)
        if self._writer_thread is not None:
            self._log_wake.set()
            self._writer_thread.join(timeout=3.0)
        best_effort(log, "run summary on stop", self._log_run_summary)
        if self.controller is not None:
            best_effort(log, "arm shutdown on stop", self.controller.shutdown,
                        stow_first=self.cfg.failsafe.shutdown_action == "stow",
                        timeout_s=self.cfg.failsafe.shutdown_timeout_s)
        if self._opened_bus is not None and self._opened_bus.emulator is not None:
            best_effort(log, "servo emulator stop", self._opened_bus.emulator.stop)
        if self.sim is not None:
            self.sim.stop()
        if self.imu is not None:
            best_effort(log, "IMU close on stop", self.imu.close)
        if self.bridge is not None:
            if best_effort(log, "shutdown STATUSTEXT", self.bridge.send_statustext,
                           "payload shutting down", Severity.NOTICE):
                time.sleep(0.05)
            best_effort(log, "MAVLink bridge stop", self.bridge.stop)
        for what, f in (("sample log", self._samples_log), ("tlog", self._tlog)):
            if f is not None:
                best_effort(log, f"{what} close on stop", f.close)
        self.guard.remove_listener(self._on_thread_fault)
        if self._installed_guard:
            self.guard.uninstall()

    def _abort_perch_on_stop(self) -> None:
        self.actions.abort_perch("shutdown", self.now())

    def _log_run_summary(self) -> None:
        summary = self.run_summary()
        log.info("run summary: %s", json.dumps(summary, separators=(",", ":")))
        if self._run_record is not None:
            self._run_record.write({**self._run_started, "stopped_unix_s": time.time(),
                                    "summary": summary})

    # ------------------------------------------------------------------ IMU loop
    def _imu_loop(self) -> None:
        assert self.imu is not None and self.estimator is not None
        flush_every = self.cfg.log.flush_interval_s
        next_flush = self._clock() + flush_every
        expected = self.imu_stats.period_s
        last_t: float | None = None
        while not self._stop.is_set():
            try:
                samples = self.imu.read(timeout_s=0.05)
            except Exception as exc:  # a source must not kill the loop
                log.warning("imu read failed: %s", exc)
                time.sleep(0.05)
                continue
            for ev in self.imu.drain_events():
                self._text(f"IMU: {ev}"[:50], Severity.WARNING)
            for sample in samples:
                started = self._clock()
                self._process_sample(sample)
                done = self._clock()
                sched = sample.t_host_s if last_t is None else max(sample.t_host_s,
                                                                   last_t + expected)
                self.imu_stats.record(min(sched, started), started, done)
                last_t = sample.t_host_s
            now = self._clock()
            if now >= next_flush:
                next_flush = now + flush_every
                for f in (self._samples_log, self._tlog):
                    if f is not None:
                        self._log_flushes.call(f.flush)

    def _process_sample(self, sample: Any) -> None:
        self.estimation.process(sample)

    def _send_force_now(self) -> None:
        """mavlink.force_on_sample: the estimate just published, sent at once."""
        if self.bridge is not None and self.cfg.mavlink.force_on_sample and self._ready:
            self.bridge.send_force_now(self.telemetry_snapshot())

    # ------------------------------------------------------------------ supervisor loop
    def _supervisor_loop(self) -> None:
        period = self.supervisor_stats.period_s
        next_t = self._clock()
        while not self._stop.is_set():
            started = self._clock()
            self._supervise()  # raising ends the thread: the thread guard restarts it
            done = self._clock()
            self.supervisor_stats.record(next_t, started, done)
            next_t += period
            if done - next_t > period:
                next_t = done  # far behind: resynchronise rather than burst
            delay = next_t - self._clock()
            if delay > 0:
                self._stop.wait(delay)

    @property
    def autopilot_ever_heard(self) -> bool:
        """True once an autopilot's heartbeat has been heard since start."""
        return self.supervision.autopilot_ever_heard

    def _watch_link(self, now_abs: float) -> None:
        if self.bridge is not None:
            self.supervision.watch_link(now_abs, self.bridge.status())

    def link_summary(self) -> dict[str, Any]:
        """The autopilot link for the run summary: URL, open now / ever, autopilot heard."""
        bs = self.bridge.status() if self.bridge is not None else None
        return {"url": self.cfg.mavlink.connection,
                "connected": bool(bs and bs.connected),
                "ever_opened": bool(self.bridge is not None and self.bridge.link.ever_connected),
                "autopilot_heard": self.autopilot_ever_heard,
                "last_error": bs.last_error if bs is not None else ""}

    def _supervise(self) -> None:
        assert self.controller is not None
        now_abs = self._clock()
        self._watch_link(now_abs)
        if self._gcs_link_down:
            self._hold_commanded_motion("GCS link lost")
        now = now_abs - self._t0
        snap = self.controller.snapshot()
        est, last_valid = self.estimation.latest()
        with self._lock:
            if not self.estimation.tared:
                self.estimation.try_initial_tare()
            if self.estimation.tare_pending is not None:
                self.estimation.finish_tare()
            self._update_failsafes(now_abs, now, snap, est, last_valid)
            self._announce_accel()
            self._announce_ready()
            self.actions.tick(now, snap, est, self._failsafe_action is not None)
        if self.bridge is not None and now_abs >= self._next_mission_check:
            # mavlink.mission_refresh_s: autopilots that do not announce a new upload to us
            # (MISSION_ACK routed to the uploading GCS only, MISSION_CURRENT without total or
            # mission_id, e.g. MAVSDK's mission server) are asked again now and then.
            self._next_mission_check = now_abs + 2.0
            with self._lock:
                due = self.follower.mission is not None and self.follower.needs_download(now)
            if due:
                self.bridge.request_mission_download()
        if self.sim is not None and self.cfg.sim.report_true_force and now_abs >= self._next_sim:
            self._next_sim = now_abs + 0.1
            self._send_named_float("SIM_FTRU", self.sim.true_force_n)

    def _send_named_float(self, name: str, value: float) -> None:
        """An extra NAMED_VALUE_FLOAT from the I/O thread (emulation only: the true force)."""
        bridge = self.bridge
        if bridge is None or bridge.system_id is None:
            return
        ms = int(self.now() * 1000) & 0xFFFFFFFF
        msg = bridge.m.MAVLink_named_value_float_message(ms, name.encode(), float(value))
        bridge.post(lambda: bridge.link.send(msg))

    # ------------------------------------------------------------------ tare
    def _announce_accel(self) -> None:
        """Say when the acceleration input goes stale or comes back (STATUSTEXT and log): the
        force estimate's covariance is wider meanwhile (``estimation.selfload``)."""
        if not self._uses_accel or not self.estimation.tared:
            return
        ok = self.estimation.accel_reason == "ok"
        state = "ok" if ok else "stale"
        if state == self._accel_said:
            return
        first = not self._accel_said
        self._accel_said = state
        if first and ok:
            return  # the normal start: nothing to say
        if ok:
            log.info("acceleration input back: self-load estimated with it")
            self._text("Accel input back", Severity.INFO)
        else:
            log.warning("acceleration input unusable (%s): force covariance widened",
                        self.estimation.accel_reason)
            self._text("Accel input stale: force sigma widened", Severity.WARNING)

    def _announce_ready(self) -> None:
        """Ready = tared with no failsafe active: what a commander is told it may command
        now (a command in a failsafe is DENIED)."""
        if self.estimation.tared and not self._ready and self.failsafe.action is None:
            self._misses_at_ready = self._deadline_misses()
            self._ready = True
            self._text("Arm ready: tared, holding", Severity.INFO)

    # ------------------------------------------------------------------ failsafes
    def _update_failsafes(self, now_abs: float, now: float, snap: ControllerSnapshot,
                          est: EstimateState, last_valid: float | None) -> None:
        up = self.bridge.status().autopilot_up if self.bridge is not None else False
        self.supervision.update(
            now_abs, now, snap, est, last_valid, autopilot_up=up,
            last_imu_s=self.estimation.last_imu_s, imu_gap_s=self.estimation.imu_gaps.take_max(),
            imu_started_s=self._imu_started_s if self._imu_started_s is not None else self._t0,
            tared=self.estimation.tared)

    # ------------------------------------------------------------------ messages
    def _text(self, text: str, severity: int = Severity.INFO) -> None:
        self.messages_text.append(text)
        log.info("%s", text)
        if self.bridge is not None:
            self.bridge.send_statustext(text, int(severity))

    # ------------------------------------------------------------------ PayloadHandler
    def on_command(self, request: CommandRequest, action: ActionReporter) -> CommandOutcome:
        cmd = as_payload_command(request)
        with self._lock:
            if cmd is not None and self.follower.is_duplicate(cmd, self.now()):
                return CommandOutcome.accepted()  # PX4 re-sent a mission item we already ran
            return self.commanding.execute(request, action)

    def on_cancel(self, action: ActionReporter) -> bool:
        assert self.controller is not None
        with self._lock:
            if self.actions.cancel(action, self.now()):
                return True
            if self.estimation.tare_pending is action:
                self.estimation.tare_pending = None
                return True
        return False

    def telemetry_snapshot(self) -> TelemetryState:
        est = self.estimation.latest()[0]
        return telemetry_state(est, self._perch_state, self.health)

    @property
    def health(self) -> Health:
        """BOOT while starting (before the tare: no IMU sample yet, or too few), EMERGENCY
        whenever a failsafe is active (also while starting: an IMU that never sends, no
        autopilot), else CRITICAL while a cause is present but not yet raised, ACTIVE."""
        status = self.failsafe.system_status
        if status == MAV_STATE_EMERGENCY:
            return Health.EMERGENCY
        if not self._ready:
            return Health.BOOT
        if status == MAV_STATE_CRITICAL:
            return Health.CRITICAL
        return Health.ACTIVE

    def on_param_changed(self, name: str, value: float) -> bool:
        with self._lock:
            return self.commanding.param_changed(name, value)

    def _swap_estimator(self, kind: str) -> bool:
        """EST_KIND: an estimator of ``kind`` in place of the running one, tared with the
        samples the running one was tared with; False if it cannot be built."""
        cfg = dataclasses.replace(self.cfg, estimator=dataclasses.replace(
            self.cfg.estimator, kind=kind))
        try:
            est = ForceEstimator.create(kind, self.cfg.arm, **estimator_options(cfg))
            if self.estimation.tare_samples:
                est.tare(list(self.estimation.tare_samples))
        except Exception:
            return False
        self.estimator = est
        self.lowpass.reset()
        return True

    def _set_filter_cutoff(self, hz: float) -> None:
        self.lowpass.cutoff_hz = hz

    def on_link_lost(self, peer: PeerKind) -> None:
        if peer is PeerKind.AUTOPILOT:
            self.follower.invalidate()
        elif peer is PeerKind.GCS:
            self._gcs_link_down = True
            if not self._hold_commanded_motion("GCS link lost"):
                log.info("GCS link lost, but the commander of the running move is still heard:"
                         " it goes on while the commander is heard")

    def on_link_restored(self, peer: PeerKind) -> None:
        if peer is PeerKind.GCS:
            self._gcs_link_down = False

    def _hold_commanded_motion(self, why: str) -> bool:
        """The GCS link is lost (no GCS heartbeat): stop where the arm is if the commander of a
        running motion is silent too (a motion a GCS commanded is not carried on unsupervised;
        mission motions have no reporter and go on). A commander still heard from goes on
        until it falls silent (the supervisor asks again): the GCS whose heartbeats stopped
        may be another one, e.g. one that just left while the commander's first heartbeat is
        on its way. False when the commander is still heard."""
        with self._lock:
            held = self.supervision.hold_commanded_motion(
                why, self.bridge.silent if self.bridge is not None else None)
        if held is None:
            return True
        if held:
            self._text(f"{why}: holding the arm", Severity.WARNING)
        return held

    def on_attitude(self, sample: AttitudeSample) -> None:
        q = np.asarray(sample.q_wxyz, dtype=float)
        if self.attitude.push(sample.t_monotonic_s, q):
            self._latest_attitude = q
            self.autopilot_clock.observe(sample.time_boot_ms * 1e-3, sample.t_monotonic_s)

    def on_acceleration(self, sample: AccelerometerSample) -> None:
        if self._uses_accel:
            self.accel.push(sample.t_monotonic_s, sample.time_boot_s,
                            sample.specific_force_body_mps2)

    def latest_attitude(self) -> NDArray[np.float64] | None:
        return self._latest_attitude

    MAV_AUTOPILOT_PX4 = 12

    def on_autopilot_state(self, state: AutopilotState) -> None:
        # ArduPilot runs a NAV item's DO items as it starts; PX4 when they are reached, one
        # after the other (mission_follow, PX4 personality). Others (MAVSDK's generic
        # autopilot) keep the ArduPilot rule.
        with self._lock:
            self.follower.do_items_when_reached = state.autopilot == self.MAV_AUTOPILOT_PX4

    def on_mission(self, mission: Mission) -> None:
        entries = [MissionEntry(i.seq, i.command, i.param1, i.param2, i.param3, i.param4)
                   for i in mission.items]
        with self._lock:
            self.follower.set_mission(entries, self.now())
        self._text(f"Mission: {len(entries)} items downloaded", Severity.INFO)

    def on_mission_current(self, current: MissionCurrent) -> None:
        with self._lock:
            total = current.total
            if self.follower.mission is not None and total == len(self.follower.mission) - 1:
                total += 1  # ArduPilot's total excludes home
            due = self.follower.on_mission_current(current.seq, total,
                                                   current.mission_state, self.now())
            for cmd in due:
                self.commanding.run_mission_command(cmd, current.seq)
            self.commanding.retry_deferred(current.seq)

    def _command_limits(self) -> CommandLimits:
        """The limits COMMAND_LONGs are checked against (the bridge's, which follow its
        parameters), or the configured ones before the bridge is up."""
        if self.bridge is not None:
            return self.bridge.command_limits()
        return CommandLimits(theta_max_deg=self.cfg.arm.theta_max_deg,
                             move_time_max_s=self.cfg.mavlink.max_move_time_s,
                             arm_length_m=self.cfg.arm.length_m)

    # ------------------------------------------------------------------ status for the view
    def status(self) -> ServiceStatus:
        est = self.estimation.latest()[0]
        cmd_deg: tuple[float, float] = (0.0, 0.0)
        meas_deg: tuple[float, float] | None = None
        ctrl_misses = 0
        if self.controller is not None:
            with contextlib.suppress(DriveFaultError):
                snap = self.controller.snapshot()
                cmd_deg = (math.degrees(snap.commanded_psi[0]),
                           math.degrees(snap.commanded_psi[1]))
                if snap.measured_psi is not None:
                    meas_deg = (math.degrees(snap.measured_psi[0]),
                                math.degrees(snap.measured_psi[1]))
                ctrl_misses = snap.deadline_misses
        bs = self.bridge.status() if self.bridge is not None else None
        return ServiceStatus(
            t_s=self.now(), ready=self._ready, health=self.health,
            perch_state=self._perch_state, commanded_psi_deg=cmd_deg, measured_psi_deg=meas_deg,
            force_base_n=est.force_base_n, fmag_n=est.fmag_n, estimate_valid=est.valid,
            contact=est.contact, failsafe=self.failsafe.describe(),
            autopilot_up=bs.autopilot_up if bs else False, gcs_up=bs.gcs_up if bs else False,
            link=bs.counters if bs else {}, imu_samples=self.estimation.imu_samples,
            deadline_misses={"controller": ctrl_misses,
                             "supervisor": self.supervisor_stats.deadline_misses,
                             "imu": self.imu_stats.deadline_misses},
            true_force_n=self.sim.true_force_n if self.sim is not None else None,
            last_text=self.messages_text[-1] if self.messages_text else "",
            accel_input=self.estimation.accel_reason,
        )

    def _deadline_misses(self) -> dict[str, int]:
        out = {"supervisor": self.supervisor_stats.deadline_misses,
               "imu": self.imu_stats.deadline_misses}
        if self.controller is not None:
            with contextlib.suppress(DriveFaultError):
                out["controller"] = self.controller.snapshot().deadline_misses
        return out

    def run_summary(self) -> dict[str, Any]:
        """Loop accounting since start (logged at INFO as ``run summary: {json}`` on stop):
        per loop its iterations, deadline misses (in all, and since "Arm ready": start-up
        moves and the bus bring-up excluded) and start jitter; IMU samples and estimates;
        IMU samples skipped as too far from any servo reading (``imu_samples_unpaired``, and
        ``imu_samples_unpaired_by_reason``: see
        :meth:`~payload_app.force_estimate.ForceEstimation.pairing_problem`);
        sample-log rows dropped and log writes/flushes that failed; link counters; for an arm
        with mass, the accelerometer samples converted and refused (no attitude at their
        time)."""
        snap = None
        if self.controller is not None:
            with contextlib.suppress(DriveFaultError):
                snap = self.controller.snapshot()
        loops = loops_report(snap, (self.supervisor_stats, self.imu_stats),
                             self._misses_at_ready, self._deadline_misses())
        bs = self.bridge.status() if self.bridge is not None else None
        return {"t_s": round(self.now(), 3), "loops": loops,
                "imu_samples": self.estimation.imu_samples,
                "estimates": self.estimation.estimates, "log_rows_dropped": self.log_rows_dropped,
                "imu_samples_unpaired": self.estimation.samples_unpaired,
                "imu_samples_unpaired_by_reason": dict(self.estimation.unpaired_reasons),
                "log_write_errors": (self._sample_rows.writes.failures
                                     + self._log_flushes.failures),
                "link": bs.counters if bs is not None else {},
                "link_state": self.link_summary(),
                **({"accel_samples": {"accepted": self.accel.accepted,
                                      "refused": self.accel.rejected}}
                   if self._uses_accel else {})}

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
