"""The emulated world: the bar's spring, the vehicle's legs, the IMU's view of the plant."""

from __future__ import annotations

import numpy as np
import pytest

from arm import ArmParams
from arm.tendon_mapping import TendonMapping
from estimation.frames import quat_wxyz_to_matrix
from payload_app.config import SimConfig
from payload_app.sim_world import SimWorld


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
