"""The backbone's shape under a tip force, in the bending plane: the correction of the
constant-curvature (CC) generalised force that makes the tip-angle statics exact for a planar
Kirchhoff rod (issue 12: the tip mass's weight, the tip inertia and a contact act together).

For an inextensible planar rod (bending stiffness EI, tip angle θ measured, tendons routed
parallel to the backbone) the tendons add a constant moment to every cross-section, and the tip
force G adds the moment ``μ(σ) = L·∫_σ^1 (cos φ·G_r − sin φ·G_z) dσ'`` at arc fraction σ
(``G_r``, ``G_z``: G along the bending plane's radial axis ``e_r = (cos δ, sin δ, 0)`` and the
base axis ``e_z``; φ(σ) the tangent angle). Integrating ``φ' = m/EI`` twice gives, exactly,

    EI/L·θ − m_tendons = ∫_0^1 μ dσ = J_θ(φ)·G,   J_θ(φ) = L·∫_0^1 σ (cos φ e_r − sin φ e_z) dσ

which is the CC statics' θ-row ``J_vθᵀ G`` when φ = θσ (the CC arc) and the rod's when φ is
the rod's shape. That shape, for the measured θ, is the fixed point of

    φ(σ) = θσ + (L/EI)·[∫_0^σ μ − σ ∫_0^1 μ]

(the tendon moment cancels: only the tip force bends the rod away from the arc). A 0.39 N
weight plus a 0.98 N contact at θ = 45° bends it ≈ 20° away from the arc at mid-length; the CC
row then errs by 0.46° of tip angle, ≈ 0.08 N, and the tare, which absorbs the weight's CC error
at level, carries a different error to every other attitude and load.

:func:`shape_jacobian_delta_uv` returns the change ``ΔJ`` of the (3×2, ``w = (u, v)``) tip
Jacobian this shape makes: ``ΔJ = ΔJ_θ ⊗ e_r`` (only the θ-column changes: the rod is solved in
the plane, so the force across it keeps the CC column; see MODEL.md and the out-of-plane study
for what the CC model lacks there). The effective ``J = J_v(w) + ΔJ`` is used as ``J_vᵀ`` is,
for the external force and the tip mass alike. Regular at θ = 0 (the plane is then that of the
lateral part of G, where it bends). Beyond ≈ 3 N of tip force the plain fixed point may not
converge; the correction is then 0 (the CC arc's Jacobian). Quadrature: the trapezoid rule on
``_N`` intervals, the arc's own terms taken with the same rule, so the correction is exactly 0
for G = 0.

**Across the plane** (:func:`twist_jacobian_delta_uv`): the CC arm can turn its tip sideways
only by changing δ, which the tendons resist; a rod also twists (torsion GJ = E·I/(1 + ν), plus
the tendons' helix stiffness Σ T_i r²), so a bent rod gives way more to a force across its
plane. Linearised about the arc (curvature κ = θ/L, body rotation perturbation ε = (ε_x, ε_z),
``ε' = δu − u₀×ε``, the moment of the tip force F_t across the plane
``m_x = −F_t ρ sin φ``, ``m_z = F_t ρ (1 − cos φ)`` at φ = κ·(L − s), ρ = 1/κ, the tendons
across the plane resisting ∫δu_x ds with ``K_t = k Σ_taut r² sin²(α_i − δ)``), the tip's
sideways rotation per unit F_t is, with a = (1 − cos θ)/θ², b = sin θ/θ,

    X = −(L² a / EI) / (1 + K_t L / EI),
    ε_x(L) = −L² b² / (2 EI) − K_t X L b / EI − (L² / GJ')·(a − b²/2),
    Δw_t = −ε_x(L) / b,

against the CC model's ``L·a / (E I/L + K_t)``. Their ratio ρ_t (1 at θ = 0; 2.19 at θ = 45°
with a 5 N pretension) scales the CC Jacobian's across-plane column ``L·a·e_t``. Checked
against the 3-D rod twin in ``tests/estimation/test_rod_shape.py``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from arm import ArmParams
from estimation.force import cc_constants

__all__ = ["rod_jacobian_delta_uv", "rod_jacobian_delta_uv_from", "shape_jacobian_delta_uv",
           "twist_jacobian_delta_uv"]

_N = 16
_SIGMA = np.linspace(0.0, 1.0, _N + 1)
_ITER_MAX = 30
_TOL_RAD = 1e-9


def _shape_operator(n: int) -> NDArray[np.float64]:
    """``A`` with ``∫_0^σ μ − σ ∫_0^1 μ = A·f`` on the grid (μ(σ) = ∫_σ^1 f), both integrals
    by the trapezoid rule on ``n`` intervals: the fixed point's linear part, once."""
    ds = 1.0 / n
    tail = np.zeros((n + 1, n + 1))  # μ = tail·f: trapezoids from the tip down to σ_i
    for i in range(n - 1, -1, -1):
        tail[i] = tail[i + 1]
        tail[i, i] += 0.5 * ds
        tail[i, i + 1] += 0.5 * ds
    head = np.zeros((n + 1, n + 1))  # ∫_0^σ μ = head·μ
    for i in range(1, n + 1):
        head[i] = head[i - 1]
        head[i, i - 1] += 0.5 * ds
        head[i, i] += 0.5 * ds
    integral = head @ tail
    return integral - np.outer(np.linspace(0.0, 1.0, n + 1), integral[n])


