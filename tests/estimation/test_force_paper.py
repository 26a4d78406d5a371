import math

import numpy as np
import pytest

from arm import ArmParams
from estimation.force import (
    estimate_force_paper,
    jacobian_v_psi,
    jacobian_v_uv,
    paper_stiffness,
    tip_position_uv,
    tip_rotation_uv,
)
from estimation.projection import configuration_from_orientation, uv_from_psi

P = ArmParams()


def baseline(R, psi_ref):
    """Straightforward numpy transcription of the paper (sign-corrected, δ wrapped)."""
    psi_bar = configuration_from_orientation(R)
    d = psi_bar - psi_ref
    d[1] = (d[1] + math.pi) % (2 * math.pi) - math.pi
    return np.linalg.pinv(jacobian_v_psi(psi_ref, P).T) @ (paper_stiffness(psi_ref, P) @ d)


def test_stiffness_is_positive_definite_with_the_corrected_sign():
    K = paper_stiffness([math.radians(45), 0.3], P)
    assert np.all(np.linalg.eigvalsh(K) > 0)
    assert K[0, 0] == pytest.approx(0.0918 + 0.802, rel=2e-3)  # N·m/rad, MODEL.md numbers


def test_fast_path_batch_path_and_pinv_transcription_agree():
    rng = np.random.default_rng(1)
    psi_ref = np.column_stack([rng.uniform(0.1, 1.4, 50), rng.uniform(-3, 3, 50)])
    R = tip_rotation_uv(uv_from_psi(psi_ref) + rng.normal(scale=0.03, size=(50, 2)))
    batch = estimate_force_paper(R, psi_ref, P)
    for i in range(50):
        single = estimate_force_paper(R[i], psi_ref[i], P)
        assert single == pytest.approx(batch[i], abs=1e-12)
        assert single == pytest.approx(baseline(R[i], psi_ref[i]), abs=1e-9)


def test_recovers_a_force_along_the_observable_direction_from_its_linear_deformation():
    psi_ref = np.array([math.radians(30), math.radians(20)])
    J = jacobian_v_psi(psi_ref, P)
    F = 0.01 * J[:, 0] / np.linalg.norm(J[:, 0]) + 0.01 * J[:, 1] / np.linalg.norm(J[:, 1])
    d_psi = np.linalg.solve(paper_stiffness(psi_ref, P), J.T @ F)
    R = tip_rotation_uv(uv_from_psi(psi_ref + d_psi))
    assert estimate_force_paper(R, psi_ref, P) == pytest.approx(F, rel=2e-3, abs=1e-5)


def test_straight_pose_gives_finite_output():
    for R in (np.eye(3), tip_rotation_uv([1e-9, 2e-9]), tip_rotation_uv([0.02, -0.01])):
        F = estimate_force_paper(R, [0.0, 0.0], P)
        assert np.isfinite(F).all()


def test_delta_cut_at_180_degrees_does_not_jump():
    psi_ref = np.array([0.5, math.pi])
    R = tip_rotation_uv(uv_from_psi([0.5, -math.pi + 1e-4]))  # δ̄ measured as −π + ε
    F = estimate_force_paper(R, psi_ref, P)
    assert np.linalg.norm(F) < 0.05


def test_jacobians_match_finite_differences_of_the_tip_position():
    rng = np.random.default_rng(2)
    h = 1e-6
    for w in rng.normal(scale=0.7, size=(10, 2)):
        num = np.stack([(tip_position_uv(w + h * e, P) - tip_position_uv(w - h * e, P)) / (2 * h)
                        for e in np.eye(2)], axis=-1)
        assert jacobian_v_uv(w, P) == pytest.approx(num, abs=1e-8)
    J0 = jacobian_v_uv([0.0, 0.0], P)
    assert J0 == pytest.approx(P.length_m / 2 * np.array([[1, 0], [0, 1], [0, 0]]))


def test_cc_formulas_match_the_arm_model():
    kin = pytest.importorskip("arm.kinematics")
    psi = np.array([[0.7, 0.4], [1e-6, 1.0], [1.2, -2.5]])
    assert jacobian_v_psi(psi, P) == pytest.approx(kin.jacobian_v(psi, P), abs=1e-10)
    assert tip_rotation_uv(uv_from_psi(psi)) == pytest.approx(kin.tip_rotation(psi, P),
                                                              abs=1e-12)


def test_one_reference_broadcasts_over_a_batch_of_orientations():
    psi_ref = np.array([0.5, 0.2])
    R = tip_rotation_uv(uv_from_psi(psi_ref) + np.array([[0.01, 0.0], [0.0, 0.01], [0, 0]]))
    F = estimate_force_paper(R, psi_ref, P)
    assert F.shape == (3, 3)
    assert F[1] == pytest.approx(estimate_force_paper(R[1], psi_ref, P))
    assert F[2] == pytest.approx(np.zeros(3), abs=1e-12)
