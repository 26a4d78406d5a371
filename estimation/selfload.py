"""The arm's own mass in a moving base: the self-load every estimator removes (issue 12).

In the arm base frame, which rotates and accelerates with the airframe, every mass element
``dm`` carries the apparent force ``dm·f_b`` with the *specific load*

    f_b = R_world_baseᵀ·(g·e_z − a_world)        (m/s², base frame; NED world, z down)

where ``a_world`` is the base's linear acceleration without gravity. (The base's angular rate
and angular acceleration are neglected: at ω ≤ 1 rad/s and ω̇ ≤ 5 rad/s² over L = 0.22 m they add
≤ 1.3 m/s², against the g − a they are compared with; at hover they are ≈ 0.)

* ``tip_mass_kg`` m_t acts at the tip exactly like an external tip force ``m_t·f_b``.
* ``backbone_mass_kg`` m_b, spread evenly along the arc, produces the generalised force
  ``Q_b(w) = m_b·∫₀¹ σ²·J_v(σ·w)ᵀ dσ · f_b`` in the coordinates w = (u, v): the point at arc
  fraction σ of a constant-curvature arm is ``σ·L·h(σ·w)`` when the tip is ``L·h(w)``, so its
  Jacobian is ``σ²·J_v(σ·w)``. The integral is a 3-point Gauss–Legendre rule (exact for
  polynomials of degree 5 in σ); against a 24-point rule its relative error is ≤ 1.2e-4 for
  θ ≤ 90° (≤ 6e-6 N·m for 20 g, a tip-force equivalent < 1e-4 N;
  ``tests/estimation/test_self_load.py``). For small θ the backbone is a tip mass of
  m_b/3 for lateral loads.

The estimators subtract ``Q_self = J_v(w̄)ᵀ·m_t·f_b + Q_b(w̄)`` from the generalised force at the
measured configuration w̄ (for a tip-force output: the self-load's *seen* part, never a
component the tip rotation cannot observe), and the tare solves the loaded equilibrium, so a
tare at one attitude holds at every other one.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from arm import ArmParams
from estimation.force import cc_constants, jacobian_v_uv_scalar
from estimation.force_errors import InvalidSampleError
from estimation.rodshape import rod_jacobian_delta_uv_from

__all__ = [
    "GRAVITY_M_S2",
    "has_self_load",
    "loaded_configuration_uv",
    "self_load_generalized_uv",
    "self_load_lateral_mass_kg",
    "specific_load_base",
    "tip_specific_load_base",
]

GRAVITY_M_S2 = 9.80665
#: below this Newton step (rad) the rod's shape is no longer refreshed: the step that confirms
#: convergence reuses it (one rod correction of 4–5 saved); it moves the root by a fraction
#: (1/200–1/20) of the distance it was taken at
_RESHAPE_BELOW_RAD = 1e-8
_R35 = math.sqrt(0.6)
#: 3-point Gauss–Legendre on [0, 1]: (σ_k, weight_k·σ_k²)
_GL3 = tuple((0.5 * (1.0 + x), 0.5 * wk * (0.5 * (1.0 + x)) ** 2)
             for x, wk in ((-_R35, 5.0 / 9.0), (0.0, 8.0 / 9.0), (_R35, 5.0 / 9.0)))


def has_self_load(params: ArmParams) -> bool:
    return params.tip_mass_kg > 0.0 or params.backbone_mass_kg > 0.0


def self_load_lateral_mass_kg(params: ArmParams) -> float:
    """The tip-equivalent mass of the self-load for lateral loads (kg): m_t + m_b/3."""
    return params.tip_mass_kg + params.backbone_mass_kg / 3.0


def specific_load_base(R_world_base: ArrayLike,
                       accel_world_mps2: ArrayLike | None = None) -> tuple[float, float, float]:
    """``f_b = R_world_baseᵀ·(g·e_z − a_world)`` (m/s², base frame). ``None`` = a = 0."""
    R = np.asarray(R_world_base, dtype=float)
    if accel_world_mps2 is None:
        a0 = a1 = 0.0
        a2 = GRAVITY_M_S2
    else:
        a = np.asarray(accel_world_mps2, dtype=float)
        a0, a1, a2 = -float(a[0]), -float(a[1]), GRAVITY_M_S2 - float(a[2])
    # Rᵀ·x: column i of R dotted with x
    return (float(R[0, 0] * a0 + R[1, 0] * a1 + R[2, 0] * a2),
            float(R[0, 1] * a0 + R[1, 1] * a1 + R[2, 1] * a2),
            float(R[0, 2] * a0 + R[1, 2] * a1 + R[2, 2] * a2))


def tip_specific_load_base(R_world_base: ArrayLike, R_world_tip: ArrayLike,
                           specific_force_tip_mps2: ArrayLike) -> tuple[float, float, float]:
    """The tip mass's specific load in the base frame (m/s²) from the tip accelerometer:
    ``f_t = −R_world_baseᵀ·R_world_tip·s_tip``, where ``s_tip = a_tip − g·e_z`` is the
    specific force the accelerometer measures, in the tip frame. ``m_t·f_t = m_t·(g − a_tip)``
    is the tip mass's weight and inertial load, whatever moves the tip (the base, the arm's
    own top-speed moves, a base rotation). ``R_world_tip`` is the *measured* orientation
    (before the tare's bias correction): the accelerometer sits in the same sensor as the
    orientation, so a mounting error rotates both alike."""
    R = np.asarray(R_world_base, dtype=float).T @ np.asarray(R_world_tip, dtype=float)
    s = np.asarray(specific_force_tip_mps2, dtype=float)
    f = -(R @ s)
    return float(f[0]), float(f[1]), float(f[2])


def self_load_generalized_uv(u: float, v: float, f_base: tuple[float, float, float],
                             params: ArmParams,
                             f_tip: tuple[float, float, float] | None = None,
                             jac_tip: tuple[float, float, float, float, float] | None = None
                             ) -> tuple[float, float]:
    """Generalised force (N·m/rad, w = (u, v)) the arm's own mass applies at configuration
    (u, v) under the specific load ``f_base`` (m/s², base frame); same sign convention as
    ``J_vᵀ·F`` for an external tip force F. Regular at θ = 0.

    ``f_tip`` (m/s², base frame): the tip mass's own specific load when it differs from the
    base's, ``g − a_tip`` with the tip's total acceleration (the base's and the arm's own
    motion; :func:`tip_specific_load_base`); None = ``f_base`` (the tip moves with the base).
    The backbone always takes ``f_base``. ``jac_tip``: the tip Jacobian the tip mass acts
    through (CC plus :func:`estimation.rodshape.rod_jacobian_delta_uv` of the total tip force);
    None = the CC one."""
    mt = params.tip_mass_kg
    mb = params.backbone_mass_kg
    L = params.length_m
    f0, f1, f2 = f_base
    q0 = q1 = 0.0
    if mt > 0.0:
        t0, t1, t2 = f_base if f_tip is None else f_tip
        j00, j01, j11, j20, j21 = (jacobian_v_uv_scalar(u, v, L) if jac_tip is None
                                   else jac_tip)
        q0 = mt * (j00 * t0 + j01 * t1 + j20 * t2)
        q1 = mt * (j01 * t0 + j11 * t1 + j21 * t2)
    if mb > 0.0:
        for s, wk in _GL3:
            j00, j01, j11, j20, j21 = jacobian_v_uv_scalar(s * u, s * v, L)
            c = mb * wk
            q0 += c * (j00 * f0 + j01 * f1 + j20 * f2)
            q1 += c * (j01 * f0 + j11 * f1 + j21 * f2)
    return q0, q1


def loaded_configuration_uv(q_actuator_m: ArrayLike, params: ArmParams,
                            f_base: tuple[float, float, float],
                            w0: tuple[float, float] | None = None,
                            tip_force_base_n: ArrayLike | None = None,
                            f_tip: tuple[float, float, float] | None = None
                            ) -> tuple[float, float]:
    """The configuration (u, v) the arm takes with its tendons held at ``q_actuator_m`` (m)
    under its own self-load (``f_base``, m/s²) and an optional external tip force (N, base):
    the root of ``k_b·w − r·Σ a_i·k·max(0, q_a,i − r·a_iᵀw) − Q_self(w) − J_v(w)ᵀF = 0``
    (pull-only CC statics, the tip force ``F + m_t·f_tip`` acting through the rod's shape
    and twist: :func:`estimation.rodshape.rod_jacobian_delta_uv`), by Newton's method from
    ``w0`` (default: the unloaded one). ``f_tip``: the tip mass's own specific load (see
    :func:`self_load_generalized_uv`)."""
    from estimation.force import unloaded_configuration_uv

    cst = cc_constants(params)
    q = [float(x) for x in np.asarray(q_actuator_m, dtype=float).ravel()]
    if len(q) != cst.n_tendons:
        raise InvalidSampleError(f"q_actuator_m must have {cst.n_tendons} entries, got {len(q)}")
    F = (0.0, 0.0, 0.0) if tip_force_base_n is None else tuple(
        float(x) for x in np.asarray(tip_force_base_n, dtype=float))
    r = cst.pitch_radius_m
    k = cst.tendon_n_per_m
    kb = cst.bending_nm_per_rad
    ca, sa = cst.cos_alpha, cst.sin_alpha
    L = cst.length_m

    t = f_base if f_tip is None else f_tip
    mt = params.tip_mass_kg
    G = (F[0] + mt * t[0], F[1] + mt * t[1], F[2] + mt * t[2])
    dj = (0.0, 0.0, 0.0, 0.0, 0.0)

    def resid(u: float, v: float) -> tuple[float, float]:
        s0 = s1 = 0.0
        for qi, c, s in zip(q, ca, sa, strict=True):
            st = qi - r * (c * u + s * v)
            if st > 0.0:
                s0 += k * st * c
                s1 += k * st * s
        j = jacobian_v_uv_scalar(u, v, L)
        j00, j01, j11, j20, j21 = (j[0] + dj[0], j[1] + dj[1], j[2] + dj[2], j[3] + dj[3],
                                   j[4] + dj[4])
        qs0, qs1 = self_load_generalized_uv(u, v, f_base, params, f_tip,
                                            (j00, j01, j11, j20, j21))
        return (kb * u - r * s0 - qs0 - (j00 * F[0] + j01 * F[1] + j20 * F[2]),
                kb * v - r * s1 - qs1 - (j01 * F[0] + j11 * F[1] + j21 * F[2]))

    u, v = unloaded_configuration_uv(q, params) if w0 is None else w0
    h = 1e-7
    bend = None
    step = math.inf
    for _ in range(50):
        # the rod's shape under G at this iterate, frozen for the step (exact at the root);
        # its fixed point starts from the last iterate's shape, a few steps from this one's;
        # kept once the steps are below _RESHAPE_BELOW_RAD (it is most of a step's cost)
        if step >= _RESHAPE_BELOW_RAD:
            dj, bend = rod_jacobian_delta_uv_from(u, v, G, q, params, bend)
        g0, g1 = resid(u, v)
        a0, a1 = resid(u + h, v)
        b0, b1 = resid(u - h, v)
        c0, c1 = resid(u, v + h)
        d0, d1 = resid(u, v - h)
        m00, m10 = (a0 - b0) / (2 * h), (a1 - b1) / (2 * h)
        m01, m11 = (c0 - d0) / (2 * h), (c1 - d1) / (2 * h)
        det = m00 * m11 - m01 * m10
        if det == 0.0 or not math.isfinite(det):
            break
        du = (m11 * g0 - m01 * g1) / det
        dv = (m00 * g1 - m10 * g0) / det
        u -= du
        v -= dv
        step = abs(du) + abs(dv)
        if step < 1e-10:
            break
    return u, v