_A = _shape_operator(_N)
#: trapezoid weights of L·∫σ(·)dσ for ΔJ_θ (per unit L)
_W_SIGMA = np.where((np.arange(_N + 1) == 0) | (np.arange(_N + 1) == _N), 0.5, 1.0) \
    * (1.0 / _N) * _SIGMA


def shape_jacobian_delta_uv(u: float, v: float, G: tuple[float, float, float],
                            length_m: float, ei_nm2: float
                            ) -> tuple[float, float, float, float, float]:
    """``ΔJ`` (m/rad) of the tip Jacobian ∂p/∂w from the rod's shape under the total tip force
    ``G`` (N, base frame) at the measured configuration ``w = (u, v)``, in the form of
    :func:`estimation.force.jacobian_v_uv_scalar`: ``(ΔJ00, ΔJ01, ΔJ11, ΔJ20, ΔJ21)``
    (ΔJ10 = ΔJ01: ``ΔJ_θ ⊗ e_r`` is symmetric in its x-y block). ``ei_nm2``: the backbone's
    E·I (N·m²)."""
    return _shape_jacobian(u, v, G, length_m, ei_nm2, None)[0]


def _shape_jacobian(u: float, v: float, G: tuple[float, float, float], length_m: float,
                    ei_nm2: float, bend0: NDArray[np.float64] | None
                    ) -> tuple[tuple[float, float, float, float, float],
                               NDArray[np.float64] | None]:
    """:func:`shape_jacobian_delta_uv` and the shape's bend ``φ − θσ`` (rad, on the grid),
    the fixed point started from ``bend0`` (a nearby solve's bend; None = the arc itself).
    The same fixed point to the same tolerance, in fewer steps from a nearby start."""
    theta = math.hypot(u, v)
    if theta > 1e-9:
        cr, sr = u / theta, v / theta
    else:
        h = math.hypot(G[0], G[1])
        cr, sr = (G[0] / h, G[1] / h) if h > 0.0 else (1.0, 0.0)
    g_r = G[0] * cr + G[1] * sr
    g_z = G[2]
    if g_r == 0.0 and g_z == 0.0:
        return (0.0, 0.0, 0.0, 0.0, 0.0), None
    L = length_m
    # μ = L·(…), φ correction = (L/EI)·∫μ: L²/EI per unit G, folded into the operator
    a_op = (L * L / ei_nm2) * _A
    arc = theta * _SIGMA
    phi = arc if bend0 is None else arc + bend0
    for _ in range(_ITER_MAX):
        # φ = arc + (L²/EI)·A·(cos φ g_r − sin φ g_z)
        new = arc + a_op @ (np.cos(phi) * g_r - np.sin(phi) * g_z)
        change = float(np.max(np.abs(new - phi)))
        phi = new
        if change < _TOL_RAD:
            break
    else:
        # Beyond ≈ 3 N of tip force (the arm's loads are ≤ 1.5 N; the force limit stops it
        # earlier) the plain fixed point can oscillate: then the CC arc's Jacobian is kept.
        return (0.0, 0.0, 0.0, 0.0, 0.0), None
    # ΔJ_θ = L·∫σ[(cos φ − cos θσ) e_r − (sin φ − sin θσ) e_z] dσ (same trapezoid rule)
    dr = L * float(_W_SIGMA @ (np.cos(phi) - np.cos(arc)))
    dz = -L * float(_W_SIGMA @ (np.sin(phi) - np.sin(arc)))
    return (dr * cr * cr, dr * cr * sr, dr * sr * sr, dz * cr, dz * sr), phi - arc


