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
