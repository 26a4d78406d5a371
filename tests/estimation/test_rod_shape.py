"""The rod's correction of the CC statics (estimation.rodshape): against the rod twins, regular
at the straight pose, and 0 where it must be."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arm import ArmParams
from estimation.force import cc_constants
from estimation.rodshape import (
    rod_jacobian_delta_uv,
    shape_jacobian_delta_uv,
    twist_jacobian_delta_uv,
)
from estimation.selfload import loaded_configuration_uv
from estimation.twin import RodTwin, RodTwin3D

P = ArmParams()
W_N = 0.040 * 9.80665  # the flight study's 40 g tip mass


def _w_of(R: np.ndarray) -> np.ndarray:
    phi = math.atan2(math.hypot(R[0, 2], R[1, 2]), R[2, 2])
    de = math.atan2(R[1, 2], R[0, 2])
    return np.array([phi * math.cos(de), phi * math.sin(de)])


@pytest.mark.parametrize("pose_deg", [(0.0, 0.0), (20.0, 0.0), (45.0, 0.0), (30.0, 90.0),
                                      (45.0, 180.0)])
@pytest.mark.parametrize("g_rz", [(0.0, W_N), (0.845, -0.502 + W_N), (-0.2, 0.3), (1.2, W_N)])
def test_in_plane_loads_give_the_planar_rods_tip_angle(pose_deg, g_rz) -> None:
    """The CC arc errs by up to 0.98° here (0.46° for a paper row plus the tip mass's weight
    at θ = 45°); with the rod's shape the model's tip angle is the twin's to < 0.005°."""
    psi = np.radians(pose_deg)
    twin = RodTwin(P, pretension_n=5.0)
    q_a = twin.actuator_commands(psi)
    e_r = np.array([math.cos(psi[1]), math.sin(psi[1]), 0.0])
    G = g_rz[0] * e_r + np.array([0.0, 0.0, g_rz[1]])
    w_twin = _w_of(twin.solve(psi, G, q_actuator_m=q_a).R_base_tip)
    w_model = np.array(loaded_configuration_uv(q_a, P, (0.0, 0.0, 0.0), tip_force_base_n=G))
    assert np.degrees(np.abs(w_twin - w_model)).max() < 0.005


@pytest.mark.parametrize("theta_deg", [20.0, 30.0, 45.0])
def test_a_force_across_the_plane_turns_the_tip_as_the_twisting_3d_rod(theta_deg) -> None:
    """The bent 3-D rod turns its tip sideways 1.1–2.0x as far as the CC arc (it twists);
    the model's linearised twist brings the sideways tip angle within 8 % of the twin's."""
    psi = np.radians([theta_deg, 0.0])
    twin = RodTwin3D(P, pretension_n=5.0)
    q_a = twin.actuator_commands(psi)
    G0 = np.array([0.0, 0.0, W_N])
    G = np.array([0.0, 0.134, W_N])  # the 40 g mass rolled by 20°
    dv_twin = (_w_of(twin.solve(psi, G, q_actuator_m=q_a).R_base_tip)
               - _w_of(twin.solve(psi, G0, q_actuator_m=q_a).R_base_tip))[1]
    dv_model = (loaded_configuration_uv(q_a, P, (0.0, 0.0, 0.0), tip_force_base_n=G)[1]
                - loaded_configuration_uv(q_a, P, (0.0, 0.0, 0.0), tip_force_base_n=G0)[1])
    assert dv_model == pytest.approx(dv_twin, rel=0.08)


def test_no_force_no_correction_and_the_straight_pose_is_regular() -> None:
    cst = cc_constants(P)
    L = cst.length_m
    EI = cst.bending_nm_per_rad * L
    q0 = [0.002] * 4
    assert shape_jacobian_delta_uv(0.3, -0.2, (0.0, 0.0, 0.0), L, EI) == (0.0,) * 5
    assert twist_jacobian_delta_uv(0.0, 0.0, [5.0] * 4, P) == (0.0,) * 5
    # the twist's correction vanishes as θ² towards the straight pose, without a jump
    small = [max(abs(x) for x in twist_jacobian_delta_uv(t, 0.0, [5.0] * 4, P))
             for t in (1e-2, 1e-4, 1e-5)]
    assert small[1] < 1e-7 and small[2] < small[1]
    # at θ = 0 the shape is taken in the plane of G's lateral part: continuous with θ → 0
    # along that plane
    G = (0.1, 0.0, W_N)
    at0 = np.array(rod_jacobian_delta_uv(0.0, 0.0, G, q0, P))
    near = np.array(rod_jacobian_delta_uv(1e-7, 0.0, G, q0, P))
    assert np.all(np.isfinite(at0)) and np.abs(at0 - near).max() < 1e-8
