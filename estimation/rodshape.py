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
with a 5 N pretension) scales the CC Jacobian's across-plane column ``L·a·e_t``.

That closed form holds with no other tip force. Under an in-plane one (the tip mass's weight
along a hanging arm; a contact) the rod is no longer the arc, and the force's moment arm
changes as the rod turns away: a 40 g weight hanging along the arm makes it 4–7 % stiffer
across its plane (a compression softer), which the closed form missed, a phantom of ≈ 7 % of
every lateral self-load (issue 12: 0.009–0.016 N under a roll of 20° or a lateral 3 m/s²).
So under load (:func:`_lateral_compliance`) the rod is linearised about its loaded planar
shape, the in-plane force's terms included, and the column is the one whose model statics
give that rod's sideways response (:func:`_twist_column_loaded`); against the 3-D twin the
model's sideways response is then within 0.3 % (it was within 7.5 %). Checked against the
3-D rod twin in ``tests/estimation/test_rod_shape.py``.

What the column cannot carry: a force across the plane also changes the bend θ in second
order (the rod twists and bends more: +8e-4 rad for 0.134 N across at θ = 45°, where the CC
statics give −1e-4 rad); that is the phantom's larger part that remains (≤ 0.011 N, noise-free).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from arm import ArmParams
from estimation.force import cc_constants, jacobian_v_uv_scalar

__all__ = ["rod_jacobian_delta_uv", "rod_jacobian_delta_uv_from", "shape_jacobian_delta_uv",
           "twist_jacobian_delta_uv"]

_N = 16
_SIGMA = np.linspace(0.0, 1.0, _N + 1)
_ITER_MAX = 30
_TOL_RAD = 1e-9
#: below this bend the across-plane column is taken at it, along the plane of :func:`_plane`
_THETA_MIN = 1e-6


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


def _plane(u: float, v: float, G: tuple[float, float, float]) -> tuple[float, float, float]:
    """(θ, cos δ, sin δ) of the bending plane; at θ = 0 the plane of G's lateral part (where
    the rod bends), else x."""
    theta = math.hypot(u, v)
    if theta > 1e-9:
        return theta, u / theta, v / theta
    h = math.hypot(G[0], G[1])
    return (theta, G[0] / h, G[1] / h) if h > 0.0 else (theta, 1.0, 0.0)


def _shape_jacobian(u: float, v: float, G: tuple[float, float, float], length_m: float,
                    ei_nm2: float, bend0: NDArray[np.float64] | None
                    ) -> tuple[tuple[float, float, float, float, float],
                               NDArray[np.float64] | None]:
    """:func:`shape_jacobian_delta_uv` and the shape's bend ``φ − θσ`` (rad, on the grid),
    the fixed point started from ``bend0`` (a nearby solve's bend; None = the arc itself).
    The same fixed point to the same tolerance, in fewer steps from a nearby start."""
    theta, cr, sr = _plane(u, v, G)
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
    the CC Jacobian's across-plane column into the twisting rod's with no other tip force
    (the closed form of the module docstring, about the CC arc), at configuration (u, v) with
    the model's tendon tensions ``tensions_n`` (N; 0 = slack). Exactly 0 at θ = 0."""
    theta = math.hypot(u, v)
    if theta < 1e-6:
        return 0.0, 0.0, 0.0, 0.0, 0.0
    cd, sd = u / theta, v / theta
    c_t = _twist_column_arc(theta, cd, sd, tensions_n, params)
    return c_t * sd * sd, -c_t * sd * cd, c_t * cd * cd, 0.0, 0.0


def _across_stiffness(cd: float, sd: float, tensions_n: list[float], params: ArmParams
                      ) -> tuple[float, float]:
    """(K_t, Σ T_i) of the taut tendons: their stiffness against a tip rotation across the
    plane of δ, ``k Σ_taut r² sin²(α_i − δ)`` (N·m/rad), and their total tension (N)."""
    cst = cc_constants(params)
    r = cst.pitch_radius_m
    k_t = 0.0
    t_sum = 0.0
    for t_i, c, s in zip(tensions_n, cst.cos_alpha, cst.sin_alpha, strict=True):
        if t_i > 0.0:
            across = s * cd - c * sd  # sin(α_i − δ)
            k_t += cst.tendon_n_per_m * r * r * across * across
            t_sum += t_i
    return k_t, t_sum