def twist_jacobian_delta_uv(u: float, v: float, tensions_n: list[float],
                            params: ArmParams) -> tuple[float, float, float, float, float]:
    """``ΔJ`` (m/rad, the 5-tuple of :func:`estimation.force.jacobian_v_uv_scalar`) that turns
    the CC Jacobian's across-plane column into the twisting rod's (see the module docstring),
    at configuration (u, v) with the model's tendon tensions ``tensions_n`` (N; 0 = slack).
    Exactly 0 at θ = 0."""
    theta = math.hypot(u, v)
    if theta < 1e-6:
        return 0.0, 0.0, 0.0, 0.0, 0.0
    cst = cc_constants(params)
    L = cst.length_m
    r = cst.pitch_radius_m
    k = cst.tendon_n_per_m
    kb = cst.bending_nm_per_rad
    EI = kb * L
    cd, sd = u / theta, v / theta
    k_t = 0.0
    t_sum = 0.0
    for t_i, c, s in zip(tensions_n, cst.cos_alpha, cst.sin_alpha, strict=True):
        if t_i > 0.0:
            across = s * cd - c * sd  # sin(α_i − δ)
            k_t += k * r * r * across * across
            t_sum += t_i
    gj = EI / (1.0 + params.backbone_poisson_ratio) + t_sum * r * r
    h = math.sin(0.5 * theta)
    a = 2.0 * h * h / (theta * theta)
    b = math.sin(theta) / theta
    x = -(L * L * a / EI) / (1.0 + k_t * L / EI)
    eps_x = -L * L * b * b / (2.0 * EI) - k_t * x * L * b / EI - (L * L / gj) * (a - 0.5 * b * b)
    rho_t = (-eps_x / b) / (L * a / (kb + k_t))
    # (ρ_t − 1)·L·a·e_t ⊗ e_t, e_t = (−sin δ, cos δ, 0)
    c_t = (rho_t - 1.0) * L * a
    return c_t * sd * sd, -c_t * sd * cd, c_t * cd * cd, 0.0, 0.0


def rod_jacobian_delta_uv(u: float, v: float, G: tuple[float, float, float],
                          q_actuator_m: list[float], params: ArmParams
                          ) -> tuple[float, float, float, float, float]:
    """The rod's correction of the CC tip Jacobian at (u, v) (m/rad, the 5-tuple of
    :func:`estimation.force.jacobian_v_uv_scalar`): the shape under the total tip force ``G``
    (N, base; the contact plus the tip mass's load) in the bending plane, and the twist
    across it with the tendons held at ``q_actuator_m`` (m). ``J_v(w) + ΔJ`` is the Jacobian
    every estimator's statics, the tare and the plant's equilibrium use."""
    return rod_jacobian_delta_uv_from(u, v, G, q_actuator_m, params, None)[0]


def rod_jacobian_delta_uv_from(u: float, v: float, G: tuple[float, float, float],
                               q_actuator_m: list[float], params: ArmParams,
                               bend0: NDArray[np.float64] | None
                               ) -> tuple[tuple[float, float, float, float, float],
                                          NDArray[np.float64] | None]:
    """:func:`rod_jacobian_delta_uv` with the shape's fixed point started from ``bend0``, the
    bend this returns second (of a nearby configuration and force; None = from the arc): for
    an iterative solve that asks for the correction at one iterate after another."""
    cst = cc_constants(params)
    L = cst.length_m
    d1, bend = _shape_jacobian(u, v, G, L, cst.bending_nm_per_rad * L, bend0)
    r = cst.pitch_radius_m
    k = cst.tendon_n_per_m
    tens = [k * max(0.0, q - r * (c * u + s * v))
            for q, c, s in zip(q_actuator_m, cst.cos_alpha, cst.sin_alpha, strict=True)]
    d2 = twist_jacobian_delta_uv(u, v, tens, params)
    return (d1[0] + d2[0], d1[1] + d2[1], d1[2] + d2[2], d1[3] + d2[3], d1[4] + d2[4]), bend
