import math

import numpy as np
import pytest

from arm import ArmParams
from estimation.force import tip_position_uv
from estimation.force_errors import InvalidSampleError
from estimation.twin import RodTwin

P = ArmParams()


@pytest.mark.parametrize("psi", [(0.5, 0.0), (0.8, math.pi), (0.3, 1.0)])
def test_unloaded_rod_is_the_commanded_circular_arc(psi):
    sol = RodTwin(P, pretension_n=2.0).solve(psi)
    assert sol.tip_angle_rad == pytest.approx(psi[0], abs=1e-9)
    w = [psi[0] * math.cos(psi[1]), psi[0] * math.sin(psi[1])]
    assert sol.tip_position_base_m == pytest.approx(tip_position_uv(w, P), abs=1e-7)


def test_small_lateral_load_on_the_straight_rod_matches_beam_theory_with_a_taut_tendon():
    F = 0.01  # N along +x; tendon 2 (at −x) is stretched and pulls back with k r² φ
    sol = RodTwin(P).solve((0.0, 0.0), (F, 0.0, 0.0))
    EI = P.backbone_modulus_pa * P.backbone_inertia_m4
    kr2 = P.tendon_stiffness_n_per_m * P.pitch_radius_m**2
    expected = F * P.length_m**2 / (2 * (EI + kr2 * P.length_m))
    assert sol.tip_angle_rad == pytest.approx(expected, rel=1e-3)
    assert sol.tensions_n[2] > 0 and sol.tensions_n[0] == 0.0


def test_pull_only_tendons_make_inward_and_outward_stiffness_differ_without_pretension():
    twin = RodTwin(P, pretension_n=0.0)
    psi = (math.radians(45), 0.0)
    inward = twin.solve(psi, (0.1, 0.0, 0.0)).tip_angle_rad - psi[0]
    outward = psi[0] - twin.solve(psi, (-0.1, 0.0, 0.0)).tip_angle_rad
    assert outward > 1.5 * inward  # one taut in-plane tendon vs two


def test_out_of_plane_force_is_rejected_by_the_planar_twin():
    with pytest.raises(InvalidSampleError, match="bending plane"):
        RodTwin(P).solve((0.5, 0.0), (0.0, 0.2, 0.0))


def test_loaded_rod_is_not_a_circular_arc():
    sol = RodTwin(P, pretension_n=5.0).solve((math.radians(30), 0.0), (0.8, 0.0, -0.3))
    curvature = np.gradient(np.arctan2(np.gradient(sol.points_base_m[:, 0]),
                                       np.gradient(sol.points_base_m[:, 2])), sol.s_m)
    assert np.ptp(curvature[5:-5]) > 0.1 * abs(np.mean(curvature))


def _cc_vs_rod(params, pretension_n, F):
    from tests.estimation.cc_helpers import cc_equilibrium

    psi = (math.radians(30), 0.0)
    twin = RodTwin(params, pretension_n=pretension_n)
    s0, s1 = twin.solve(psi), twin.solve(psi, F)
    w, _, _ = cc_equilibrium(psi, np.asarray(F, dtype=float), params, pretension_n)
    w0 = np.array([psi[0], 0.0])
    angle_ratio = (w[0] - w0[0]) / (s1.tip_angle_rad - s0.tip_angle_rad)
    pos_ratio = (np.linalg.norm(tip_position_uv(w, params) - tip_position_uv(w0, params))
                 / np.linalg.norm(s1.tip_position_base_m - s0.tip_position_base_m))
    return angle_ratio, pos_ratio


def test_cc_tip_angle_change_is_within_a_few_percent_of_the_rod_but_position_is_not():
    angle_ratio, pos_ratio = _cc_vs_rod(P, 5.0, (0.5, 0.0, -0.2))
    assert angle_ratio == pytest.approx(1.0, abs=0.03)
    assert pos_ratio < 0.3  # taut tendons: CC underestimates the tip displacement ≈4×


def test_bare_backbone_cc_underestimates_tip_displacement_by_about_a_quarter():
    bare = ArmParams(tendon_modulus_pa=1e3)  # tendons that carry (almost) nothing
    angle_ratio, pos_ratio = _cc_vs_rod(bare, 0.0, (0.02, 0.0, 0.0))
    assert angle_ratio == pytest.approx(1.0, abs=0.01)
    assert pos_ratio == pytest.approx(0.75, abs=0.05)


def test_3d_rod_reduces_to_the_planar_rod_for_in_plane_loads():
    from estimation.twin import RodTwin3D

    psi, F = (0.8, math.pi), (0.4, 0.0, 0.1)
    a = RodTwin(P, pretension_n=5.0).solve(psi, F)
    b = RodTwin3D(P, pretension_n=5.0).solve(psi, F)
    assert b.R_base_tip == pytest.approx(a.R_base_tip, abs=1e-8)
    assert b.tensions_n == pytest.approx(a.tensions_n, abs=1e-6)


def _directional_ratio_on_3d_rod(theta_deg, F):
    from estimation import ForceEstimator, ForceSample
    from estimation.twin import RodTwin3D

    twin = RodTwin3D(P, pretension_n=5.0)
    psi = (math.radians(theta_deg), 0.0)
    F = np.asarray(F, dtype=float)
    sol = twin.solve(psi, F)
    est = ForceEstimator.create("directional", P, pretension_n=5.0)
    out = est.update(ForceSample.make(0.0, sol.R_base_tip, psi,
                                      q_actuator_m=twin.actuator_commands(psi),
                                      direction_base=F / np.linalg.norm(F)))
    return float(out.force_base_n @ F / (F @ F))


def test_out_of_plane_force_on_the_straight_3d_rod_is_estimated_like_an_in_plane_one():
    assert _directional_ratio_on_3d_rod(0.0, (0.0, 0.3, 0.0)) == pytest.approx(1.0, abs=0.02)


def test_bent_rod_twists_under_an_out_of_plane_force_and_the_estimators_model_it():
    # The single NiTi backbone is torsionally soft: a bent rod turns its tip sideways ≈ 1.9x
    # as far as the CC arc does at θ = 40° (CC-only estimates read 1.9x the force). The
    # estimators' linearised twist (estimation.rodshape) brings it back to the force.
    assert _directional_ratio_on_3d_rod(40.0, (0.0, 0.3, 0.0)) == pytest.approx(1.0, abs=0.03)


@pytest.mark.parametrize("name", ["directional", "observer"])
@pytest.mark.parametrize("F", [(0.0, 0.3, 0.0), (0.2, 0.35, -0.1)])
def test_reported_2sigma_covers_the_out_of_plane_error_left_after_the_twist(name, F):
    from estimation import ForceEstimator, ForceSample
    from estimation.twin import RodTwin3D

    twin = RodTwin3D(P, pretension_n=5.0)
    psi = np.radians([40.0, 0.0])
    F = np.asarray(F)
    sol = twin.solve(psi, F)
    est = ForceEstimator.create(name, P, pretension_n=5.0)
    out = est.run([ForceSample.make(0.01 * i, sol.R_base_tip, psi,
                                    q_actuator_m=twin.actuator_commands(psi),
                                    tensions_n=sol.tensions_n,
                                    direction_base=F / np.linalg.norm(F))
                   for i in range(60)])[-1]
    err = np.abs(out.force_base_n - F)
    assert np.all(err <= 2.0 * out.sigma_n() + 1e-9)
    assert np.linalg.norm(err) <= 0.03  # the twist is modelled (CC alone erred by > 0.1 N)
