"""The simulated hardware in flight conditions (issue 12): the XL430's speed, the arm's own
weight in a tilting base, and the held configuration at an IMU sample's time."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from arm import ArmParams
from arm.controller import ControllerSnapshot, Mode, held_displacements_at
from arm.dynamixel import control_table as ct
from arm.kinematics import tendon_displacements
from arm.plant import ArmPlant
from arm.servo_emulator import MOTOR_TIME_CONSTANT_S, EmulatedServo
from arm.tendon_mapping import TendonMapping
from estimation.selfload import GRAVITY_M_S2, specific_load_base

MAPPING = TendonMapping()
ON = {i: True for i in MAPPING.ids}


def ticks_for(psi: list[float], params: ArmParams, extra_m: float = 0.0003) -> dict[int, float]:
    q = np.asarray(tendon_displacements(psi, params)) + extra_m
    return {i: MAPPING.zero_offsets_ticks[k] + MAPPING.directions[k] * q[k]
            / MAPPING.metres_per_tick for k, i in enumerate(MAPPING.ids)}


def servo_moving_to(goal: int, volts: float = 11.1) -> EmulatedServo:
    s = EmulatedServo(1, 1_000_000, initial_position_ticks=0.0)
    s.table[ct.OPERATING_MODE.address] = ct.OPERATING_MODE_EXTENDED_POSITION
    s.table[ct.TORQUE_ENABLE.address] = 1
    s.input_voltage_v = volts
    s._put(ct.GOAL_POSITION, goal)
    return s


def run(servo: EmulatedServo, seconds: float) -> None:
    for _ in range(round(seconds / 0.001)):
        servo.step(0.001)


# -- the XL430 emulator ----------------------------------------------------------------------
@pytest.mark.parametrize(("volts", "rpm"), [(9.0, 47.0), (11.1, 57.0), (12.0, 61.0)])
def test_a_long_move_runs_at_the_datasheet_no_load_speed_for_the_voltage(
        volts: float, rpm: float) -> None:
    servo = servo_moving_to(40960, volts)
    run(servo, 0.5)
    p0 = servo.position_ticks
    run(servo, 1.0)
    speed_rpm = (servo.position_ticks - p0) / ct.TICKS_PER_REV * 60.0
    assert speed_rpm == pytest.approx(rpm, rel=0.03)  # the datasheet's 47 / 57 / 61 rpm


def test_the_motor_takes_its_time_constant_to_reach_speed_and_never_overshoots() -> None:
    servo = servo_moving_to(400)
    v0 = ct.NO_LOAD_SPEED_RPM / 60.0 * ct.TICKS_PER_REV
    run(servo, MOTOR_TIME_CONSTANT_S / 2)
    assert 0.3 * v0 < servo.velocity_ticks_s < 0.7 * v0
    peak = 0.0
    for _ in range(500):
        servo.step(0.001)
        peak = max(peak, servo.position_ticks)
    assert peak <= 400.0
    assert servo.position_ticks == 400.0


def test_a_load_against_the_motion_slows_the_motor_along_the_torque_speed_line() -> None:
    free, loaded = servo_moving_to(40960), servo_moving_to(40960)
    loaded.load_fraction = 0.5  # half the stall torque, pushing the way it turns
    run(free, 0.5)
    run(loaded, 0.5)
    assert loaded.velocity_ticks_s == pytest.approx(0.5 * free.velocity_ticks_s, rel=0.02)


# -- the plant's own weight ------------------------------------------------------------------
def test_a_massless_plant_ignores_the_specific_load() -> None:
    params = ArmParams()
    a, b = ArmPlant(params, MAPPING), ArmPlant(params, MAPPING)
    b.set_specific_load(specific_load_base(Rotation.from_euler("y", 20, degrees=True)
                                           .as_matrix()))
    psi = [math.radians(30), 0.4]
    a.update(0.0, ticks_for(psi, params), ON)
    b.update(0.0, ticks_for(psi, params), ON)
    assert b.configuration() == pytest.approx(a.configuration(), abs=1e-9)


def test_a_tip_mass_weighs_like_the_tip_force_of_its_weight() -> None:
    psi = [math.radians(25), 1.0]
    massive = ArmPlant(ArmParams(tip_mass_kg=0.04), MAPPING)
    pushed = ArmPlant(ArmParams(), MAPPING)
    f_b = specific_load_base(Rotation.from_euler("xy", [10, -15], degrees=True).as_matrix(),
                             [1.0, -0.5, 0.3])
    massive.set_specific_load(f_b)
    pushed.set_tip_force(0.04 * np.asarray(f_b))
    massive.update(0.0, ticks_for(psi, ArmParams()), ON)
    pushed.update(0.0, ticks_for(psi, ArmParams()), ON)
    assert massive.configuration() == pytest.approx(pushed.configuration(), abs=1e-7)


def test_pitching_the_base_bends_a_massive_arm_away_from_the_tilt() -> None:
    plant = ArmPlant(ArmParams(tip_mass_kg=0.04, backbone_mass_kg=0.01), MAPPING)
    plant.set_specific_load(specific_load_base(np.eye(3)))
    plant.update(0.0, ticks_for([0.0, 0.0], plant.params), ON)
    assert plant.configuration()[0] == pytest.approx(0.0, abs=1e-9)  # level: hangs straight
    # nose-up 20°: gravity in the base frame points along −x, the tip swings that way
    R = Rotation.from_euler("y", 20, degrees=True).as_matrix()
    plant.set_specific_load(specific_load_base(R))
    plant.update(0.0, ticks_for([0.0, 0.0], plant.params), ON)
    theta, delta = plant.configuration()
    f_b = specific_load_base(R)
    assert f_b[0] == pytest.approx(-GRAVITY_M_S2 * math.sin(math.radians(20)))
    assert theta > math.radians(0.3)
    assert abs(abs(delta) - math.pi) < 1e-6


# -- the held configuration at a sample's time -----------------------------------------------
def snapshot(q: tuple[float, ...], v: tuple[float, ...] | None, goal: tuple[float, ...],
             t: float = 10.0) -> ControllerSnapshot:
    return ControllerSnapshot(
        time_s=t, mode=Mode.MOVING, commanded_psi=(0.0, 0.0), measured_psi=(0.0, 0.0),
        measured_residual_m=0.0, commanded_tendon_displacements_m=goal,
        goal_tendon_displacements_m=goal,
        tendon_displacements_m=q, tendon_velocities_m_s=v, reading_time_s=t, tensions_n=None,
        servo_health={},
        motion=None, deadline_misses=0, ticks=1, last_tick_s=0.0, faults=())


def test_the_held_displacements_move_on_with_the_pulleys_to_the_sample_time() -> None:
    snap = snapshot((0.001, -0.001), (0.04, -0.04), (0.003, -0.003))
    assert held_displacements_at(snap, 10.01, 0.04) == pytest.approx((0.0014, -0.0014))
    assert held_displacements_at(snap, 9.99, 0.04) == pytest.approx((0.0006, -0.0006))


def test_the_held_displacements_stop_at_the_goal_and_at_the_horizon() -> None:
    snap = snapshot((0.001, 0.0), (0.04, 0.04), (0.0015, 0.05))
    q = held_displacements_at(snap, 10.5, 0.02)  # half a second later: horizon 20 ms
    assert q == pytest.approx((0.0015, 0.0008))  # at its goal / 20 ms of motion, no further


def test_without_a_velocity_the_reading_is_used_as_read() -> None:
    assert held_displacements_at(snapshot((0.001,), None, (0.002,)), 10.01, 0.04) == (0.001,)
    assert held_displacements_at(snapshot((math.nan,), None, (0.002,)), 10.0, 0.04) is None