def _torsion_nm2(params: ArmParams, t_sum: float) -> float:
    """GJ' = E·I/(1 + ν) + Σ T_i r² (N·m²): the backbone's torsion and the tendons' helices."""
    cst = cc_constants(params)
    return (cst.bending_nm_per_rad * cst.length_m / (1.0 + params.backbone_poisson_ratio)
            + t_sum * cst.pitch_radius_m ** 2)


def _twist_column_arc(theta: float, cd: float, sd: float, tensions_n: list[float],
                      params: ArmParams) -> float:
    """c_t = (ρ_t − 1)·L·a of the closed form (module docstring), θ > 0."""
    cst = cc_constants(params)
    L = cst.length_m
    kb = cst.bending_nm_per_rad
    EI = kb * L
    k_t, t_sum = _across_stiffness(cd, sd, tensions_n, params)
    gj = _torsion_nm2(params, t_sum)
    h = math.sin(0.5 * theta)
    a = 2.0 * h * h / (theta * theta)
    b = math.sin(theta) / theta
    x = -(L * L * a / EI) / (1.0 + k_t * L / EI)
    eps_x = -L * L * b * b / (2.0 * EI) - k_t * x * L * b / EI - (L * L / gj) * (a - 0.5 * b * b)
    rho_t = (-eps_x / b) / (L * a / (kb + k_t))
    return (rho_t - 1.0) * L * a


#: per unit σ: μ = L·_TAIL·f is ∫_σ^1 f dσ' on the grid (trapezoids from the tip down)
_TAIL = np.zeros((_N + 1, _N + 1))
for _i in range(_N - 1, -1, -1):
    _TAIL[_i] = _TAIL[_i + 1]
    _TAIL[_i, _i] += 0.5 / _N
    _TAIL[_i, _i + 1] += 0.5 / _N
#: trapezoid weights of ∫_0^1 (·) dσ
_W_TRAP = np.where((np.arange(_N + 1) == 0) | (np.arange(_N + 1) == _N), 0.5, 1.0) / _N


