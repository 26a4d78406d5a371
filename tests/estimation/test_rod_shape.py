"""The rod's correction of the CC statics (estimation.rodshape): against the rod twins, regular
at the straight pose, and 0 where it must be."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arm import ArmParams
from estimation.force import cc_constants
from estimation.rodshape import (
    _SIGMA,
    _across_stiffness,
    _lateral_compliance,
    _torsion_nm2,
    _twist_column_arc,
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


@pytest.mark.parametrize("pose_deg", [(20.0, 0.0), (30.0, 0.0), (45.0, 0.0), (30.0, 90.0),
                                      (45.0, 180.0), (30.0, 225.0)])
@pytest.mark.parametrize("g_rz", [(0.0, W_N), (0.0, -W_N), (0.0, 0.0), (0.134, 0.369),
                                  (-0.6, 0.3)])
def test_a_force_across_the_plane_turns_the_tip_as_the_twisting_3d_rod(pose_deg, g_rz) -> None:
    """The bent 3-D rod turns its tip sideways 1.1–2.2x as far as the CC arc (it twists), and
    an in-plane force changes that: the 40 g mass hanging along the arm stiffens it by 4–7 %
    (the moment arm of the weight grows as the rod turns away), a compression softens it.
    The model's sideways response to a small force across the plane (its statics solved,
    a finite difference) is the twin's (finite differences of two 3-D solves) to 0.3 %; the
    closed form about the unloaded arc missed the hanging weight's part by up to 7.5 %."""
    psi = np.radians(pose_deg)
    twin = RodTwin3D(P, pretension_n=5.0)
    q_a = twin.actuator_commands(psi)
    e_r = np.array([math.cos(psi[1]), math.sin(psi[1]), 0.0])
    e_t = np.array([-math.sin(psi[1]), math.cos(psi[1]), 0.0])
    G0 = g_rz[0] * e_r + np.array([0.0, 0.0, g_rz[1]])
    G = G0 + 0.01 * e_t
    dw_twin = (_w_of(twin.solve(psi, G, q_actuator_m=q_a).R_base_tip)
               - _w_of(twin.solve(psi, G0, q_actuator_m=q_a).R_base_tip))
    dw_model = (np.array(loaded_configuration_uv(q_a, P, (0.0, 0.0, 0.0), tip_force_base_n=G))
                - np.array(loaded_configuration_uv(q_a, P, (0.0, 0.0, 0.0),
                                                   tip_force_base_n=G0)))
    assert dw_model @ e_t[:2] == pytest.approx(dw_twin @ e_t[:2], rel=0.003)


@pytest.mark.parametrize("theta_deg", [5.0, 20.0, 45.0])
def test_the_linearised_rod_about_the_arc_is_the_closed_form(theta_deg) -> None:
    """With no in-plane force the rod's shape is the arc, and the march of the linearised
    rod (trapezoids on the shape's grid) gives the module docstring's closed form to its
    discretisation error, < 0.1 %."""
    cst = cc_constants(P)
    th = math.radians(theta_deg)
    tens = [5.0, 5.0, 5.0, 5.0]
    k_t, t_sum = _across_stiffness(1.0, 0.0, tens, P)
    c = _lateral_compliance(th * _SIGMA, 0.0, 0.0, k_t, _torsion_nm2(P, t_sum), P)
    hs = math.sin(0.5 * th)
    la = cst.length_m * 2.0 * hs * hs / (th * th)
    closed = (la + _twist_column_arc(th, 1.0, 0.0, tens, P)) / (cst.bending_nm_per_rad + k_t)
    assert c == pytest.approx(closed, rel=1e-3)


@pytest.mark.parametrize("g_r", [0.05, 0.3, 1.0, -0.3])
def test_the_across_plane_column_is_bounded_and_continuous_towards_the_straight_pose(g_r) -> None:
    """An outward in-plane force at a small bend has a pole in the matched column (where
    θ = c·g_r, the whole bend being the load's); there it blends into the arc's closed form:
    along θ from 0 to 25° (steps of 0.05°) the correction is finite, within half the CC
    column and without jumps (at θ = 0 itself the plane is that of G's lateral part)."""
    q0 = RodTwin(P, pretension_n=5.0).actuator_commands(np.zeros(2)).tolist()
    G = (g_r, 0.0, W_N)
    assert np.all(np.isfinite(rod_jacobian_delta_uv(0.0, 0.0, G, q0, P)))
    thetas = np.linspace(1e-8, math.radians(25.0), 501)
    col = np.array([rod_jacobian_delta_uv(t, 0.0, G, q0, P)[2] for t in thetas])
    assert np.all(np.isfinite(col))
    assert np.abs(col).max() < 0.5 * 0.5 * cc_constants(P).length_m
    assert np.abs(np.diff(col)).max() < 3e-3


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
