import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimation.force import tip_rotation_uv
from estimation.force_errors import InvalidSampleError
from estimation.projection import (
    configuration_from_orientation,
    configuration_from_orientation_scalar,
    psi_from_uv,
    uv_from_orientation,
    uv_from_orientation_scalar,
    uv_from_psi,
)


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


@settings(max_examples=60, deadline=None)
@given(st.floats(1e-6, 3.0), st.floats(-3.1, 3.1))
def test_projection_inverts_the_cc_tip_rotation(theta, delta):
    R = rot_z(delta) @ rot_y(theta) @ rot_z(-delta)
    psi = configuration_from_orientation(R)
    assert psi[0] == pytest.approx(theta, abs=1e-12)
    assert psi[1] == pytest.approx(delta, abs=1e-9)
    assert configuration_from_orientation_scalar(R) == pytest.approx(tuple(psi), abs=1e-15)


def test_theta_keeps_full_precision_near_straight_where_acos_does_not():
    R = rot_y(1e-9)
    assert configuration_from_orientation(R)[0] == pytest.approx(1e-9, rel=1e-9)
    assert math.acos(R[2, 2]) == 0.0  # the paper's acos form loses it entirely


def test_uv_is_regular_through_the_straight_pose():
    w = uv_from_orientation(np.eye(3))
    assert np.all(w == 0.0)
    w_small = np.array([3e-10, -4e-10])
    assert uv_from_orientation(tip_rotation_uv(w_small)) == pytest.approx(w_small, rel=1e-6)
    assert uv_from_orientation_scalar(tip_rotation_uv(w_small)) == pytest.approx(w_small,
                                                                                 rel=1e-6)


def test_projection_broadcasts_over_batches():
    rng = np.random.default_rng(3)
    w = rng.normal(scale=0.5, size=(4, 5, 2))
    R = tip_rotation_uv(w)
    assert uv_from_orientation(R) == pytest.approx(w, abs=1e-12)
    assert configuration_from_orientation(R) == pytest.approx(psi_from_uv(w), abs=1e-12)
    assert uv_from_psi(psi_from_uv(w)) == pytest.approx(w, abs=1e-12)


@pytest.mark.parametrize("bad", [np.eye(2), np.full((3, 3), np.nan)])
def test_bad_orientation_raises_a_specific_error(bad):
    with pytest.raises(InvalidSampleError):
        configuration_from_orientation(bad)
