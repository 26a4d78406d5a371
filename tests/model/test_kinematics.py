"""Kinematics of one segment: the Jacobians match finite differences of the forward
kinematics everywhere in the workspace, including exactly at and near the straight pose."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arm import ArmParams, InvalidConfigurationError, OutOfWorkspaceError, UnreachableError
from arm import kinematics as kin

P = ArmParams()
THETA_MAX = P.theta_max_rad

# θ from exactly 0 through 1e-9 up to θ_max, any δ.
thetas = st.one_of(
    st.just(0.0),
    st.floats(1e-12, 1e-6),
    st.sampled_from([1e-9, 1e-8, 1e-4, 0.049999, 0.05, 0.050001]),
    st.floats(0.0, THETA_MAX),
)
deltas = st.floats(-2 * math.pi, 2 * math.pi)


def fd(f, psi, h=1e-6):
    """Central differences of f along θ (one-sided at θ < h) and δ."""
    psi = np.asarray(psi, float)
    cols = []
    for axis in range(2):
        e = np.zeros(2)
        e[axis] = h
        lo = psi - e if (axis == 1 or psi[0] >= h) else psi
        hi = psi + e
        cols.append((f(hi) - f(lo)) / (hi[axis] - lo[axis]))
    return np.stack(cols, axis=-1)


@settings(max_examples=300, deadline=None)
@given(thetas, deltas)
def test_jacobian_v_matches_finite_differences_of_tip_position(theta, delta):
    psi = np.array([theta, delta])
    np.testing.assert_allclose(
        kin.jacobian_v(psi, P), fd(lambda x: kin.tip_position(x, P), psi), atol=2e-7
    )


@settings(max_examples=300, deadline=None)
@given(thetas, deltas)
def test_jacobian_omega_matches_rdot_rt(theta, delta):
    psi = np.array([theta, delta])
    r = kin.tip_rotation(psi, P)
    d_r = fd(lambda x: kin.tip_rotation(x, P).ravel(), psi).reshape(3, 3, 2)
    for axis in range(2):
        w = d_r[..., axis] @ r.T  # skew-symmetric [ω]×
        omega = np.array([w[2, 1], w[0, 2], w[1, 0]])
        np.testing.assert_allclose(kin.jacobian_omega(psi, P)[:, axis], omega, atol=2e-6)


@settings(max_examples=200, deadline=None)
@given(thetas, deltas)
def test_jacobian_q_matches_finite_differences_of_q(theta, delta):
    psi = np.array([theta, delta])
    np.testing.assert_allclose(
        kin.jacobian_q(psi, P), fd(lambda x: kin.tendon_displacements(x, P), psi), atol=1e-9
    )


@settings(max_examples=300, deadline=None)
@given(thetas, deltas)
def test_configuration_tendons_configuration_round_trip(theta, delta):
    psi = np.array([theta, delta])
    back, residual = kin.configuration_from_tendons(kin.tendon_displacements(psi, P), P)
    assert residual < 1e-15
    np.testing.assert_allclose(back[0], theta, atol=1e-12)
    if theta > 1e-6:  # δ is undefined at the straight pose
        assert abs(math.remainder(back[1] - delta, 2 * math.pi)) < 1e-9


@settings(max_examples=300, deadline=None)
@given(thetas, deltas)
def test_configuration_tip_configuration_round_trip(theta, delta):
    psi = np.array([theta, delta])
    back = kin.configuration_from_tip_position(kin.tip_position(psi, P), P)
    np.testing.assert_allclose(back[0], theta, atol=1e-9)
    if theta > 1e-6:
        assert abs(math.remainder(back[1] - delta, 2 * math.pi)) < 1e-7


def test_tip_transform_is_a_rotation_with_the_papers_position():
    theta, delta = 0.7, 0.4
    t = kin.tip_transform([theta, delta], P)
    r = t[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(r) == pytest.approx(1.0)
    length = P.length_m
    expected = (length / theta) * np.array(
        [math.cos(delta) * (1 - math.cos(theta)), math.sin(delta) * (1 - math.cos(theta)),
         math.sin(theta)]
    )  # fmt: skip
    np.testing.assert_allclose(t[:3, 3], expected, rtol=1e-14)
    assert r[2, 2] == pytest.approx(math.cos(theta))
    assert r[0, 2] == pytest.approx(math.cos(delta) * math.sin(theta))
    assert r[1, 2] == pytest.approx(math.sin(delta) * math.sin(theta))


def test_straight_pose_is_exact_and_finite():
    t = kin.tip_transform([0.0, 1.3], P)
    np.testing.assert_array_equal(t, np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, P.length_m],
                                               [0, 0, 0, 1]]))  # fmt: skip
    for f in (kin.jacobian_v, kin.jacobian_omega, kin.jacobian_q, kin.jacobian_x):
        assert np.all(np.isfinite(f([0.0, 1.3], P)))
    # J_vθ at θ = 0 is L/2 along the bending direction (a'(0) = 1/2).
    np.testing.assert_allclose(kin.jacobian_v([0.0, 0.0], P)[:, 0], [P.length_m / 2, 0, 0])


def test_naive_formula_loses_precision_where_ours_does_not():
    theta = 1e-8
    naive = (theta * math.sin(theta) + math.cos(theta) - 1) / theta**2
    ours = kin.jacobian_v([theta, 0.0], P)[0, 0] / P.length_m
    assert abs(ours - 0.5) < 1e-15
    assert abs(naive - 0.5) > 1e-3  # the transcription is wrong by O(1) here


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(thetas, deltas), min_size=1, max_size=8))
def test_batch_results_equal_per_sample_results(pairs):
    batch = np.array(pairs, dtype=float)
    for f in (kin.tip_transform, kin.jacobian_v, kin.jacobian_omega, kin.jacobian_q,
              kin.tendon_displacements, kin.tip_position):  # fmt: skip
        out = f(batch, P)
        for i, psi in enumerate(batch):
            np.testing.assert_allclose(out[i], f(psi, P), rtol=1e-13, atol=1e-16)


def test_batches_broadcast_over_leading_axes():
    batch = np.zeros((3, 5, 2))
    batch[..., 0] = np.linspace(0, 1, 5)
    assert kin.tip_transform(batch, P).shape == (3, 5, 4, 4)
    assert kin.jacobian_q(batch, P).shape == (3, 5, 4, 2)
    assert kin.backbone_points(batch, P, 11).shape == (3, 5, 11, 3)


def test_backbone_points_run_from_base_to_tip():
    psi = [0.8, -0.5]
    pts = kin.backbone_points(psi, P, 9)
    np.testing.assert_allclose(pts[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(pts[-1], kin.tip_position(psi, P), atol=1e-15)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=-1).sum()
    assert seg == pytest.approx(P.length_m, rel=1e-2)


def test_papers_tendon_equation_for_four_tendons():
    theta, delta, r = 0.5, 0.3, P.pitch_radius_m
    q = kin.tendon_displacements([theta, delta], P)
    expected = [r * math.cos(delta + i * math.pi / 2) * theta for i in range(4)]
    np.testing.assert_allclose(q, expected, rtol=1e-14)


def test_tendon_residual_reports_inconsistent_tendons():
    q = kin.tendon_displacements([0.4, 0.2], P) + 0.002  # common-mode offset (e.g. slack)
    psi, residual = kin.configuration_from_tendons(q, P)
    assert residual == pytest.approx(0.002)
    assert psi[0] == pytest.approx(0.4)


@pytest.mark.parametrize(
    "bad, message",
    [
        ([math.nan, 0.0], "finite"),
        ([0.1, math.inf], "finite"),
        ([-0.1, 0.0], "theta must be >= 0"),
        ([0.1, 0.2, 0.3], "shape"),
        ("ab", "numeric"),
        (np.zeros((3, 3)), "shape"),
    ],
)
def test_bad_configurations_raise_a_specific_error(bad, message):
    with pytest.raises(InvalidConfigurationError, match=message):
        kin.tip_transform(bad, P)


def test_nan_in_a_batch_names_the_entry():
    batch = np.zeros((4, 2))
    batch[2, 1] = math.nan
    with pytest.raises(InvalidConfigurationError, match=r"\(2, 1\)"):
        kin.jacobian_v(batch, P)


def test_unreachable_tip_position_is_refused_with_the_nearest_point():
    with pytest.raises(UnreachableError, match="nearest reachable point"):
        kin.configuration_from_tip_position([0.0, 0.0, 0.1], P)  # too close: arm can't shorten


def test_tip_position_beyond_theta_max_is_out_of_workspace():
    p = kin.tip_position([math.radians(120), 0.0], P)
    with pytest.raises(OutOfWorkspaceError, match="theta_max"):
        kin.configuration_from_tip_position(p, P)


def test_check_workspace():
    kin.check_workspace([THETA_MAX, 0.0], P)
    with pytest.raises(OutOfWorkspaceError):
        kin.check_workspace([THETA_MAX + 1e-6, 0.0], P)


def test_tendon_input_checks():
    with pytest.raises(InvalidConfigurationError, match="shape"):
        kin.configuration_from_tendons([0.0, 0.0, 0.0], P)
    with pytest.raises(InvalidConfigurationError, match="finite"):
        kin.configuration_from_tendons([0.0, math.nan, 0.0, 0.0], P)
