"""The per-tick single-configuration paths (floats) agree with the batch (numpy) paths.

``holding_tensions``, ``actuator_displacements`` and ``configuration_from_tendons`` take a fast
float path for one configuration (the controller calls them every tick); a batch of one goes
through the vectorised code. Both must give the same numbers everywhere, θ = 0 included.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arm.errors import InvalidConfigurationError
from arm.kinematics import configuration_from_tendons
from arm.params import ArmParams
from arm.statics import holding_tensions
from arm.tendon_mapping import actuator_displacements

PARAMS = ArmParams()
thetas = st.one_of(st.just(0.0), st.floats(0.0, PARAMS.theta_max_rad))
deltas = st.floats(-4 * math.pi, 4 * math.pi)
pretensions = st.one_of(st.just(0.0), st.floats(0.0, 3.0))


@settings(max_examples=300, deadline=None)
@given(thetas, deltas, pretensions)
def test_holding_tensions_single_equals_batch(theta: float, delta: float, pre: float) -> None:
    psi = np.array([theta, delta])
    one = holding_tensions(psi, PARAMS, pretension_n=pre)
    batch = holding_tensions(psi[None], PARAMS, pretension_n=pre)[0]
    assert one.shape == (PARAMS.n_tendons,)
    np.testing.assert_allclose(one, batch, rtol=1e-12, atol=1e-12)
    assert np.all(one >= pre)


@settings(max_examples=300, deadline=None)
@given(thetas, deltas, pretensions, st.booleans())
def test_actuator_displacements_single_equals_batch(theta: float, delta: float, pre: float,
                                                    stretch: bool) -> None:
    psi = [theta, delta]
    one = actuator_displacements(psi, PARAMS, pretension_n=pre, compensate_stretch=stretch)
    batch = actuator_displacements(np.array([psi]), PARAMS, pretension_n=pre,
                                   compensate_stretch=stretch)[0]
    np.testing.assert_allclose(one, batch, rtol=1e-12, atol=1e-15)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-0.01, 0.01), min_size=4, max_size=4))
def test_configuration_from_tendons_single_equals_batch(q: list[float]) -> None:
    psi, res = configuration_from_tendons(q, PARAMS)
    psi_b, res_b = configuration_from_tendons(np.array([q]), PARAMS)
    assert psi.shape == (2,) and np.shape(res) == ()
    np.testing.assert_allclose(psi[0], psi_b[0, 0], rtol=1e-12, atol=1e-15)
    if psi[0] > 1e-9:  # δ means nothing at θ = 0
        assert math.isclose(math.remainder(psi[1] - psi_b[0, 1], 2 * math.pi), 0.0,
                            abs_tol=1e-9)
    np.testing.assert_allclose(res, res_b[0], rtol=1e-9, atol=1e-15)


def test_single_paths_reject_what_the_batch_paths_reject() -> None:
    with pytest.raises(InvalidConfigurationError, match="pretension"):
        actuator_displacements([0.2, 0.0], PARAMS, pretension_n=-1.0)
    with pytest.raises(InvalidConfigurationError, match="theta must be >= 0"):
        actuator_displacements([-0.2, 0.0], PARAMS)
    with pytest.raises(InvalidConfigurationError, match="finite"):
        holding_tensions([math.nan, 0.0], PARAMS)
    with pytest.raises(InvalidConfigurationError, match="finite"):
        configuration_from_tendons([0.0, math.inf, 0.0, 0.0], PARAMS)