def _lateral_compliance(phi: NDArray[np.float64], g_r: float, g_z: float, k_t: float,
                        gj_nm2: float, params: ArmParams) -> float:
    """``∂w_t/∂F_t`` (rad/N): how far a tip force across the bending plane turns the measured
    tip sideways (``w_t``, the configuration across the plane), for the rod linearised about
    its planar shape ``phi`` (tangent angle on the grid, rad) under the in-plane tip force
    ``G = g_r·e_r + g_z·e_z`` (N).

    The out-of-plane perturbation of a Kirchhoff rod (body rotation ε₁ about the in-plane
    normal d₁, twist ε₃ about the tangent d₃, sideways offset y; κ = φ' the base curvature,
    μ the tip force's bending moment, x, z the base shape; Δ(·) = (·)(L) − (·)(s)):

        ε₁' = δm₁/EI − κ ε₃,    ε₃' = δm₃/GJ' + κ ε₁,    y' = −ε₁,
        δm₁ = Δy (g_z cos φ + g_r sin φ) + μ ε₃ − K_t ∫δu₁ ds − F_t (Δz cos φ + Δx sin φ),
        δm₃ = Δy (g_z sin φ − g_r cos φ) − μ ε₁ + F_t (Δx cos φ − Δz sin φ),

    with ε = y = 0 at the base and the unknowns y(L) and ∫δu₁ ds (δu₁ = δm₁/EI: the across-
    plane tendons' stretch) closing it. The in-plane force's moment arm changes as the rod
    turns away (a hanging weight stiffens it, a compression softens it): the term the arc's
    closed form lacks, ≈ 7 % of the sideways compliance for a 40 g tip mass. Trapezoid rule on
    the shape's grid (an implicit march of 3×3 transfers); against the 3-D twin ≤ 0.1 %.
    Sideways tip rotation ``−ε₁(L)``; ``w_t = −ε₁(L)·θ/sin θ``."""
    cst = cc_constants(params)
    L = cst.length_m
    EI = cst.bending_nm_per_rad * L
    gj = gj_nm2
    h = L / _N
    sphi, cphi = np.sin(phi), np.cos(phi)
    x = np.concatenate(([0.0], np.cumsum(0.5 * h * (sphi[1:] + sphi[:-1]))))
    z = np.concatenate(([0.0], np.cumsum(0.5 * h * (cphi[1:] + cphi[:-1]))))
    mu_a = L * (_TAIL @ (cphi * g_r - sphi * g_z))
    # κ from the shape's fixed point: φ_σ = θ + (L/EI)(μ − ∫μ dσ)
    kap = (phi[-1] / L + (mu_a - float(_W_TRAP @ mu_a)) / EI).tolist()
    arm_a = (z[-1] - z) * cphi + (x[-1] - x) * sphi
    twist_a = (x[-1] - x) * cphi - (z[-1] - z) * sphi
    A_a = g_z * cphi + g_r * sphi
    C_a = g_z * sphi - g_r * cphi
    w_a = _W_TRAP * (L / EI)
    wA = (w_a * A_a).tolist()
    wmu = (w_a * mu_a).tolist()
    mu = mu_a.tolist()
    A = A_a.tolist()
    C = C_a.tolist()
    arm = arm_a.tolist()
    tw = twist_a.tolist()
    hh = 0.5 * h
    # the state (ε₁, ε₃, y) per unit of each column: y(L) = Y, ∫δu₁ ds = I, F_t = 1
    cols = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    acc_y = [0.0, 0.0, 0.0]  # Σ w A y per column
    acc_e3 = [0.0, 0.0, 0.0]  # Σ w μ ε₃ per column
    for j in range(_N):
        k0, k1 = j, j + 1
        m01a, m02a = mu[k0] / EI - kap[k0], -A[k0] / EI
        m10a, m12a = kap[k0] - mu[k0] / gj, -C[k0] / gj
        m01b, m02b = mu[k1] / EI - kap[k1], -A[k1] / EI
        m10b, m12b = kap[k1] - mu[k1] / gj, -C[k1] / gj
        drive = ((hh * (A[k0] + A[k1]) / EI, hh * (C[k0] + C[k1]) / gj),
                 (-h * k_t / EI, 0.0),
                 (-hh * (arm[k0] + arm[k1]) / EI, hh * (tw[k0] + tw[k1]) / gj))
        # (I − hh·M_b) y' = (I + hh·M_a) y + drive: rows ε₁, ε₃ by a 2×2 solve after
        # y' = r2 − hh·ε₁' (M's last row is y' = −ε₁)
        a00 = 1.0 + hh * hh * m02b
        a01 = -hh * m01b
        a10 = -hh * m10b + hh * hh * m12b
        det = a00 - a01 * a10
        for c in range(3):
            e1, e3, yv = cols[c]
            r0 = e1 + hh * (m01a * e3 + m02a * yv) + drive[c][0]
            r1 = e3 + hh * (m10a * e1 + m12a * yv) + drive[c][1]
            r2 = yv - hh * e1
            b0 = r0 + hh * m02b * r2
            b1 = r1 + hh * m12b * r2
            n1 = (b0 - a01 * b1) / det
            n3 = b1 - a10 * n1
            ny = r2 - hh * n1
            cols[c] = [n1, n3, ny]
            if j == 0:
                acc_y[c] += wA[k0] * yv
                acc_e3[c] += wmu[k0] * e3
            acc_y[c] += wA[k1] * ny
            acc_e3[c] += wmu[k1] * n3
    # closure: y(L) − Y = 0 and ∫δm₁/EI ds − I = 0, in (Y, I; 1)
    sw = float(w_a.sum())
    sA = float(w_a @ A_a)
    sarm = float(w_a @ arm_a)
    a_yy, a_yi, b_y = cols[0][2] - 1.0, cols[1][2], cols[2][2]
    a_iy = sA - acc_y[0] + acc_e3[0]
    a_ii = -k_t * sw - 1.0 - acc_y[1] + acc_e3[1]
    b_i = -sarm - acc_y[2] + acc_e3[2]
    det2 = a_yy * a_ii - a_yi * a_iy
    Y = (-b_y * a_ii + a_yi * b_i) / det2
    I1 = (-a_yy * b_i + a_iy * b_y) / det2
    eps1_L = cols[0][0] * Y + cols[1][0] * I1 + cols[2][0]
    theta = float(phi[-1])
    b = math.sin(theta) / theta if abs(theta) > 1e-12 else 1.0
    return -eps1_L / b


