"""The estimators and the arm package agree on which tendon is which, and the reference an
estimator gets is the unloaded configuration the held tendons imply (issue 12)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arm import ArmParams
from arm.kinematics import tendon_displacements, tip_rotation
from arm.statics import equilibrium_configuration
from arm.tendon_mapping import actuator_displacements
from estimation.estimators import ForceEstimator, ForceSample
from estimation.force import (
    holding_tensions_uv,
    tendon_displacements_uv,
    unloaded_configuration_uv,
)

P = ArmParams()


@pytest.mark.parametrize("delta_deg", [0.0, 45.0, 90.0, 135.0, -100.0, 180.0])
def test_estimator_tendon_numbering_is_the_arm_packages(delta_deg: float) -> None:
    psi = np.array([0.4, math.radians(delta_deg)])
    w = psi[0] * np.array([math.cos(psi[1]), math.sin(psi[1])])
    np.testing.assert_allclose(tendon_displacements_uv(w, P), tendon_displacements(psi, P),
                               atol=1e-15)
    q_arm = actuator_displacements(psi, P, pretension_n=0.5)
    q_est = (tendon_displacements_uv(w, P)
             + holding_tensions_uv(w, P, 0.5) / P.tendon_stiffness_n_per_m)
    np.testing.assert_allclose(q_est, q_arm, atol=1e-15)


@pytest.mark.parametrize("kind", ["observer", "paper", "directional"])
@pytest.mark.parametrize("delta_deg", [45.0, 90.0, -100.0])
def test_unloaded_arm_held_by_the_controllers_commands_reads_no_force(
        kind: str, delta_deg: float) -> None:
    psi = np.array([0.4, math.radians(delta_deg)])
    q = actuator_displacements(psi, P, pretension_n=0.5)
    opts = {"prior": ("base", [1.0, 0.0, 0.0])} if kind == "directional" else {}
    est = ForceEstimator.create(kind, P, **opts)
    for i in range(30):
        out = est.update(ForceSample.make(i * 0.01, tip_rotation(psi, P), psi, q_actuator_m=q))
    assert out.valid
    assert float(np.linalg.norm(out.force_base_n)) < 1e-6


@pytest.mark.parametrize("q_extra", [[0.0, 0.0, 0.0, 0.0], [1e-3, -5e-4, 0.0, 3e-4],
                                     [-2e-3, -2e-3, -2e-3, -2e-3], [4e-3, 0.0, 4e-3, 0.0]])
@pytest.mark.parametrize("psi", [[0.0, 0.0], [1e-9, 0.3], [0.4, 1.57], [0.7, -2.5]])
def test_unloaded_configuration_matches_the_arm_statics(psi: list[float],
                                                        q_extra: list[float]) -> None:
    q = actuator_displacements(np.array(psi), P, pretension_n=0.5) + np.array(q_extra)
    u, v = unloaded_configuration_uv(q, P)
    want = np.asarray(equilibrium_configuration(q, P), dtype=float)
    w_want = want[0] * np.array([math.cos(want[1]), math.sin(want[1])])
    np.testing.assert_allclose([u, v], w_want, atol=1e-9)


def test_unloaded_configuration_at_the_straight_pose_is_regular() -> None:
    q = actuator_displacements(np.array([0.0, 0.0]), P, pretension_n=0.5)
    u, v = unloaded_configuration_uv(q, P)
    assert math.hypot(u, v) < 1e-15
