"""Statics and stiffness: the corrected tendon-term sign, pull-only tendons, equilibrium."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arm import ArmParams, InvalidConfigurationError, InvalidParameterError, statics, stiffness
from arm import kinematics as kin
from arm.model import evaluate

P = ArmParams()
thetas = st.one_of(st.just(0.0), st.floats(1e-9, 1e-5), st.floats(0.0, P.theta_max_rad))
deltas = st.floats(-math.pi, math.pi)


def test_paper_numbers_of_the_stiffness_terms():
    assert P.tendon_stiffness_n_per_m == pytest.approx(2785, rel=1e-3)
    assert P.bending_stiffness_nm_per_rad * 1e3 == pytest.approx(91.8, rel=1e-3)
    k = stiffness.configuration_stiffness([math.radians(45), 0.0], P)
    # H + J_qᵀ K_q J_q = diag(91.8 + 802, 802 θ²) N·mm/rad with all four tendons taut.
    assert k[0, 0] * 1e3 == pytest.approx(91.8 + 802, rel=2e-3)
    assert k[1, 1] * 1e3 == pytest.approx(802 * math.radians(45) ** 2, rel=2e-3)


def test_papers_printed_sign_would_make_the_arm_unstable():
    psi = [math.radians(30), 0.0]
    jq = kin.jacobian_q(psi, P)
    h = np.diag([P.bending_stiffness_nm_per_rad, 0.0])
    printed = h - jq.T @ (P.tendon_stiffness_n_per_m * np.eye(4)) @ jq
    assert np.all(np.linalg.eigvalsh(printed) < 0)
    assert np.all(np.linalg.eigvalsh(stiffness.configuration_stiffness(psi, P)) > 0)


@pytest.mark.parametrize("taut, expected_n_mm", [((1, 0, 0, 0), 493), ((1, 0, 1, 0), 894),
                                                 ((0, 0, 0, 0), 91.8)])  # fmt: skip
def test_only_taut_tendons_stiffen_the_arm(taut, expected_n_mm):
    k = stiffness.configuration_stiffness([math.radians(30), 0.0], P, taut=np.array(taut, bool))
    assert k[0, 0] * 1e3 == pytest.approx(expected_n_mm, rel=3e-3)


def hessian_of_energy(psi, q_act, h=1e-5):
    """Finite-difference Hessian of U(ψ) = E + Σ k/2 max(0, q_act − q(ψ))²."""

    def energy(x):
        q = kin.tendon_displacements(x, P)
        stretch = np.maximum(q_act - q, 0.0)
        return (0.5 * P.bending_stiffness_nm_per_rad * x[0] ** 2
                + 0.5 * P.tendon_stiffness_n_per_m * np.sum(stretch**2))  # fmt: skip

    psi = np.asarray(psi, float)
    out = np.zeros((2, 2))
    for i in range(2):
        for j in range(2):
            ei, ej = np.eye(2)[i] * h, np.eye(2)[j] * h
            out[i, j] = (energy(psi + ei + ej) - energy(psi + ei - ej) - energy(psi - ei + ej)
                         + energy(psi - ei - ej)) / (4 * h * h)  # fmt: skip
    return out


@settings(max_examples=60, deadline=None)
@given(st.floats(0.1, P.theta_max_rad), deltas, st.floats(0.5e-3, 3e-3))
def test_stiffness_with_tensions_is_the_hessian_of_the_energy(theta, delta, pre_m):
    psi = np.array([theta, delta])
    q_act = kin.tendon_displacements(psi, P) + pre_m  # every tendon stretched by pre_m
    tau = statics.tendon_tensions(psi, q_act, P)
    k = stiffness.configuration_stiffness(psi, P, tensions=tau)
    np.testing.assert_allclose(k, hessian_of_energy(psi, q_act), rtol=2e-4, atol=2e-6)


@settings(max_examples=200, deadline=None)
@given(thetas, deltas, st.floats(0.0, 5.0))
def test_k_psi_is_symmetric_positive_definite_with_an_antagonistic_tendon_taut(theta, delta, pre):
    psi = np.array([theta, delta])
    tau = statics.holding_tensions(psi, P, pretension_n=pre)
    # All four taut (the paper's K_q), or the pull-only tensions that hold the pose.
    for tensions, taut in ((None, None), (tau, tau > 0.0)):
        k = stiffness.configuration_stiffness(psi, P, tensions=tensions, taut=taut)
        np.testing.assert_allclose(k, k.T, atol=1e-15)
        # In the coordinates (dθ, θ dδ) K is regular everywhere; at θ = 0, δ is not a coordinate.
        if theta >= 1e-6:
            d = np.diag([1.0, 1.0 / theta])
            assert np.all(np.linalg.eigvalsh(d @ k @ d) > 0.0)
        else:  # δ degenerates: K_δ· → 0 like θ, K_θθ stays positive
            assert k[0, 0] > 0.0 and np.all(np.abs(k[1]) <= 1e-15 + 1e-5 * theta)


def test_active_term_changes_only_the_delta_entries():
    psi = [math.radians(40), 0.0]
    tau = statics.holding_tensions(psi, P, pretension_n=1.0)
    passive = stiffness.configuration_stiffness(psi, P, taut=tau > 0)
    active = stiffness.configuration_stiffness(psi, P, tensions=tau)
    assert active[0, 0] == pytest.approx(passive[0, 0], rel=1e-14)
    # At the unloaded equilibrium the active term adds θ²·E_pI_p/L to K_δδ.
    assert active[1, 1] - passive[1, 1] == pytest.approx(
        math.radians(40) ** 2 * P.bending_stiffness_nm_per_rad, rel=1e-9
    )


@settings(max_examples=200, deadline=None)
@given(thetas, deltas, st.floats(0.0, 3.0),
       st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3))  # fmt: skip
def test_holding_tensions_pull_only_and_satisfy_the_equilibrium(theta, delta, pre, force):
    psi = np.array([theta, delta])
    wrench = np.array([*force, 0.0, 0.0, 0.0])
    tau = statics.holding_tensions(psi, P, wrench=wrench, pretension_n=pre)
    assert np.all(tau >= pre - 1e-12)
    lhs = kin.jacobian_q(psi, P).T @ tau + statics.generalized_force(psi, wrench, P)
    np.testing.assert_allclose(lhs, statics.elastic_gradient(psi, P), atol=1e-10)


def test_equilibrium_under_load_matches_the_compliance():
    psi_cmd = np.array([math.radians(30), 0.0])
    q_act = kin.tendon_displacements(psi_cmd, P) + 1e-3
    rest = statics.equilibrium_configuration(q_act, P)
    tau = statics.tendon_tensions(rest, q_act, P)
    force = np.array([0.0, 0.0, 0.05])
    loaded = statics.equilibrium_configuration(q_act, P, tip_force_base=force, psi0=rest)
    k = stiffness.configuration_stiffness(rest, P, tensions=tau)
    d_psi_lin = np.linalg.solve(k, kin.jacobian_v(rest, P).T @ force)
    np.testing.assert_allclose(loaded - rest, d_psi_lin, rtol=0.02, atol=1e-6)


def test_equilibrium_at_straight_pose_with_pretension_stays_straight():
    psi = statics.equilibrium_configuration(np.full(4, 1e-3), P)
    assert psi[0] == pytest.approx(0.0, abs=1e-12)


def test_slack_tendons_make_outward_loading_softer():
    """A force pushing the tip back towards straight unloads the pulling tendon."""
    psi_cmd = np.array([math.radians(45), 0.0])
    q_act = kin.tendon_displacements(psi_cmd, P)  # no pretension: antagonists slack
    rest = statics.equilibrium_configuration(q_act, P)
    inward = statics.equilibrium_configuration(q_act, P, tip_force_base=[0.2, 0, 0], psi0=rest)
    outward = statics.equilibrium_configuration(q_act, P, tip_force_base=[-0.2, 0, 0], psi0=rest)
    assert abs(outward[0] - rest[0]) > abs(inward[0] - rest[0])


def test_task_stiffness_and_compliance_are_consistent_and_finite():
    for psi in ([0.0, 0.0], [1e-9, 0.3], [0.6, -1.0]):
        c = stiffness.task_compliance(psi, P)
        kx = stiffness.task_stiffness(psi, P)
        assert np.all(np.isfinite(c)) and np.all(np.isfinite(kx))
        np.testing.assert_allclose(c, c.T, atol=1e-15)
        assert np.all(np.linalg.eigvalsh(c) > -1e-15)
    psi = [0.6, -1.0]
    jv = kin.jacobian_v(psi, P)
    np.testing.assert_allclose(
        stiffness.task_compliance(psi, P),
        jv @ np.linalg.inv(stiffness.configuration_stiffness(psi, P)) @ jv.T,
        rtol=1e-9,
    )
    # K_X inverts the compliance on the tip's reachable tangent plane.
    kx = stiffness.task_stiffness(psi, P)
    proj = jv @ np.linalg.pinv(jv)
    np.testing.assert_allclose(kx @ stiffness.task_compliance(psi, P), proj, atol=1e-9)


def test_task_stiffness_force_term_vanishes_for_zero_force():
    psi = [0.5, 0.2]
    np.testing.assert_allclose(
        stiffness.task_stiffness(psi, P, force_base=[0, 0, 0]), stiffness.task_stiffness(psi, P)
    )
    assert not np.allclose(
        stiffness.task_stiffness(psi, P, force_base=[0.5, 0, 0]), stiffness.task_stiffness(psi, P)
    )


def test_batch_stiffness_equals_per_sample():
    rng = np.random.default_rng(1)
    batch = np.column_stack([rng.uniform(0, 1.5, 20), rng.uniform(-3, 3, 20)])
    batch[0, 0] = 0.0
    tau = statics.holding_tensions(batch, P, pretension_n=0.5)
    for kwargs in ({}, {"tensions": tau}):
        out = stiffness.configuration_stiffness(batch, P, **kwargs)
        for i in range(len(batch)):
            per = {k: v[i] for k, v in kwargs.items()}
            single = stiffness.configuration_stiffness(batch[i], P, **per)
            np.testing.assert_allclose(out[i], single, rtol=1e-13, atol=1e-15)


def test_evaluate_equals_the_public_functions():
    for psi in ([0.0, 0.0], [1e-9, 0.4], [5e-4, 1.0], [0.03, -2.0], [0.3, 2.0], [1.5, -0.7]):
        m = evaluate(psi, P)
        np.testing.assert_allclose(m.T_base_tip, kin.tip_transform(psi, P), atol=1e-16)
        np.testing.assert_allclose(m.J_q, kin.jacobian_q(psi, P), atol=1e-16)
        np.testing.assert_allclose(m.J_v, kin.jacobian_v(psi, P), atol=1e-16)
        np.testing.assert_allclose(m.K_psi, stiffness.configuration_stiffness(psi, P), atol=1e-16)
    batch = np.array([[0.0, 0.0], [0.3, 2.0]])
    mb = evaluate(batch, P)
    np.testing.assert_allclose(mb.K_psi[1], evaluate(batch[1], P).K_psi, rtol=1e-14)


def test_bad_tension_inputs():
    with pytest.raises(InvalidConfigurationError, match="only pull"):
        stiffness.configuration_stiffness([0.3, 0.0], P, tensions=[1.0, -1.0, 0.0, 0.0])
    with pytest.raises(InvalidConfigurationError, match="pretension"):
        statics.holding_tensions([0.3, 0.0], P, pretension_n=math.nan)
    with pytest.raises(InvalidConfigurationError, match="wrench"):
        statics.holding_tensions([0.3, 0.0], P, wrench=[1.0, 2.0])


@pytest.mark.parametrize(
    "kwargs, message",
    [({"length_m": 0.0}, "length_m must be positive"),
     ({"backbone_modulus_pa": -1.0}, "backbone_modulus_pa must be positive"),
     ({"pitch_radius_m": math.nan}, "finite"),
     ({"n_tendons": 2}, "at least 3"),
     ({"theta_max_rad": 4.0}, "at most")],
)  # fmt: skip
def test_bad_parameters_raise_a_specific_error(kwargs, message):
    with pytest.raises(InvalidParameterError, match=message):
        ArmParams(**kwargs)


def test_params_from_mapping_uses_user_units_and_names_bad_keys():
    p = ArmParams.from_mapping({"length_m": 0.3, "theta_max_deg": 60})
    assert p.length_m == 0.3 and p.theta_max_rad == pytest.approx(math.radians(60))
    assert ArmParams.from_mapping(p.to_mapping()) == p
    with pytest.raises(InvalidParameterError, match=r"arm\.lenght_m"):
        ArmParams.from_mapping({"lenght_m": 0.3})
    with pytest.raises(InvalidParameterError, match=r"arm\.length_m must be a number"):
        ArmParams.from_mapping({"length_m": "long"})
