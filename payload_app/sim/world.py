"""The emulated world behind emulated servos and IMU: the arm plant, a perch bar, the vehicle.

- The plant (:class:`arm.plant.ArmPlant`) sits behind the servo emulator: pulley positions in,
  arm configuration and Present Load out.
- The IMU emulator's trajectory is :meth:`SimWorld.imu_orientation`: the plant's actual tip
  rotation composed with the vehicle attitude (the latest the app received from the autopilot,
  or a scripted one) and the mounting rotations —
  ``R_imuworld_imu = R_ned_imuworldᵀ · R_ned_body · R_body_base · R_base_tip · R_imu_tipᵀ``.
- A vertical bar ahead of the arm (a plane ``x = const`` in the base frame, a linear spring on
  penetration) pushes the tip back; the vehicle's forward approach/back-off moves the bar in
  the base frame. The bar's force is relaxed towards its spring value every step (a stable
  explicit coupling with the quasi-static plant); a scripted push (:meth:`SimWorld.push`) is
  added as scripted, and the sum applied with :meth:`ArmPlant.set_tip_force`.

- The arm's own mass (``arm.tip_mass_kg``, ``arm.backbone_mass_kg``) carries gravity and the
  base's acceleration: every step sets the plant's specific load
  ``f_b = R_ned_baseᵀ·(g·e_z − a_ned)`` from the vehicle (a
  :data:`~payload_app.assembly.VehicleProvider`: the mocked autopilot's scripted motion where
  the world runs beside it, else the attitude the app received with a = 0), so a tilt bends a
  massive arm as it would bend a real one. The tip mass also carries its own acceleration
  relative to the base, from the pulleys' motion (:meth:`ArmPlant.tip_acceleration_base`),
  and the IMU emulator's accelerometer reads the same tip's specific force
  (:meth:`SimWorld.imu_specific_force`): what a BNO08x at the tip measures.

The bar is modelled in the base frame: a tilt of the vehicle changes the load on the arm, not
the contact geometry. The bar reacts to the perch sequence (:meth:`on_perch_state`): the
vehicle flies the approach leg when the arm is deployed (APPROACH) and backs off when it
releases — the demo's and the end-to-end tests' scenario, independent of wall-clock timing.

With a real autopilot flying (``demo --sitl``), :meth:`SimWorld.place_bar` fixes the bar in the
world instead (:class:`~payload_app.sim.perch_bar.WorldBar`, local NED): from then on the bar's
force comes from where the vehicle really is (its reported position and attitude) and the
base-frame bar is gone: the tip meets the bar only because the autopilot flew the vehicle
onto it (the perching mission's slow final leg), and nothing of the world moves the vehicle.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from arm.kinematics import tip_position, tip_rotation
from arm.params import ArmParams
from arm.plant import ArmPlant
from arm.tendon_mapping import TendonMapping
from estimation.calibration import FrameCalibration
from estimation.frames import matrix_to_quat_wxyz, quat_wxyz_to_matrix
from estimation.selfload import GRAVITY_M_S2, has_self_load, specific_load_base
from payload_app.assembly import AttitudeProvider, VehicleProvider
from payload_app.config import Config, SimConfig
from payload_app.sim.perch_bar import WorldBar, bar_force_base

#: The vehicle's position now: local NED (m) from the autopilot's origin, None = not known.
PositionProvider = Callable[[], NDArray[np.float64] | None]

RELAX_PER_STEP = 0.25


class SimWorld:
    def __init__(
        self,
        arm: ArmParams,
        mapping: TendonMapping,
        sim: SimConfig,
        calibration: FrameCalibration | None = None,
        attitude: AttitudeProvider | None = None,
        *,
        vehicle: VehicleProvider | None = None,
        step_hz: float = 200.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.arm = arm
        self.sim = sim
        self.plant = ArmPlant(arm, mapping)
        self.calibration = calibration or FrameCalibration()
        self.attitude = attitude
        self.vehicle = vehicle
        self._clock = clock
        self._period = 1.0 / step_hz
        self._lock = threading.Lock()
        self._leg: tuple[float, float, float, float] | None = None  # t0, t1, x0, x1
        self._offset_x_m = 0.0  # vehicle displacement forward since hover (m)
        self._force_base_n = np.zeros(3)  # the tip's true contact force: the bar's + the push
        self._bar_force_base_n = np.zeros(3)  # the bar's spring force, relaxed every step
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.steps = 0
        self._faults: list[tuple[float, bool]] = []
        self._emulator: object = None
        self._servos: Any = None  # the servo emulator the plant sits behind (attach_servos)
        # a bar fixed in the world and where the vehicle is (place_bar); None: the base-frame bar
        self._world_bar: tuple[WorldBar, PositionProvider] | None = None
        # a scripted push on the tip (push): start time, ramp (s), from, to (N, base frame)
        self._push: tuple[float, float, NDArray[np.float64], NDArray[np.float64]] | None = None
        # the accelerometer's reading at the last imu_orientation (IMU axes, m/s²)
        self._imu_specific_force = np.array([0.0, 0.0, -9.80665])

    def attach_servos(self, emulator: Any) -> None:
        """The emulator whose pulleys drive the plant: the IMU's view then solves the plant at
        the pulley positions of the moment it samples (see :meth:`imu_orientation`)."""
        self._servos = emulator

    # ------------------------------------------------------------------ the IMU's view
    def imu_orientation(self, _t_emulator_s: float = 0.0) -> NDArray[np.float64]:
        """``q_imuworld_imu`` (w, x, y, z) now: the IMU emulator's trajectory.

        The tip is the plant's equilibrium at the pulley positions *now*: a real arm follows
        its tendons continuously, while the servo emulator refreshes the plant (for Present
        Load) only at the control rate. Sampling that staircase left the IMU up to one
        control period (20 ms, ≈4° at top speed) behind the pulleys, a phantom deflection
        of the simulation, not of an arm."""
        servos = self._servos
        if servos is not None:
            pos, vel, acc, on = servos.present_motion()
            psi = self.plant.configuration_for(pos, on, vel, acc, now_s=self._clock())
            R_base_tip = np.asarray(tip_rotation(psi, self.arm), dtype=float)
        else:
            R_base_tip = self.plant.R_base_tip()
        q_body = self.attitude() if self.attitude is not None else None
        R_ned_body = np.eye(3) if q_body is None else quat_wxyz_to_matrix(q_body)
        c = self.calibration
        R_ned_base = R_ned_body @ c.R_body_base
        R_ned_imu = R_ned_base @ R_base_tip @ c.R_imu_tip.T
        # the accelerometer at the tip: a_tip − g (NED: g down), the base's acceleration plus
        # the tip's own relative to the base, in IMU axes; the same the plant loads it with
        v = self.vehicle_now()
        a_ned = np.zeros(3) if v is None or v[1] is None else np.asarray(v[1], dtype=float)
        s_ned = a_ned + R_ned_base @ self.plant.tip_accel_base_mps2() \
            - np.array([0.0, 0.0, GRAVITY_M_S2])
        self._imu_specific_force = R_ned_imu.T @ s_ned
        return matrix_to_quat_wxyz(c.R_ned_imuworld.T @ R_ned_imu)

    def imu_specific_force(self, _t_emulator_s: float = 0.0) -> NDArray[np.float64]:
        """What the tip IMU's accelerometer reads (m/s², IMU axes): the specific force
        ``a_tip − g`` at the last :meth:`imu_orientation` (an emulator asks right after it,
        for the same frame)."""
        return self._imu_specific_force

    # ------------------------------------------------------------------ the scenario
    def place_bar(self, bar: WorldBar, position: PositionProvider) -> None:
        """From now on the bar is ``bar``, fixed in local NED, and the vehicle's position
        comes from ``position`` (its attitude as before): the tip meets the bar where the
        vehicle really flies. The scripted approach of the base-frame bar is off."""
        with self._lock:
            self._world_bar = (bar, position)
            self._leg = None
            self._offset_x_m = 0.0

    def on_perch_state(self, state_name: str) -> None:
        """The vehicle approaches the bar once deployed and backs off on release (not with a
        bar fixed in the world: there the autopilot flies the vehicle)."""
        if not self.sim.bar or self._world_bar is not None:
            return
        if state_name == "APPROACH":
            self.fly_to(self.sim.approach_distance_m)
        elif state_name in ("RELEASE", "ABORT"):
            self.fly_to(0.0)

    def fly_to(self, offset_x_m: float, duration_s: float | None = None) -> None:
        """Move the vehicle forward (base x) to ``offset_x_m`` from hover, smoothly."""
        now = self._clock()
        with self._lock:
            x0 = self._offset_at(now)
            self._leg = (now, now + (duration_s or self.sim.approach_time_s), x0, offset_x_m)

    def _offset_at(self, now: float) -> float:
        if self._leg is None:
            return self._offset_x_m
        t0, t1, x0, x1 = self._leg
        if now >= t1:
            self._offset_x_m = x1
            self._leg = None
            return x1
        u = (now - t0) / (t1 - t0)
        return x0 + (x1 - x0) * (0.5 - 0.5 * math.cos(math.pi * u))

    def push(self, force_base_n: NDArray[np.float64] | list[float], ramp_s: float = 0.0
             ) -> None:
        """A scripted contact on the tip (N, base frame), reached linearly over ``ramp_s``
        from now and held, on top of the bar's (zeros: let go): a touch for the contact
        benchmark. It is a force source, applied as scripted: unlike the bar's spring, which
        depends on where the tip is and so is relaxed every step for a stable coupling, a push
        does not depend on the tip, and relaxing it would only delay the true force (by ≈ 17 ms
        at 200 Hz, what the contact latency's onset figure then counted as the app's)."""
        f = np.asarray(force_base_n, dtype=float)
        now = self._clock()
        with self._lock:
            self._push = (now, max(0.0, float(ramp_s)), self._push_at(now), f)

    def _push_at(self, now: float) -> NDArray[np.float64]:
        if self._push is None:
            return np.zeros(3)
        t0, ramp, f0, f1 = self._push
        u = 1.0 if ramp <= 0.0 else min(1.0, max(0.0, (now - t0) / ramp))
        return f0 + u * (f1 - f0)

    @property
    def vehicle_offset_m(self) -> float:
        with self._lock:
            return self._offset_at(self._clock())

    @property
    def true_force_base_n(self) -> NDArray[np.float64]:
        with self._lock:
            return self._force_base_n.copy()

    @property
    def true_force_n(self) -> float:
        return float(np.linalg.norm(self.true_force_base_n))

    # ------------------------------------------------------------------ contact physics
    def contact_force(self, p_tip_base_m: NDArray[np.float64], offset_x_m: float
                      ) -> NDArray[np.float64]:
        """Spring force of the bar on a tip at ``p_tip_base_m`` (pure; N, base frame)."""
        s = self.sim
        if not s.bar:
            return np.zeros(3)
        pen = float(p_tip_base_m[0]) - (s.bar_x_m - offset_x_m)
        if pen <= 0.0:
            return np.zeros(3)
        return np.array([-s.bar_stiffness_n_per_m * pen, 0.0, 0.0])

    def world_bar_force(self, p_tip_base_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """Force (N, base frame) of the bar fixed in the world on a tip at ``p_tip_base_m``,
        with the vehicle where its position provider and attitude say now (no force while its
        position is unknown)."""
        placed = self._world_bar
        if placed is None:
            return np.zeros(3)
        bar, position = placed
        p_ned = position()
        if p_ned is None:
            return np.zeros(3)
        p_ned = np.asarray(p_ned, dtype=float)
        v = self.vehicle_now()
        R_ned_body = np.eye(3) if v is None else quat_wxyz_to_matrix(v[0])
        R_ned_base = R_ned_body @ self.calibration.R_body_base
        return bar_force_base(bar, p_tip_base_m, p_ned, R_ned_base)

    def vehicle_now(self) -> tuple[NDArray[np.float64], NDArray[np.float64] | None] | None:
        """The vehicle's attitude and acceleration now (see
        :data:`~payload_app.assembly.VehicleProvider`)."""
        if self.vehicle is not None:
            return self.vehicle()
        q_body = self.attitude() if self.attitude is not None else None
        return None if q_body is None else (q_body, None)

    def update_self_load(self) -> None:
        """The plant's specific load from the vehicle's attitude and acceleration."""
        if not has_self_load(self.arm):
            return
        v = self.vehicle_now()
        R_ned_body = np.eye(3) if v is None else quat_wxyz_to_matrix(v[0])
        accel = None if v is None else v[1]
        R_ned_base = R_ned_body @ self.calibration.R_body_base
        self.plant.set_specific_load(specific_load_base(R_ned_base, accel))

    def step(self) -> None:
        now = self._clock()
        self.update_self_load()
        with self._lock:
            offset = self._offset_at(now)
            current = self._force_base_n.copy()
            bar = self._bar_force_base_n
            pushed = self._push_at(now)
        p_tip = np.asarray(tip_position(self.plant.configuration(), self.arm), dtype=float)
        if self._world_bar is None:
            target = self.contact_force(p_tip, offset)
        else:
            target = self.world_bar_force(p_tip)
        bar = bar + RELAX_PER_STEP * (target - bar)
        if np.linalg.norm(bar) < 1e-4 and not target.any():
            bar = np.zeros(3)
        new = bar + pushed
        with self._lock:
            self._bar_force_base_n = bar
            self._force_base_n = new
        if not np.allclose(new, current, atol=1e-5):
            self.plant.set_tip_force(new)
        self.steps += 1

    def schedule_servo_silence(self, emulator: object) -> None:
        """Per ``[sim] servo_silent_*``: one servo stops answering for a while (a fault)."""
        s = self.sim
        if s.servo_silent_after_s <= 0 or emulator is None:
            return
        t_on = self._clock() + s.servo_silent_after_s
        t_off = t_on + s.servo_silent_for_s if s.servo_silent_for_s > 0 else None
        self._faults = [(t_on, True), *([(t_off, False)] if t_off is not None else [])]
        self._emulator = emulator

    def _run_faults(self, now: float) -> None:
        while self._faults and now >= self._faults[0][0]:
            _, silent = self._faults.pop(0)
            self._emulator.inject_no_reply(self.sim.servo_silent_id, silent)  # type: ignore[attr-defined]

    def start(self) -> None:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="sim-world", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def _run(self) -> None:
        next_t = self._clock()
        while not self._stop.is_set():
            self.step()
            if self._faults:
                self._run_faults(self._clock())
            next_t += self._period
            delay = next_t - self._clock()
            if delay < -0.5:
                next_t = self._clock()
            elif delay > 0:
                self._stop.wait(delay)


def emulated_world(cfg: Config, mapping: TendonMapping, calibration: FrameCalibration, *,
                   attitude: AttitudeProvider, vehicle: VehicleProvider | None) -> SimWorld:
    """The world of a service whose servos are ``emulated`` (registered by
    :mod:`payload_app.sim` as the :class:`~payload_app.assembly.WorldFactory` of that driver)."""
    return SimWorld(cfg.arm, mapping, cfg.sim, calibration, attitude=attitude, vehicle=vehicle)
