"""A stack of segments: one segment equals the single-segment model; Jacobians of a stack
match finite differences; upper tendons see lower-segment bending."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arm import ArmParams, InvalidConfigurationError, InvalidParameterError, stiffness
from arm import kinematics as kin
from arm.multisegment import SegmentStack

P = ArmParams()
psis = st.tuples(st.one_of(st.just(0.0), st.floats(0.0, P.theta_max_rad)),
                 st.floats(-math.pi, math.pi))  # fmt: skip


@settings(max_examples=100, deadline=None)
@given(psis)
def test_one_segment_stack_equals_the_single_segment_model(pair):
    stack = SegmentStack((P,))
    psi = np.array([pair])
    np.testing.assert_allclose(stack.tip_transform(psi), kin.tip_transform(pair, P), atol=1e-15)
    np.testing.assert_allclose(stack.jacobian_v(psi), kin.jacobian_v(pair, P), atol=1e-15)
    np.testing.assert_allclose(stack.jacobian_omega(psi), kin.jacobian_omega(pair, P), atol=1e-15)
    np.testing.assert_allclose(stack.jacobian_q(psi), kin.jacobian_q(pair, P), atol=1e-15)
    np.testing.assert_allclose(
        stack.tendon_displacements(psi)[0], kin.tendon_displacements(pair, P), atol=1e-15
    )
    np.testing.assert_allclose(
        stack.configuration_stiffness(psi), stiffness.configuration_stiffness(pair, P), atol=1e-14
    )


def stack3():
    return SegmentStack(
        (P, ArmParams(length_m=0.15, tendon_phase_rad=math.pi / 4), ArmParams(length_m=0.1))
    )


def test_stack_jacobians_match_finite_differences():
    stack = stack3()
    psi = np.array([[0.4, 0.3], [0.7, -1.2], [0.2, 2.0]])
    h = 1e-6
    jv, jw = stack.jacobian_v(psi), stack.jacobian_omega(psi)
    r0 = stack.tip_transform(psi)[:3, :3]
    for col in range(6):
        d = np.zeros(6)
        d[col] = h
        hi, lo = psi + d.reshape(3, 2), psi - d.reshape(3, 2)
        t_hi, t_lo = stack.tip_transform(hi), stack.tip_transform(lo)
        np.testing.assert_allclose(jv[:, col], (t_hi[:3, 3] - t_lo[:3, 3]) / (2 * h), atol=1e-7)
        w = ((t_hi[:3, :3] - t_lo[:3, :3]) / (2 * h)) @ r0.T
        np.testing.assert_allclose(jw[:, col], [w[2, 1], w[0, 2], w[1, 0]], atol=1e-6)
        q_fd = (stack.tendon_displacements(hi) - stack.tendon_displacements(lo)) / (2 * h)
        np.testing.assert_allclose(stack.jacobian_q(psi)[:, col], q_fd.ravel(), atol=1e-9)


def test_upper_tendons_change_length_when_a_lower_segment_bends():
    stack = stack3()
    psi = np.zeros((3, 2))
    psi[0] = [0.5, 0.0]
    q = stack.tendon_displacements(psi)
    assert np.all(np.abs(q[1]) > 1e-3)  # segment 1 tendons run through bent segment 0
    assert np.allclose(q[2, [0, 2]], [P.pitch_radius_m * 0.5, -P.pitch_radius_m * 0.5])


def test_stack_tendon_round_trip_and_softer_long_tendons():
    stack = stack3()
    psi = np.array([[0.4, 0.3], [0.7, -1.2], [0.2, 2.0]])
    back, residual = stack.configuration_from_tendons(stack.tendon_displacements(psi))
    np.testing.assert_allclose(back, psi, atol=1e-10)
    assert residual < 1e-14
    k = stack.tendon_stiffnesses()
    assert k[0, 0] > k[1, 0] > k[2, 0]


def test_stack_stiffness_symmetric_positive_definite():
    stack = stack3()
    psi = np.array([[0.4, 0.3], [0.7, -1.2], [0.2, 2.0]])
    tau = np.full((3, 4), 2.0)
    for kwargs in ({}, {"tensions": tau}):
        k = stack.configuration_stiffness(psi, **kwargs)
        np.testing.assert_allclose(k, k.T, atol=1e-14)
        assert np.all(np.linalg.eigvalsh(k) > 0)


def test_stack_from_toml_section():
    stack = SegmentStack.from_mapping({"length_m": 0.2, "segments": 2})
    assert stack.n_segments == 2 and stack.segments[1].length_m == 0.2
    mixed = SegmentStack.from_mapping({"segments": [{}, {"length_m": 0.1}]})
    assert mixed.segments[0].length_m == P.length_m and mixed.segments[1].length_m == 0.1
    with pytest.raises(InvalidParameterError, match=r"arm\.segments\[1\]\.bogus"):
        SegmentStack.from_mapping({"segments": [{}, {"bogus": 1}]})
    with pytest.raises(InvalidParameterError, match="at least 1"):
        SegmentStack.from_mapping({"segments": 0})


def test_stack_rejects_wrong_shapes():
    with pytest.raises(InvalidConfigurationError, match=r"\(\.\.\., 3, 2\)"):
        stack3().tip_transform(np.zeros((2, 2)))
    with pytest.raises(InvalidConfigurationError, match="finite"):
        stack3().tendon_displacements(np.full((3, 2), math.nan))
