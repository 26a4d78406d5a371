"""The payload service: builds its parts, starts and stops them in order, runs the two loops
on the steps its parts provide.

:class:`PayloadService` is the facade that ``run``, the demos and the tests hold. Where a change
goes, which thread owns which part, and the lock order: the package's map (:mod:`payload_app`).
The MAVLink callbacks are :class:`~payload_app.mavlink_handler.ServiceHandler`'s, the
supervisor's step is :class:`~payload_app.supervisor_tick.SupervisorTick`, the IMU loop's is
:meth:`~payload_app.force_estimate.ForceEstimation.process`. What others read of the service
(perch log, counts, health, the telemetry snapshot) is its base
:class:`~payload_app.service_readings.ServiceReadings`; how each part is put away on stop,
:func:`payload_app.shutdown.close_parts`.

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

import json
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from arm.controller import ArmController
from continuum_payload.errors import FailureTally, best_effort
from estimation.contact import ContactDetector
from estimation.estimators import ForceEstimator
from estimation.imu import ImuSource
from estimation.selfload import has_self_load
from mavlink_bridge.api import CommandResult
from mavlink_bridge.autopilot import MISSION_CURRENT_INTERVAL_S
from mavlink_bridge.bridge import MavlinkBridge, Severity
from mavlink_bridge.commands import CommandLimits
from payload_app.assembly import (
    StartupError,
    frame_calibration_from_config,
    tendon_mapping_from_config,
    world_for,
)
from payload_app.commanding import Commanding
from payload_app.compliance import ApproachCompliance
from payload_app.config import Config
from payload_app.failsafe import FailsafeManager, FailsafeSettings
from payload_app.force_estimate import ForceEstimation, LowPass3
from payload_app.loop_stats import LoopStats
from payload_app.loops import run_imu_loop, run_periodic_loop
from payload_app.mavlink_handler import ServiceHandler
from payload_app.mission_follow import MissionFollower
from payload_app.motion_actions import MotionActions
from payload_app.perch import PerchMachine, PerchSettings, PerchState
from payload_app.run_logs import RunLogs
from payload_app.service_readings import ServiceReadings
from payload_app.service_report import ServiceReport
from payload_app.shutdown import close_parts
from payload_app.startup import (
    bring_arm_to_rest,
    create_estimator,
    estimator_of_kind,
    open_bridge,
    open_imu,
    open_servos,
    with_persisted_params,
)
from payload_app.supervision import Supervision
from payload_app.supervisor_tick import SupervisorTick
from payload_app.telemetry import SampleLogRows
from payload_app.thread_guard import ThreadFault, ThreadGuard
from payload_app.vehicle_inputs import VehicleInputs

log = logging.getLogger("payload_app")


class PayloadService(ServiceReadings):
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
        self._lock = threading.Lock()  # never taken twice by one thread (module docstring)
        self._stop = threading.Event()
        self._ready = False
        self._stopping = False
        self.calibration = frame_calibration_from_config(cfg)
        self.inputs = VehicleInputs(accel_stale_s=cfg.estimator.accel_stale_s,
                                    uses_accel=has_self_load(cfg.arm))
        self.attitude, self.accel = self.inputs.attitude, self.inputs.accel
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
            restart_estimate=lambda: self.estimation.request_restart(),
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
                                       debounce_off_s=cfg.estimator.contact_release_debounce_s,
                                       fast_sigma=cfg.estimator.contact_fast_sigma,
                                       fast_debounce_s=cfg.estimator.contact_fast_debounce_s)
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
        self.logs = RunLogs()
        self._threads: list[threading.Thread] = []
        # when the IMU loop started reading: the IMU's start-up grace counts from here (the
        # bring-up before it, servos and link, can take a second on a loaded machine)
        self._imu_started_s: float | None = None
        # Sample-log rows, appended by the IMU loop and written in batches by the log writer
        self._sample_rows = SampleLogRows(cfg.arm.n_tendons)
        self._writer_thread: threading.Thread | None = None
        # log flushes (IMU loop) that failed: the first of a run is logged, the rest counted
        # (run summary: log_write_errors, with the sample-log writes that failed)
        self._log_flushes = FailureTally(log, "log flush")
        self.messages_text: deque[str] = deque(maxlen=50)
        period = 1.0 / cfg.servos.control_rate_hz
        self.supervisor_stats = LoopStats("supervisor", period)
        self.imu_stats = LoopStats("imu", 1.0 / cfg.imu.rate_hz)
        self.latency_probe: Callable[[float], None] | None = None  # bench: IMU sample t_host_s
        self.estimation = ForceEstimation(
            cfg.arm, attitude=self.attitude, calibration=self.calibration, accel=self.accel,
            uses_accel=self.inputs.uses_accel, lowpass=self.lowpass, contact=self.contact,
            controller=lambda: self.controller, estimator=lambda: self.estimator,
            control_rate_hz=cfg.servos.control_rate_hz,
            tare_samples=cfg.estimator.tare_samples, sample_rows=self._sample_rows,
            logging=lambda: self.logs.samples is not None,
            perch_state=lambda: self.actions.perch_state, on_estimate=self._send_force_now,
            latency_probe=lambda: self.latency_probe, say=self._text)
        self.handler = ServiceHandler(
            lock=self._lock, commanding=self.commanding, follower=self.follower,
            actions=self.actions, estimation=self.estimation, inputs=self.inputs,
            supervision=self.supervision, bridge=lambda: self.bridge,
            telemetry=self.telemetry_snapshot, started=lambda: self.controller is not None,
            say=self._text, now=self.now)
        self.report = ServiceReport(
            controller=lambda: self.controller, bridge=lambda: self.bridge,
            true_force_n=lambda: self.sim.true_force_n if self.sim is not None else None,
            estimation=self.estimation, supervisor_stats=self.supervisor_stats,
            imu_stats=self.imu_stats, sample_rows=self._sample_rows,
            log_flushes=self._log_flushes,
            accel=self.accel if self.inputs.uses_accel else None,
            connection=cfg.mavlink.connection,
            autopilot_ever_heard=lambda: self.supervision.autopilot_ever_heard,
            ready=lambda: self._ready, health=lambda: self.health,
            perch_state=lambda: self.actions.perch_state,
            failsafe_text=self.failsafe.describe,
            last_text=lambda: self.messages_text[-1] if self.messages_text else "",
            now=self.now)
        self.supervisor_tick = SupervisorTick(
            lock=self._lock, clock=clock, t0=self._t0, controller=lambda: self.controller,
            bridge=lambda: self.bridge, estimation=self.estimation,
            supervision=self.supervision, actions=self.actions, handler=self.handler,
            inputs=self.inputs, imu_started_s=lambda: self._imu_started_s,
            ready=lambda: self._ready, become_ready=self._become_ready,
            true_force_n=lambda: self.sim.true_force_n
            if self.sim is not None and cfg.sim.report_true_force else None,
            say=self._text)
        # what other modules, the tests and the demos read (the parts own them)
        self.status, self.run_summary = self.report.status, self.report.run_summary
        self.link_summary = self.report.link_summary
        self.latest_attitude = self.inputs.latest_attitude

    def now(self) -> float:
        return self._clock() - self._t0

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
        self.logs.open(self.cfg)

    def _start_servos(self) -> None:
        world = world_for(self.cfg.servos.driver)
        if world is not None:
            self.sim = world(self.cfg, self.mapping, self.calibration,
                             attitude=self._attitude_for_sim or self.latest_attitude,
                             vehicle=self._vehicle_for_sim)
        self._opened_bus, self.controller = open_servos(
            self.cfg, self.mapping, self.sim.plant if self.sim is not None else None)
        self.servo_emulator = self._opened_bus.emulator
        if self.sim is not None:
            self.sim.attach_servos(self.servo_emulator)
            self.sim.schedule_servo_silence(self.servo_emulator)
            self.sim.start()
        bring_arm_to_rest(self.controller, self.cfg.servos.move_time_default_s)

    def _start_imu(self) -> None:
        sim = self.sim
        self.imu = open_imu(self.cfg, sim.imu_orientation if sim is not None else None,
                            sim.imu_specific_force if sim is not None else None)

    def _start_estimator(self) -> None:
        self.estimator = create_estimator(self.cfg)

    def _start_mavlink(self) -> None:
        self.bridge = open_bridge(self.cfg, self._connection, self.handler, self.logs.tlog)
        self.supervision.link_started_s = self._clock()
        self.supervisor_tick.watch_link(self._clock())
        self.guard.restartable("mavlink-io", self.bridge.restart_io_thread)

    def _log_writer(self) -> None:
        """The log-writer thread (:meth:`payload_app.telemetry.SampleLogRows.run`)."""
        self._sample_rows.run(self.logs.samples)

    @property
    def _log_wake(self) -> threading.Event:
        """Set on stop: the log writer writes what is left and returns."""
        return self._sample_rows.wake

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
            for act in (self.actions.motion_action, self.actions.perch_action):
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
        close_parts(self.cfg.failsafe, controller=self.controller,
                    servo_emulator=self._opened_bus.emulator
                    if self._opened_bus is not None else None,
                    sim=self.sim, imu=self.imu, bridge=self.bridge, logs=self.logs)
        self.guard.remove_listener(self._on_thread_fault)
        if self._installed_guard:
            self.guard.uninstall()

    def _abort_perch_on_stop(self) -> None:
        self.actions.abort_perch("shutdown", self.now())

    def _log_run_summary(self) -> None:
        summary = self.run_summary()
        log.info("run summary: %s", json.dumps(summary, separators=(",", ":")))
        self.logs.record_summary(summary)

    # ------------------------------------------------------------------ the loops
    # (payload_app.loops drives them; each step looked up per call: tests replace it)
    def _imu_loop(self) -> None:
        assert self.imu is not None and self.estimator is not None
        run_imu_loop(self.imu, lambda sample: self._process_sample(sample), stop=self._stop,
                     stats=self.imu_stats, clock=self._clock,
                     say=lambda text: self._text(text, Severity.WARNING),
                     flush_every_s=self.cfg.log.flush_interval_s,
                     logs=lambda: (self.logs.samples, self.logs.tlog), flushes=self._log_flushes)

    def _process_sample(self, sample: Any) -> None:
        self.estimation.process(sample)

    def _send_force_now(self) -> None:
        """mavlink.force_on_sample: the estimate just published, sent at once."""
        if self.bridge is not None and self.cfg.mavlink.force_on_sample and self._ready:
            self.bridge.send_force_now(self.telemetry_snapshot())

    def _supervisor_loop(self) -> None:
        run_periodic_loop(lambda: self._supervise(), stop=self._stop,
                          stats=self.supervisor_stats, clock=self._clock)

    def _supervise(self) -> None:
        self.supervisor_tick()

    def _become_ready(self) -> None:
        self.report.mark_ready()
        self._ready = True
        self._text("Arm ready: tared, holding", Severity.INFO)

    def _text(self, text: str, severity: int = Severity.INFO) -> None:
        self.messages_text.append(text)
        log.info("%s", text)
        if self.bridge is not None:
            self.bridge.send_statustext(text, int(severity))

    # ------------------------------------------------------------------ commanding's inputs
    def _swap_estimator(self, kind: str) -> bool:
        """EST_KIND: an estimator of ``kind`` in place of the running one, tared with the
        samples the running one was tared with; False if it cannot be built."""
        est = estimator_of_kind(self.cfg, kind, self.estimation.tare_samples)
        if est is None:
            return False
        self.estimator = est
        self.lowpass.reset()
        return True

    def _set_filter_cutoff(self, hz: float) -> None:
        self.lowpass.cutoff_hz = hz

    def _command_limits(self) -> CommandLimits:
        """The limits COMMAND_LONGs are checked against (the bridge's, which follow its
        parameters), or the configured ones before the bridge is up."""
        if self.bridge is not None:
            return self.bridge.command_limits()
        return CommandLimits(theta_max_deg=self.cfg.arm.theta_max_deg,
                             move_time_max_s=self.cfg.mavlink.max_move_time_s,
                             arm_length_m=self.cfg.arm.length_m)
