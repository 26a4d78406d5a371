"""The base's acceleration from the autopilot's accelerometer (issue 12): specific force ↔ NED
acceleration at several attitudes, the autopilot-clock alignment with the attitude, and a
stale input that becomes None and so a wider covariance, never a silent a = 0."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from arm import ArmParams
from estimation.base_accel import (
    AutopilotClock,
    BaseAccelInput,
    accel_ned_from_specific_force,
    specific_force_from_accel_ned,
)
from estimation.estimators import ForceEstimator, ForceSample
from estimation.frames import AttitudeBuffer, matrix_to_quat_wxyz
from estimation.selfload import GRAVITY_M_S2 as G
from estimation.twin import RodTwin, rot_y, rot_z


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def ypr(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """R_ned_body of aerospace Z-Y'-X'' angles (ATTITUDE's convention)."""
    return (rot_z(math.radians(yaw_deg)) @ rot_y(math.radians(pitch_deg))
            @ rot_x(math.radians(roll_deg)))


# (attitude, NED acceleration without gravity, what an FRD accelerometer reads)
READINGS = [
    ("level, at rest", ypr(0, 0, 0), [0, 0, 0], [0, 0, -G]),
    ("nose up 20°, at rest", ypr(0, 20, 0), [0, 0, 0],
     [G * math.sin(math.radians(20)), 0, -G * math.cos(math.radians(20))]),
    ("right wing down 30°, at rest", ypr(0, 0, 30), [0, 0, 0],
     [0, -G * math.sin(math.radians(30)), -G * math.cos(math.radians(30))]),
    ("level, accelerating north 3 m/s²", ypr(0, 0, 0), [3, 0, 0], [3, 0, -G]),
    ("facing east, accelerating north 3 m/s²", ypr(90, 0, 0), [3, 0, 0], [0, -3, -G]),
    ("level, climbing at 2 m/s²", ypr(0, 0, 0), [0, 0, -2], [0, 0, -G - 2]),
    ("free fall, any attitude", ypr(40, -25, 70), [0, 0, G], [0, 0, 0]),
]


@pytest.mark.parametrize(("what", "R", "a", "f"), READINGS, ids=[r[0] for r in READINGS])
def test_specific_force_and_ned_acceleration_convert_both_ways(
        what: str, R: np.ndarray, a: list[float], f: list[float]) -> None:
    np.testing.assert_allclose(specific_force_from_accel_ned(R, a), f, atol=1e-12)
    np.testing.assert_allclose(accel_ned_from_specific_force(R, f), a, atol=1e-12)


def test_the_conversions_are_inverse_at_random_attitudes_and_broadcast() -> None:
    rng = np.random.default_rng(3)
    R = np.stack([ypr(*rng.uniform(-180, 180, 3)) for _ in range(20)])
    a = rng.normal(0.0, 3.0, (20, 3))
    f = specific_force_from_accel_ned(R, a)
    assert f.shape == (20, 3)
    np.testing.assert_allclose(accel_ned_from_specific_force(R, f), a, atol=1e-12)
    # |f| is the magnitude of a − g whatever the attitude
    np.testing.assert_allclose(np.linalg.norm(f, axis=1),
                               np.linalg.norm(a - [0, 0, G], axis=1), rtol=1e-12)


def test_the_autopilot_clock_uses_the_least_delayed_message_and_restarts_on_a_reboot() -> None:
    clock = AutopilotClock(window=10)
    assert clock.to_host(1.0) is None
    for k, delay in enumerate([0.030, 0.004, 0.050, 0.012]):
        clock.observe(10.0 + 0.02 * k, 500.0 + 0.02 * k + delay)
    assert clock.offset_s == pytest.approx(490.004)
    assert clock.to_host(11.0) == pytest.approx(501.004)
    clock.observe(0.5, 600.0)  # the autopilot rebooted: its boot clock started over
    assert clock.offset_s == pytest.approx(599.5)


def _pitch_step_attitude(offset_s: float, delay_s: float) -> tuple[AttitudeBuffer,
                                                                   AutopilotClock]:
    """Attitudes every 20 ms of boot time (level until 1.0 s, then 20° nose up), arriving
    ``delay_s`` after boot time + ``offset_s`` on the host."""
    att = AttitudeBuffer(max_extrapolation_s=0.1, max_gap_s=0.5)
    clock = AutopilotClock()
    for k in range(100):
        b = 0.02 * k
        R = ypr(0, 20 if b >= 1.0 else 0, 0)
        att.push(b + offset_s + delay_s, matrix_to_quat_wxyz(R))
        clock.observe(b, b + offset_s + delay_s)
    return att, clock


def test_an_acceleration_is_rotated_with_the_attitude_of_the_instant_it_was_measured() -> None:
    """Measured level at boot time 0.9 s, it arrives 0.15 s late, after the vehicle pitched:
    rotated with the attitude at its arrival it would read g·sin 20° = 3.4 m/s² forward."""
    att, clock = _pitch_step_attitude(offset_s=100.0, delay_s=0.003)
    acc = BaseAccelInput(att, clock, stale_s=0.5)
    assert acc.push(100.0 + 0.9 + 0.15, 0.9, [0.0, 0.0, -G])
    q = acc.query(100.903)
    assert q.fresh
    np.testing.assert_allclose(q.accel_ned_mps2, [0, 0, 0], atol=1e-9)


def test_a_boot_time_on_another_time_base_falls_back_to_the_arrival_time() -> None:
    att, clock = _pitch_step_attitude(offset_s=100.0, delay_s=0.003)
    acc = BaseAccelInput(att, clock, stale_s=0.5)
    # a UNIX-epoch time_usec (PX4 with a synced clock may send one): not the boot clock
    assert acc.push(100.5, 1.7e9, [0.0, 0.0, -G])
    assert acc.latest_time_s() == pytest.approx(100.5)


def test_without_an_attitude_at_its_time_a_sample_is_refused_and_counted() -> None:
    acc = BaseAccelInput(AttitudeBuffer(), AutopilotClock())
    assert not acc.push(5.0, None, [0.0, 0.0, -G])
    assert acc.rejected == 1 and "no attitude" in acc.last_reject_reason
    assert not acc.push(5.0, None, [math.nan, 0.0, -G])
    assert acc.query(5.0).accel_ned_mps2 is None


def _level_input(stale_s: float) -> BaseAccelInput:
    att = AttitudeBuffer(max_extrapolation_s=1.0, max_gap_s=1.0)
    att.push(0.9, [1.0, 0.0, 0.0, 0.0])
    att.push(1.5, [1.0, 0.0, 0.0, 0.0])
    return BaseAccelInput(att, AutopilotClock(), stale_s=stale_s)


def test_queries_interpolate_hold_the_newest_briefly_then_answer_none() -> None:
    acc = _level_input(stale_s=0.2)
    assert acc.query(1.0).reason == "no acceleration received"
    acc.push(1.00, None, [1.0, 0.0, -G])
    acc.push(1.02, None, [2.0, 0.0, -G])
    np.testing.assert_allclose(acc.query(1.01).accel_ned_mps2, [1.5, 0, 0], atol=1e-12)
    np.testing.assert_allclose(acc.query(1.15).accel_ned_mps2, [2.0, 0, 0], atol=1e-12)
    late = acc.query(1.30)
    assert late.accel_ned_mps2 is None and not late.fresh
    assert late.age_s == pytest.approx(0.28) and "stale" in late.reason


def test_a_stale_acceleration_widens_the_covariance_and_a_fresh_one_does_not() -> None:
    """The chain the service runs: the input's answer goes into ForceSample.accel_world_mps2;
    stale, it is None and the estimate's variance grows by ((m_t + m_b/3)·3 m/s²)²."""
    params = dataclasses.replace(ArmParams(), tip_mass_kg=0.040)
    psi = np.radians([30.0, 0.0])
    twin = RodTwin(params, pretension_n=0.5)
    q = twin.actuator_commands(psi)
    R_tip = twin.solve(psi, [0.0, 0.0, params.tip_mass_kg * G]).R_base_tip
    acc = _level_input(stale_s=0.2)
    acc.push(1.0, None, [0.0, 0.0, -G])

    def estimate(t_query: float) -> tuple[float, bool]:
        a = acc.query(t_query).accel_ned_mps2
        est = ForceEstimator.create("observer", params, pretension_n=0.5)
        s = [ForceSample.make(1.0 + 0.01 * i, R_tip, psi, q_actuator_m=q, accel_world_mps2=a)
             for i in range(20)]
        e = est.run(s)[-1]
        return float(e.covariance_n2[0, 0]), a is not None

    var_fresh, used_fresh = estimate(1.1)
    var_stale, used_stale = estimate(1.5)
    assert used_fresh and not used_stale
    assert var_stale == pytest.approx(var_fresh + (0.040 * 3.0) ** 2, rel=1e-6)
