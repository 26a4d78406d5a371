"""The emulated world: the bar's spring, the vehicle's legs, the IMU's view of the plant."""

from __future__ import annotations

import numpy as np
import pytest

from arm import ArmParams
from arm.kinematics import tip_position
from arm.plant import ArmPlant
from arm.tendon_mapping import TendonMapping
from estimation.frames import quat_wxyz_to_matrix
from payload_app.config import SimConfig
from payload_app.sim.world import SimWorld


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def world(clock: Clock | None = None, **sim: object) -> SimWorld:
    return SimWorld(ArmParams(), TendonMapping(), SimConfig(**sim),  # type: ignore[arg-type]
                    clock=clock or Clock())


def test_the_bar_pushes_back_proportionally_to_the_penetration() -> None:
    w = world(bar_x_m=0.10, bar_stiffness_n_per_m=50.0)
    f = w.contact_force(np.array([0.12, 0.0, 0.2]), offset_x_m=0.0)
    assert f == pytest.approx([-1.0, 0.0, 0.0])


def test_no_contact_before_the_bar() -> None:
    w = world(bar_x_m=0.10)
    assert not w.contact_force(np.array([0.05, 0.0, 0.2]), 0.0).any()


def test_no_bar_no_force() -> None:
    w = world(bar=False, bar_x_m=0.0)
    assert not w.contact_force(np.array([0.05, 0.0, 0.2]), 0.0).any()


def test_the_vehicle_approaches_when_the_perch_does_and_backs_off_on_release() -> None:
    c = Clock()
    w = world(c, approach_distance_m=0.2, approach_time_s=2.0)
    w.on_perch_state("APPROACH")
    c.t = 1.0
    assert w.vehicle_offset_m == pytest.approx(0.1)
    c.t = 2.5
    assert w.vehicle_offset_m == pytest.approx(0.2)
    w.on_perch_state("RELEASE")
    c.t = 5.0
    assert w.vehicle_offset_m == pytest.approx(0.0)


def test_the_imu_sees_the_plants_tip_rotation_under_the_vehicle_attitude() -> None:
    w = world()
    q_body = np.array([np.cos(0.1), np.sin(0.1), 0.0, 0.0])  # 11.5° roll
    w.attitude = lambda: q_body
    R = quat_wxyz_to_matrix(w.imu_orientation())
    expected = quat_wxyz_to_matrix(q_body) @ w.plant.R_base_tip()
    assert R == pytest.approx(expected, abs=1e-9)


class Pulleys:
    """Stands in for the servo emulator: its present positions, velocities, accelerations
    and torque flags (``ServoEmulator.present_motion``)."""

    def __init__(self, ticks: dict[int, float], vel: dict[int, float] | None = None,
                 acc: dict[int, float] | None = None) -> None:
        self.ticks = ticks
        self.vel = vel or {i: 0.0 for i in ticks}
        self.acc = acc or {i: 0.0 for i in ticks}

    def present_motion(self) -> tuple[dict[int, float], dict[int, float], dict[int, float],
                                      dict[int, bool]]:
        return dict(self.ticks), dict(self.vel), dict(self.acc), self.torque_enabled()

    def torque_enabled(self) -> dict[int, bool]:
        return {i: True for i in self.ticks}


def test_the_imu_sees_the_arm_where_the_pulleys_are_at_its_sample_time() -> None:
    from arm.kinematics import tendon_displacements

    w = world(bar=False)
    m = TendonMapping()
    q = np.asarray(tendon_displacements([np.radians(30.0), 0.5], ArmParams())) + 3e-4
    pulleys = Pulleys({i: m.zero_offsets_ticks[k] + m.directions[k] * q[k] / m.metres_per_tick
                       for k, i in enumerate(m.ids)})
    w.attach_servos(pulleys)
    assert not w.plant.configuration().any()  # straight: no refresh by the servo emulator
    R = quat_wxyz_to_matrix(w.imu_orientation())
    reference = ArmPlant(ArmParams(), m)
    reference.update(0.0, pulleys.ticks, pulleys.torque_enabled())
    assert reference.configuration()[0] > np.radians(20.0)
    assert R == pytest.approx(reference.R_base_tip(), abs=1e-9)


def test_the_plant_carries_its_weight_in_the_vehicles_tilt_and_acceleration() -> None:
    from estimation.selfload import specific_load_base
    from payload_app.sim.vehicle_motion import quaternion_wxyz_from_euler_zyx

    w = SimWorld(ArmParams(tip_mass_kg=0.04), TendonMapping(), SimConfig(bar=False),
                 clock=Clock())
    q_body = quaternion_wxyz_from_euler_zyx(0.0, np.radians(12.0), 0.0)
    accel = np.array([1.0, 0.0, -0.5])
    w.vehicle = lambda: (q_body, accel)
    w.step()
    expected = specific_load_base(quat_wxyz_to_matrix(q_body), accel)
    assert w.plant.specific_load_base_mps2() == pytest.approx(expected)
    w.vehicle = None  # only the attitude the app received: a = 0
    w.attitude = lambda: q_body
    w.step()
    assert w.plant.specific_load_base_mps2() == pytest.approx(
        specific_load_base(quat_wxyz_to_matrix(q_body)))


