"""The whole single-segment model at one configuration in one call (the real-time path).

:func:`evaluate` shares one input check and one set of trigonometric terms between the tip
transform, J_qψ, J_vψ and the passive K_ψ, so the estimator's and controller's per-sample cost
stays a few microseconds. Each array equals the corresponding public function's result.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from arm import _curvature as cv
from arm._arrays import split_psi
from arm.kinematics import (
    DEFAULT_PARAMS,
    _jq_entries,
    _jv_entries,
    _tendon_trig,
    _transform_entries,
    jacobian_q,
    jacobian_v,
    tip_transform,
)
from arm.params import ArmParams
from arm.stiffness import _passive_entries, configuration_stiffness


class ModelTerms(NamedTuple):
    """Model terms at one configuration (or a batch): ``T_base_tip`` (..., 4, 4) m,
    ``J_q`` (..., n, 2) m/rad, ``J_v`` (..., 3, 2) m/rad, ``K_psi`` (..., 2, 2) N·m/rad (τ = 0,
    every tendon taut: the paper's K_ψ with the tendon-term sign corrected)."""

    T_base_tip: np.ndarray
    J_q: np.ndarray
    J_v: np.ndarray
    K_psi: np.ndarray


def evaluate(psi: Any, params: ArmParams = DEFAULT_PARAMS) -> ModelTerms:
    """``ModelTerms`` at ``psi`` (one pair, or ``(..., 2)`` vectorised)."""
    theta, delta, scalar = split_psi(psi)
    if not scalar:
        return ModelTerms(
            tip_transform(psi, params),
            jacobian_q(psi, params),
            jacobian_v(psi, params),
            configuration_stiffness(psi, params),
        )
    c, s = math.cos(delta), math.sin(delta)
    length = params.length_m
    v, a, b, a_prime, b_prime = cv.scalar_terms(theta)
    la = length * a
    cos_i, sin_i = _tendon_trig(delta, params)
    flat = np.array(
        [
            *_transform_entries(
                c, s, math.sin(theta), math.cos(theta), v, la, length * b,
            ),
            *_jv_entries(c, s, la, length * a_prime, length * b_prime),
            *_passive_entries(theta, cos_i, sin_i, params),
            *_jq_entries(theta, cos_i, sin_i, params.pitch_radius_m),
        ]
    )  # fmt: skip
    return ModelTerms(
        flat[:16].reshape(4, 4),
        flat[26:].reshape(params.n_tendons, 2),
        flat[16:22].reshape(3, 2),
        flat[22:26].reshape(2, 2),
    )
