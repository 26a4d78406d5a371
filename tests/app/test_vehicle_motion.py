"""Scripted vehicle motion: smooth, bounded hover wobble and a smooth approach leg."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from payload_app.sim.vehicle_motion import (
    HoverMotion,
    euler_zyx_from_quaternion_wxyz,
    quaternion_wxyz_from_euler_zyx,
)


@given(st.floats(-3.0, 3.0), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
@settings(max_examples=100, deadline=None)
def test_euler_quaternion_round_trip(roll: float, pitch: float, yaw: float) -> None:
    q = quaternion_wxyz_from_euler_zyx(roll, pitch, yaw)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    assert euler_zyx_from_quaternion_wxyz(q) == pytest.approx((roll, pitch, yaw), abs=1e-6)


def test_hover_wobble_stays_within_its_amplitude() -> None:
    m = HoverMotion(wobble_deg=2.0)
    rp = np.array([m.state(t).roll_pitch_yaw_rad[:2] for t in np.arange(0, 60, 0.05)])
    assert np.abs(rp).max() <= math.radians(2.0) + 1e-9
    assert np.abs(rp).max() > math.radians(1.0)


def test_reported_rates_match_the_attitude_derivative() -> None:
    m = HoverMotion(wobble_deg=2.0, yaw_wander_deg=0.0)
    t, h = 3.3, 1e-5
    r0 = np.array(m.state(t - h).roll_pitch_yaw_rad)
    r1 = np.array(m.state(t + h).roll_pitch_yaw_rad)
    # Small angles: body rates ≈ Euler-angle rates.
    assert m.state(t).rates_body_rad_s[:2] == pytest.approx((r1 - r0)[:2] / (2 * h), abs=2e-3)


def test_the_approach_leg_moves_smoothly_by_its_displacement() -> None:
    m = HoverMotion(approach=(1.0, 5.0, (2.0, 0.0, 0.0)))
    assert m.state(0.5).position_ned_m[0] == pytest.approx(0.0)
    assert m.state(3.0).position_ned_m[0] == pytest.approx(1.0)
    assert m.state(6.0).position_ned_m[0] == pytest.approx(2.0)
    assert m.state(1.0).velocity_ned_m_s[0] == pytest.approx(0.0, abs=1e-9)


def test_the_acceleration_is_the_second_derivative_of_the_position() -> None:
    m = HoverMotion(approach=(1.0, 3.0, (2.0, -1.0, 0.5)))
    h = 1e-4
    for t in (0.5, 1.3, 2.0, 2.9, 3.5):
        p = [m.state(t + k * h).position_ned_m for k in (-1, 0, 1)]
        fd = (p[0] - 2 * p[1] + p[2]) / h**2
        np.testing.assert_allclose(m.state(t).accel_ned_mps2, fd, atol=1e-3)
    assert np.linalg.norm(m.state(1.2).accel_ned_mps2) > 1.0
    np.testing.assert_array_equal(m.state(0.5).accel_ned_mps2, np.zeros(3))


def test_a_lean_tilts_the_vehicle_without_moving_it() -> None:
    m = HoverMotion(wobble_deg=0.0, yaw_wander_deg=0.0, leans=((2.0, 2.0, 0.0, 15.0),))
    assert m.state(3.0).roll_pitch_yaw_rad[1] == pytest.approx(math.radians(15.0))
    assert m.state(1.9).roll_pitch_yaw_rad[1] == pytest.approx(0.0, abs=1e-12)
    assert m.state(4.1).roll_pitch_yaw_rad[1] == pytest.approx(0.0, abs=1e-12)
    assert not m.state(3.0).accel_ned_mps2.any()
    assert m.state(3.0).position_ned_m == pytest.approx(m.state(1.0).position_ned_m)


def test_the_approach_lean_blends_from_start_to_end() -> None:
    m = HoverMotion(wobble_deg=0.0, yaw_wander_deg=0.0, approach=(1.0, 3.0, (0.0, 0.0, 0.0)),
                    approach_lean_deg=(0.0, 12.0))
    assert m.state(0.5).roll_pitch_yaw_rad[1] == pytest.approx(0.0, abs=1e-12)
    assert m.state(2.0).roll_pitch_yaw_rad[1] == pytest.approx(-math.radians(6.0))
    assert m.state(3.5).roll_pitch_yaw_rad[1] == pytest.approx(-math.radians(12.0))


class ScriptedAutopilot:
    """The part of the mocked autopilot the demo's approach listener uses."""

    def __init__(self) -> None:
        self.motion = HoverMotion(wobble_deg=0.0, yaw_wander_deg=0.0)
        self.t = 10.0

    def now(self) -> float:
        return self.t


def test_the_demo_vehicle_leans_into_the_approach_and_levels_on_the_way_back() -> None:
    from payload_app.cmd_demo import APPROACH_LEAN_DEG, demo_config, lean_into_approach

    cfg = demo_config("/tmp")
    ap = ScriptedAutopilot()
    listener = lean_into_approach(ap, cfg)
    listener(type("S", (), {"name": "APPROACH"})())
    span = cfg.sim.approach_time_s
    at_bar = ap.motion.state(10.0 + span + 0.1)
    assert at_bar.roll_pitch_yaw_rad[1] == pytest.approx(-math.radians(APPROACH_LEAN_DEG))
    assert at_bar.position_ned_m[0] - ap.motion.hover_ned_m[0] == pytest.approx(
        cfg.sim.approach_distance_m)
    ap.t = 20.0
    listener(type("S", (), {"name": "RELEASE"})())
    assert ap.motion.state(20.0).roll_pitch_yaw_rad[1] == pytest.approx(
        -math.radians(APPROACH_LEAN_DEG))  # no jump when it starts back
    back = ap.motion.state(20.0 + span + 0.1)
    assert back.roll_pitch_yaw_rad[1] == pytest.approx(0.0, abs=1e-12)
    assert back.position_ned_m == pytest.approx([0.0, 0.0, -5.0])