def test_a_moving_arm_loads_its_tip_mass_with_the_tips_acceleration_and_the_imu_reads_it(
) -> None:
    """The plant's tip trajectory moves as the pulleys do (its velocity and acceleration
    checked against the trajectory itself, differenced in time); the tip mass carries
    m·(g − a_tip) (the plant's equilibrium is the self-loaded statics with that tip load) and
    the IMU emulator's accelerometer reads the same a_tip − g in IMU axes."""
    from arm.kinematics import tendon_displacements
    from estimation.force import tip_position_uv, unloaded_configuration_uv
    from estimation.selfload import GRAVITY_M_S2, loaded_configuration_uv

    params = ArmParams(tip_mass_kg=0.04)
    m = TendonMapping()
    w = SimWorld(params, m, SimConfig(bar=False), clock=Clock())
    q = np.asarray(tendon_displacements([np.radians(30.0), 0.5], params)) + 3e-4
    qd = np.array([0.08, -0.03, -0.08, 0.03])  # m/s: a top-speed move
    qdd = np.array([-6.0, 2.0, 6.0, -2.0])  # m/s²: braking

    def ticks(x: np.ndarray) -> dict[int, float]:
        return {i: m.zero_offsets_ticks[k] + m.directions[k] * x[k] / m.metres_per_tick
                for k, i in enumerate(m.ids)}

    def rate(x: np.ndarray) -> dict[int, float]:
        return {i: m.directions[k] * x[k] / m.metres_per_tick for k, i in enumerate(m.ids)}

    pulleys = Pulleys(ticks(q), rate(qd), rate(qdd))
    w.attach_servos(pulleys)
    w.step()  # the specific load of the level vehicle
    w.imu_orientation()  # the first: the tip's response starts at the trajectory's motion
    a_tip = w.plant.tip_accel_base_mps2()
    h = 1e-3
    p = [tip_position_uv(unloaded_configuration_uv(q + qd * t + 0.5 * qdd * t * t, params),
                         params) for t in (-h, 0.0, h)]
    v_qs, a_qs = w.plant.tip_motion_base(pulleys.ticks, pulleys.vel, pulleys.acc,
                                         pulleys.torque_enabled())
    assert v_qs == pytest.approx((p[2] - p[0]) / (2.0 * h), rel=1e-3, abs=1e-4)
    assert a_qs == pytest.approx((p[0] - 2.0 * p[1] + p[2]) / (h * h), rel=1e-3, abs=1e-3)
    assert np.linalg.norm(a_tip) > 5.0  # the move really accelerates the tip
    assert a_tip == pytest.approx(a_qs)
    f_b = w.plant.specific_load_base_mps2()
    u, v = loaded_configuration_uv(q, params, tuple(f_b), f_tip=tuple(f_b - a_tip))
    psi = w.plant.configuration()
    assert psi[0] == pytest.approx(np.hypot(u, v), abs=1e-9)
    R_ned_imu = quat_wxyz_to_matrix(w.imu_orientation())  # level vehicle, identity mounting
    s_ned = R_ned_imu @ w.imu_specific_force()
    assert s_ned == pytest.approx(a_tip - np.array([0.0, 0.0, GRAVITY_M_S2]), abs=1e-9)


def test_the_tip_follows_the_trajectory_through_the_first_mode() -> None:
    """A steady pulley speed-up: the tip's acceleration (the first mode's response) rises
    to the trajectory's and settles there; a jolt shorter than the mode is not followed."""
    params = ArmParams(tip_mass_kg=0.04)
    m = TendonMapping()
    plant = ArmPlant(params, m)
    on = {i: True for i in m.ids}
    acc = {i: 2000.0 * m.directions[k] * (1.0 if k == 0 else -1.0) for k, i in enumerate(m.ids)}

    def at(t: float, accel: dict[int, float]) -> np.ndarray:
        vel = {i: a * t for i, a in accel.items()}
        pos = {i: m.zero_offsets_ticks[k] + 3e-4 / m.metres_per_tick * m.directions[k]
               + 0.5 * accel[i] * t * t for k, i in enumerate(m.ids)}
        plant.update(t, pos, on, vel, accel)
        return plant.tip_motion_base(pos, vel, accel, on)[1]

    zero = {i: 0.0 for i in m.ids}
    at(0.0, zero)
    a_qs = at(0.01, acc)
    early = plant.tip_accel_base_mps2()
    assert np.linalg.norm(early) < 0.3 * np.linalg.norm(a_qs)  # 10 ms into a 5 Hz mode
    for k in range(2, 120):
        a_qs = at(0.01 * k, acc)
    assert plant.tip_accel_base_mps2() == pytest.approx(a_qs, rel=0.05, abs=0.2)


def test_a_scripted_push_is_the_true_force_as_scripted_while_the_bar_relaxes() -> None:
    """A push does not depend on the tip, so the world applies it as scripted (a relaxed
    push lagged the script by ≈ 17 ms, which the contact latency counted as the app's);
    the bar's spring, which does, still relaxes towards its value."""
    c = Clock()
    w = world(c, bar=False)
    w.push([0.0, -0.5, 0.0], ramp_s=0.02)
    for t, expected in ((0.005, 0.125), (0.01, 0.25), (0.02, 0.5), (0.05, 0.5)):
        c.t = t
        w.step()
        assert w.true_force_base_n == pytest.approx([0.0, -expected, 0.0], abs=1e-12)
    w.push([0.0, 0.0, 0.0])
    w.step()
    assert not w.true_force_base_n.any()
    bar = world(c, bar_x_m=-0.01, bar_stiffness_n_per_m=50.0)  # the straight tip is past it
    spring = bar.contact_force(
        np.asarray(tip_position(bar.plant.configuration(), bar.arm), dtype=float), 0.0)
    assert spring[0] < 0.0
    bar.step()
    first = bar.true_force_base_n.copy()
    assert spring[0] < first[0] < 0.0  # relaxing towards the spring's value
    bar.step()
    assert bar.true_force_base_n[0] < first[0]
