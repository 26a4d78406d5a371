"""The compliant-APPROACH admittance law (payload_app.compliance)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arm.controller import psi_to_w, w_to_psi
from payload_app.compliance import MAX_GAIN, ApproachCompliance


def psi_to_uv(theta: float, delta: float) -> tuple[float, float]:
    u, v = psi_to_w([theta, delta]).tolist()
    return u, v


def settle(law: ApproachCompliance, w_a: tuple[float, float], contact: tuple[float, float],
           s: float, ticks: int = 400) -> tuple[tuple[float, float], tuple[float, float]]:
    """Iterate against a linear contact: past ``contact`` (along its direction from the origin
    of w) the deflection is ``e = −s·(w_ref − contact)`` along that direction; returns the
    settled reference and deflection."""
    n = math.hypot(*contact)
    d = (contact[0] / n, contact[1] / n)
    w = w_a
    e = (0.0, 0.0)
    for _ in range(ticks):
        pen = (w[0] - contact[0]) * d[0] + (w[1] - contact[1]) * d[1]
        e = (-s * pen * d[0], -s * pen * d[1]) if pen > 0 else (0.0, 0.0)
        w = law.step(w_a, w, (w[0] + e[0], w[1] + e[1]))
    return w, e


def test_the_arm_yields_to_the_load_and_the_contact_force_drops_by_1_over_1_plus_gain_s() -> None:
    w_a = psi_to_uv(math.radians(30), 0.0)
    contact = (w_a[0] - 0.05, 0.0)  # the bar is 0.05 rad "inside" the approach pose
    s = 0.55  # bar 60 N/m against the arm's ~50 N/m
    _w0, e0 = settle(ApproachCompliance(gain=0.0), w_a, contact, s)
    w1, e1 = settle(ApproachCompliance(gain=1.0), w_a, contact, s)
    assert e0[0] == pytest.approx(-s * 0.05)
    assert e1[0] == pytest.approx(e0[0] / (1 + s), rel=1e-6)  # the load falls with the deflection
    assert w1[0] < w_a[0] and w1[1] == pytest.approx(0.0)  # yielded away from the bar
    # the tip (reference + deflection) moved (1 + gain) times the deflection
    assert (w1[0] + e1[0]) - w_a[0] == pytest.approx(2.0 * e1[0], rel=1e-6)


def test_the_yield_is_capped_and_without_load_the_reference_stays() -> None:
    law = ApproachCompliance(gain=2.0, max_yield_rad=math.radians(3.0))
    w_a = psi_to_uv(math.radians(30), math.radians(40))
    w, _e = settle(law, w_a, (w_a[0] * 0.5, w_a[1] * 0.5), s=0.9)
    assert math.hypot(w[0] - w_a[0], w[1] - w_a[1]) == pytest.approx(math.radians(3.0), rel=1e-3)
    assert law.step(w_a, w_a, w_a) == pytest.approx(w_a)
    assert law.step(w_a, w_a, (math.nan, 0.0)) == w_a


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, MAX_GAIN), st.floats(0.0, 0.999), st.floats(-math.pi, math.pi))
def test_any_contact_stiffness_settles(gain: float, s: float, delta: float) -> None:
    law = ApproachCompliance(gain=gain, max_yield_rad=1.0)
    w_a = psi_to_uv(0.6, delta)
    contact = psi_to_uv(0.5, delta)
    w, e = settle(law, w_a, contact, s, ticks=600)
    nxt = law.step(w_a, w, (w[0] + e[0], w[1] + e[1]))
    assert math.hypot(nxt[0] - w[0], nxt[1] - w[1]) < 1e-9


def test_bad_settings_are_refused_with_the_reason() -> None:
    with pytest.raises(ValueError, match="gain"):
        ApproachCompliance(gain=math.nan)
    with pytest.raises(ValueError, match="gain"):
        ApproachCompliance(gain=MAX_GAIN + 1)
    with pytest.raises(ValueError, match="max yield"):
        ApproachCompliance(max_yield_rad=-1.0)
    with pytest.raises(ValueError, match="relax"):
        ApproachCompliance(gain=5.0, relax=0.9)
    assert not ApproachCompliance(gain=0.0).active


def test_the_straight_pose_keeps_the_previous_bending_plane() -> None:
    assert w_to_psi((0.0, 0.0), delta_if_straight=1.2).tolist() == [0.0, 1.2]
    th, de = w_to_psi(psi_to_uv(0.7, -2.0)).tolist()
    assert (th, de) == pytest.approx((0.7, -2.0))
