"""Cancellation-free curvature functions of the bending angle θ, shared by the scalar and the
vectorised model paths.

The constant-curvature model holds removable 0/0 terms at the straight pose θ = 0. Each
function here is evaluated in a form that keeps full precision for every θ ≥ 0: an exact
rewrite where one exists ((1 − cos θ)/θ = sin(θ/2)·sinc(θ/2)), and a Taylor series below a
threshold where the direct formula cancels. Every function takes a *namespace* ``ns``
(:data:`SCALAR` for Python floats via :mod:`math`, :data:`ARRAY` for numpy arrays) so the
formulas are written once. Division by θ never happens at θ = 0: the direct branch is
evaluated with a safe denominator and discarded below the threshold.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

# Below these angles the series is used. Series truncation error at the threshold is below
# 1e-17 relative; the direct formula's cancellation error above it is below 1e-13 relative.
SINC_SERIES_BELOW = 1e-3
DERIVATIVE_SERIES_BELOW = 0.05


class _ScalarNamespace:
    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)

    @staticmethod
    def where(cond: bool, a: float, b: float) -> float:
        return a if cond else b

    @staticmethod
    def small(x: float, bound: float) -> bool:
        return abs(x) < bound


class _ArrayNamespace:
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    where = staticmethod(np.where)

    @staticmethod
    def small(x: np.ndarray, bound: float) -> np.ndarray:
        return np.abs(x) < bound


SCALAR = _ScalarNamespace()
ARRAY = _ArrayNamespace()


def sinc(x: Any, ns: Any) -> Any:
    """sin(x)/x, equal to 1 at x = 0 (unnormalised sinc)."""
    small = ns.small(x, SINC_SERIES_BELOW)
    x2 = x * x
    series = 1.0 - x2 / 6.0 + x2 * x2 / 120.0
    safe = ns.where(small, 1.0, x)
    return ns.where(small, series, ns.sin(safe) / safe)


def one_minus_cos(theta: Any, ns: Any) -> Any:
    """1 − cos θ without cancellation: 2 sin²(θ/2)."""
    h = ns.sin(0.5 * theta)
    return 2.0 * h * h


def arc_x(theta: Any, ns: Any) -> Any:
    """a(θ) = (1 − cos θ)/θ = sin(θ/2)·sinc(θ/2): radial tip offset per unit length."""
    half = 0.5 * theta
    return ns.sin(half) * sinc(half, ns)


def arc_z(theta: Any, ns: Any) -> Any:
    """b(θ) = sin θ / θ: axial tip offset per unit length."""
    return sinc(theta, ns)


# Taylor coefficients in powers of θ²: a'(θ) = Σ A_PRIME[k] θ^(2k), b'(θ) = θ·Σ B_PRIME[k] θ^(2k).
A_PRIME = (0.5, -1.0 / 8.0, 1.0 / 144.0, -1.0 / 5760.0, 1.0 / 403200.0)
B_PRIME = (-1.0 / 3.0, 1.0 / 30.0, -1.0 / 840.0, 1.0 / 45360.0)


def _poly(coefficients: tuple[float, ...], x: Any) -> Any:
    """Σ c_k x^k by Horner's rule."""
    acc = coefficients[-1]
    for c in reversed(coefficients[:-1]):
        acc = c + x * acc
    return acc


def arc_x_prime(theta: Any, ns: Any) -> Any:
    """a'(θ) = (θ sin θ + cos θ − 1)/θ² = ½ − θ²/8 + θ⁴/144 − θ⁶/5760 + θ⁸/403200 − …"""
    small = ns.small(theta, DERIVATIVE_SERIES_BELOW)
    series = _poly(A_PRIME, theta * theta)
    t = ns.where(small, 1.0, theta)
    direct = (t * ns.sin(t) - one_minus_cos(t, ns)) / (t * t)
    return ns.where(small, series, direct)


def arc_z_prime(theta: Any, ns: Any) -> Any:
    """b'(θ) = (θ cos θ − sin θ)/θ² = −θ/3 + θ³/30 − θ⁵/840 + θ⁷/45360 − …"""
    small = ns.small(theta, DERIVATIVE_SERIES_BELOW)
    series = theta * _poly(B_PRIME, theta * theta)
    t = ns.where(small, 1.0, theta)
    direct = (t * ns.cos(t) - ns.sin(t)) / (t * t)
    return ns.where(small, series, direct)


def arc_x_over_theta(theta: Any, ns: Any) -> Any:
    """a(θ)/θ = (1 − cos θ)/θ² = ½·sinc²(θ/2)."""
    s = sinc(0.5 * theta, ns)
    return 0.5 * s * s


def scalar_terms(theta: float) -> tuple[float, float, float, float, float]:
    """``(1 − cos θ, a, b, a', b')`` for one float θ ≥ 0 in one pass: the same forms as the
    functions above, fused for the real-time path (one sin/cos of θ and of θ/2)."""
    half = 0.5 * theta
    sin_half = math.sin(half)
    sin_t = math.sin(theta)
    v = 2.0 * sin_half * sin_half
    if theta < SINC_SERIES_BELOW:
        t2 = theta * theta
        b = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
        h2 = half * half
        sinc_half = 1.0 - h2 / 6.0 + h2 * h2 / 120.0
    else:
        b = sin_t / theta
        sinc_half = sin_half / half
    if theta < DERIVATIVE_SERIES_BELOW:
        t2 = theta * theta
        a_prime = _poly(A_PRIME, t2)
        b_prime = theta * _poly(B_PRIME, t2)
    else:
        t2 = theta * theta
        a_prime = (theta * sin_t - v) / t2
        b_prime = (theta * math.cos(theta) - sin_t) / t2
    return v, sin_half * sinc_half, b, a_prime, b_prime