def _twist_column_loaded(theta: float, cd: float, sd: float, tensions_n: list[float],
                         params: ArmParams, g_r: float, g_z: float, q_theta: float,
                         phi: NDArray[np.float64]) -> float:
    """c_t (m/rad) for the rod under the in-plane tip force ``G = g_r e_r + g_z e_z`` (N) in
    its shape ``phi``, ``q_theta`` the model's θ-row generalised force of G (N·m/rad).

    With ``ΔJ = c_t·e_t ⊗ e_t`` the model's across-plane statics at δ + dδ read
    ``(k_b + K_t)·w_t − (w_t/θ)·(Q_θ − (L a + c_t)·g_r) = (L a + c_t)·F_t`` (the column and
    e_t turn with δ, so the in-plane g_r acts across it), and c_t is chosen so that its root
    is the rod's ``w_t = c·F_t`` (:func:`_lateral_compliance`):

        L a + c_t = c·(θ(k_b + K_t) − Q_θ) / (θ − c·g_r).

    Near ``θ = c·g_r`` (an outward in-plane force at a small bend) no c_t can match (the
    factor of c_t vanishes): from ``c·g_r/θ = 1/2`` to ``3/4`` the column blends into the arc's
    closed form (:func:`_twist_column_arc`), which it is beyond."""
    cst = cc_constants(params)
    L = cst.length_m
    k_t, t_sum = _across_stiffness(cd, sd, tensions_n, params)
    c = _lateral_compliance(phi, g_r, g_z, k_t, _torsion_nm2(params, t_sum), params)
    hs = math.sin(0.5 * theta)
    la = L * 2.0 * hs * hs / (theta * theta)
    ratio = c * g_r / theta
    blend = min(1.0, max(0.0, (0.75 - ratio) / 0.25))
    c_arc = _twist_column_arc(theta, cd, sd, tensions_n, params) if blend < 1.0 else 0.0
    if blend == 0.0:
        return c_arc
    matched = c * (theta * (cst.bending_nm_per_rad + k_t) - q_theta) / (theta - c * g_r) - la
    return blend * matched + (1.0 - blend) * c_arc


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
    theta, cr, sr = _plane(u, v, G)
    g_r = G[0] * cr + G[1] * sr
    g_z = G[2]
    th = max(theta, _THETA_MIN)
    if g_r == 0.0 and g_z == 0.0:
        c_t = _twist_column_arc(th, cr, sr, tens, params) if theta >= 1e-6 else 0.0
    else:
        # the model's θ-row of G (CC arc + the shape's correction) and the loaded shape
        d_t, bend_t = d1, bend
        if theta < _THETA_MIN:  # the shape at the bend the column is taken at
            d_t, bend_t = _shape_jacobian(th * cr, th * sr, G, L, cst.bending_nm_per_rad * L,
                                          None)
        j00, j01, j11, j20, j21 = jacobian_v_uv_scalar(th * cr, th * sr, L)
        q_theta = (cr * (j00 * G[0] + j01 * G[1] + j20 * g_z)
                   + sr * (j01 * G[0] + j11 * G[1] + j21 * g_z)
                   + (d_t[0] + d_t[2]) * g_r + (d_t[3] * cr + d_t[4] * sr) * g_z)
        phi = th * _SIGMA + (bend_t if bend_t is not None else 0.0)
        c_t = _twist_column_loaded(th, cr, sr, tens, params, g_r, g_z, q_theta, phi)
    # c_t·e_t ⊗ e_t, e_t = (−sin δ, cos δ, 0)
    d2 = (c_t * sr * sr, -c_t * sr * cr, c_t * cr * cr, 0.0, 0.0)
    return (d1[0] + d2[0], d1[1] + d2[1], d1[2] + d2[2], d1[3] + d2[3], d1[4] + d2[4]), bend
