"""Test helper: deformations of the estimators' model (pull-only CC statics, the tip force
acting through the rod's shape and twist, :mod:`estimation.rodshape`), solved exactly, to feed
estimators."""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import root

from arm import ArmParams
from estimation.force import (
    generalized_force_uv,
    holding_tensions_uv,
    jacobian_v_uv,
    tendon_displacements_uv,
    tendon_tensions_uv,
)
from estimation.rodshape import rod_jacobian_delta_uv


def actuator_commands(psi_ref, params: ArmParams, pretension_n: float) -> np.ndarray:
    w = np.array([psi_ref[0] * math.cos(psi_ref[1]), psi_ref[0] * math.sin(psi_ref[1])])
    tau = holding_tensions_uv(w, params, pretension_n)
    return tendon_displacements_uv(w, params) + tau / params.tendon_stiffness_n_per_m


def cc_equilibrium(psi_ref, F, params: ArmParams, pretension_n: float = 5.0):
    """(w, tensions, q_a) of the model's arm held at psi_ref's actuator commands under tip
    force F."""
    q_a = actuator_commands(psi_ref, params, pretension_n)
    w0 = np.array([psi_ref[0] * math.cos(psi_ref[1]), psi_ref[0] * math.sin(psi_ref[1])])

    def res(w):
        tau = tendon_tensions_uv(w, q_a, params)
        dj = rod_jacobian_delta_uv(float(w[0]), float(w[1]), tuple(F), list(q_a), params)
        J = jacobian_v_uv(w, params) + np.array([[dj[0], dj[1]], [dj[1], dj[2]],
                                                 [dj[3], dj[4]]])
        return generalized_force_uv(w, tau, params) - J.T @ F

    sol = root(res, w0, method="lm", tol=1e-15)
    w = sol.x
    assert np.abs(res(w)).max() < 1e-10
    return w, tendon_tensions_uv(w, q_a, params), q_a
