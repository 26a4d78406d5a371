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
lateral part of G, where it bends). Quadrature: the trapezoid rule on ``_N`` intervals, the arc's
own terms taken with the same rule, so the correction is exactly 0 for G = 0.
"""

from __future__ import annotations

import math

__all__ = ["shape_jacobian_delta_uv"]

_N = 24
_SIGMA = tuple(i / _N for i in range(_N + 1))
_ITER_MAX = 30
_TOL_RAD = 1e-12


def shape_jacobian_delta_uv(u: float, v: float, G: tuple[float, float, float],
                            length_m: float, ei_nm2: float
                            ) -> tuple[float, float, float, float, float]:
    """``ΔJ`` (m/rad) of the tip Jacobian ∂p/∂w from the rod's shape under the total tip force
    ``G`` (N, base frame) at the measured configuration ``w = (u, v)``, in the form of
    :func:`estimation.force.jacobian_v_uv_scalar`: ``(ΔJ00, ΔJ01, ΔJ11, ΔJ20, ΔJ21)``
    (ΔJ10 = ΔJ01: ``ΔJ_θ ⊗ e_r`` is symmetric in its x-y block). ``ei_nm2``: the backbone's
    E·I (N·m²)."""
    theta = math.hypot(u, v)
    if theta > 1e-9:
        cr, sr = u / theta, v / theta
    else:
        h = math.hypot(G[0], G[1])
        cr, sr = (G[0] / h, G[1] / h) if h > 0.0 else (1.0, 0.0)
    g_r = G[0] * cr + G[1] * sr
    g_z = G[2]
    if g_r == 0.0 and g_z == 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0
    L = length_m
    n = _N
    ds = 1.0 / n
    c_sh = L * L / ei_nm2  # μ = L·(…), φ correction = (L/EI)·∫μ: L²/EI per unit G
    arc = [theta * s for s in _SIGMA]
    phi = list(arc)
    for _ in range(_ITER_MAX):
        # m(σ) = ∫_σ^1 (cos φ g_r − sin φ g_z) dσ' (per unit L), trapezoid from the tip
        f = [math.cos(p) * g_r - math.sin(p) * g_z for p in phi]
        mu = [0.0] * (n + 1)
        for i in range(n - 1, -1, -1):
            mu[i] = mu[i + 1] + 0.5 * ds * (f[i] + f[i + 1])
        im = [0.0] * (n + 1)
        for i in range(1, n + 1):
            im[i] = im[i - 1] + 0.5 * ds * (mu[i - 1] + mu[i])
        tot = im[n]
        new = [a + c_sh * (im[i] - _SIGMA[i] * tot) for i, a in enumerate(arc)]
        change = max(abs(a - b) for a, b in zip(new, phi, strict=True))
        phi = new
        if change < _TOL_RAD:
            break
    # ΔJ_θ = L·∫σ[(cos φ − cos θσ) e_r − (sin φ − sin θσ) e_z] dσ (same trapezoid rule)
    dr = dz = 0.0
    for i, (p, a) in enumerate(zip(phi, arc, strict=True)):
        wgt = (0.5 if i in (0, n) else 1.0) * ds * _SIGMA[i]
        dr += wgt * (math.cos(p) - math.cos(a))
        dz -= wgt * (math.sin(p) - math.sin(a))
    dr *= L
    dz *= L
    return dr * cr * cr, dr * cr * sr, dr * sr * sr, dz * cr, dz * sr
