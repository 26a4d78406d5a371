"""The perch bar fixed in the world (local NED): its force on the tip, the tip seen from where
the vehicle is, and the bar ``demo --sitl`` puts at the perch point. No SITL."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arm import ArmParams
from arm.kinematics import tip_position
from arm.tendon_mapping import TendonMapping
from estimation.frames import quat_wxyz_to_matrix
from payload_app.cmd_demo import demo_config
from payload_app.config import SimConfig
from payload_app.demo_sitl import (
    PRESS_M,
    STOP_PAST_PERCH_POINT_M,
    bar_past_perch_point_m,
    perch_bar,
    perch_point_seq,
    sitl_perch_mission,
    waypoint_ned_m,
)
from payload_app.mission_plans import offset_deg
from payload_app.sim.perch_bar import WorldBar, bar_force_base, bar_force_ned
from payload_app.sim.world import SimWorld

# a bar 10 m north, approached northwards, its face centred 4.8 m up
BAR = WorldBar(face_ned_m=(10.0, 0.0, -4.8), approach_bearing_deg=0.0, width_m=1.0,
               height_m=0.2, depth_m=0.05, stiffness_n_per_m=50.0)


def yaw_quat_wxyz(yaw_deg: float) -> np.ndarray:
    h = math.radians(yaw_deg) / 2
    return np.array([math.cos(h), 0.0, 0.0, math.sin(h)])


def test_a_tip_behind_the_face_is_pushed_back_against_the_approach() -> None:
    f = bar_force_ned(BAR, np.array([10.02, 0.1, -4.8]))
    assert f == pytest.approx([-1.0, 0.0, 0.0])


@pytest.mark.parametrize("where, tip", [
    ("in front of the face", (9.99, 0.0, -4.8)),
    ("beyond the bar's depth", (10.06, 0.0, -4.8)),
    ("beside the bar", (10.02, 0.51, -4.8)),
    ("above the bar", (10.02, 0.0, -4.91)),
    ("below the bar", (10.02, 0.0, -4.69)),
])
def test_no_force_away_from_the_bar(where: str, tip: tuple[float, float, float]) -> None:
    assert not bar_force_ned(BAR, np.array(tip)).any(), where


def test_a_bar_approached_eastwards_pushes_west() -> None:
    bar = WorldBar(face_ned_m=(0.0, 5.0, 0.0), approach_bearing_deg=90.0, stiffness_n_per_m=100.0)
    f = bar_force_ned(bar, np.array([0.3, 5.01, 0.0]))
    assert f == pytest.approx([0.0, -1.0, 0.0], abs=1e-12)


def test_the_tip_is_placed_from_the_vehicles_position_and_attitude() -> None:
    # vehicle yawed 90° (facing east) just south of the bar: the tip 3 cm to its *left* (base
    # −y = north) is 2 cm into the bar, and the push (south) is +y in the base frame
    R_ned_base = quat_wxyz_to_matrix(yaw_quat_wxyz(90.0))
    f = bar_force_base(BAR, np.array([0.0, -0.03, 0.2]), np.array([9.99, 0.0, -5.0]),
                       R_ned_base)
    assert f == pytest.approx([0.0, 1.0, 0.0], abs=1e-9)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def world_with_bar(position: np.ndarray | None, clock: Clock | None = None,
                   **sim: object) -> SimWorld:
    w = SimWorld(ArmParams(), TendonMapping(), SimConfig(**sim),  # type: ignore[arg-type]
                 attitude=lambda: yaw_quat_wxyz(0.0), clock=clock or Clock())
    w.place_bar(BAR, lambda: position)
    return w


def test_the_world_pushes_a_tip_the_vehicle_brought_into_the_bar() -> None:
    w = world_with_bar(np.array([9.99, 0.0, -5.0]))
    assert w.world_bar_force(np.array([0.03, 0.0, 0.2])) == pytest.approx([-1.0, 0.0, 0.0])


def test_the_same_tip_feels_nothing_where_the_vehicle_is_short_of_the_bar() -> None:
    w = world_with_bar(np.array([9.0, 0.0, -5.0]))
    assert not w.world_bar_force(np.array([0.03, 0.0, 0.2])).any()


def test_no_bar_force_while_the_vehicle_position_is_unknown() -> None:
    w = world_with_bar(None)
    assert not w.world_bar_force(np.array([0.03, 0.0, 0.2])).any()


def test_a_placed_bar_replaces_the_base_frame_bar_and_its_scripted_approach() -> None:
    # the base-frame bar (0.01 m ahead) would push this tip; the world bar is 1 m away
    clock = Clock()
    w = world_with_bar(np.array([9.0, 0.0, -5.0]), clock, bar_x_m=0.01,
                       approach_distance_m=0.2)
    w.on_perch_state("APPROACH")
    clock.t = 10.0
    assert w.vehicle_offset_m == 0.0
    w.step()
    assert w.true_force_n == 0.0


def test_the_waypoint_is_put_into_the_autopilots_local_frame_from_its_origin() -> None:
    mission = sitl_perch_mission(demo_config("/tmp"))
    wp = mission[perch_point_seq(mission)]
    lat, lon = offset_deg(wp.x * 1e-7, wp.y * 1e-7, 225.0, 2.0)  # origin 2 m south-west
    p = waypoint_ned_m(wp, (round(lat * 1e7), round(lon * 1e7)), home_down_m=0.01)
    assert p == pytest.approx([math.sqrt(2.0), math.sqrt(2.0), 0.01 - wp.z], abs=0.02)


def test_the_demo_bar_is_met_on_the_final_leg_and_clear_of_the_stowed_arm() -> None:
    """Where ArduCopter stops after the slow leg (STOP_PAST_PERCH_POINT_M past the perch point,
    ±0.02 m in SITL) the deployed tip is PRESS_M inside the bar's face; the stowed arm is clear
    of it there (at the nominal stop), and so is the deployed arm at the approach point."""
    cfg = demo_config("/tmp")
    mission = sitl_perch_mission(cfg)
    wp = np.array([10.0, 0.0, -5.0])
    bar = perch_bar(cfg, wp)
    deployed = tip_position(np.radians([cfg.perch.approach_theta_deg, 0.0]), cfg.arm)
    stowed = tip_position(np.zeros(2), cfg.arm)
    level = np.eye(3)
    stop = wp + np.array([STOP_PAST_PERCH_POINT_M, 0.0, 0.0])
    f = bar_force_base(bar, deployed, stop, level)
    assert f[0] == pytest.approx(-cfg.sim.bar_stiffness_n_per_m * PRESS_M)
    for wobble in (-0.02, 0.02):  # pushed into the bar wherever it holds
        assert bar_force_base(bar, deployed, stop + np.array([wobble, 0, 0]), level)[0] < 0.0
    assert not bar_force_base(bar, stowed, stop, level).any()
    approach = mission[perch_point_seq(mission) - 4]  # the approach point, before the hover
    assert approach.command == 16
    standoff = (mission[perch_point_seq(mission)].x - approach.x) * 1e-7 * math.pi / 180 \
        * 6378137.0
    assert not bar_force_base(bar, deployed, wp - np.array([standoff - 0.2, 0, 0]),
                              level).any()
    assert bar.face_ned_m[0] - wp[0] == pytest.approx(bar_past_perch_point_m(cfg))
    assert bar.face_ned_m[2] - wp[2] == pytest.approx(deployed[2])


def test_nothing_in_the_world_moves_the_vehicle_onto_a_placed_bar() -> None:
    """The force comes from where the vehicle is: short of the bar, perching changes nothing
    (no creep of the world's own)."""
    clock = Clock()
    w = world_with_bar(np.array([9.8, 0.0, -5.0]), clock)  # 0.2 m short of the bar's face
    w.on_perch_state("APPROACH")
    for _ in range(1000):  # 5 s at 200 Hz
        clock.t += 0.005
        w.step()
    assert w.true_force_n == 0.0
