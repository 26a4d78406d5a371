"""Tip-force estimation from the tip orientation: the paper's method and the constant-curvature
(CC) statics the other estimators build on.

Paper's method (``estimate_force_paper``), with the two corrections documented in MODEL.md:

1. ``θ̄ = atan2(hypot(r13, r23), r33)`` (the accurate form of ``acos r33``), ``δ̄ = atan2(r23,
   r13)``; ``Δψ = ψ̄ − ψ_ref`` with Δδ wrapped to (−π, π] (at δ = 180° the measured δ̄ jumps
   between ±π; the paper's rig never crossed the cut, so wrapping changes nothing it reports).
2. ``F* = K_ψ Δψ`` with ``K_ψ = H_ψ − [∂J_qᵀ/∂ψ]τ + J_qᵀ K_q J_q``: **plus** on the tendon term
   (the paper prints a minus, which makes K_ψ negative definite at every pose; the tendon term
   is the Hessian of the positive energy Σ k/2 (q_a − q)²). As in the paper, τ = 0 (no active
   term) and all n tendons in K_q, evaluated at ψ_ref. With equally spaced tendons this is
   ``K_ψ = diag(E_pI_p/L + n/2·k r², n/2·k r² θ²)``.
3. ``F = (J_vᵀ)⁺ F*`` (J_v at ψ_ref). The two columns of J_v are orthogonal, so the
   pseudo-inverse is ``J_vθ F*_θ/|J_vθ|² + J_vδ F*_δ/|J_vδ|²``, the δ part dropped (as pinv
   does) when ``|J_vδ| ≤ 1e-12·|J_vθ|`` — at θ = 0 exactly.

The CC statics in the regular coordinates ``w = [u, v] = θ[cos δ, sin δ]`` (``tip_position_uv``,
``jacobian_v_uv``, ``generalized_force_uv``, ``holding_tensions_uv`` …) are written here rather
than imported from ``arm`` so the estimators' hot paths stay scalar-fast; ``tests/estimation``
checks them against finite differences.

Units: m, rad, N. Frames: every force is the force the environment applies to the tip,
expressed in the arm base frame {b}.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from arm import ArmParams
from estimation.force_errors import InvalidSampleError
from estimation.projection import configuration_from_orientation

__all__ = [
    "CCConstants",
    "cc_constants",
    "estimate_force_paper",
    "estimate_force_paper_scalar",
    "generalized_force_uv",
    "holding_tensions_uv",
    "jacobian_v_psi",
    "jacobian_v_uv",
    "paper_stiffness",
    "tendon_alphas",
    "tendon_displacements_uv",
    "tendon_tensions_uv",
    "tip_position_uv",
    "tip_rotation_uv",
    "unloaded_configuration_uv",
    "wrap_angle",
]

_SERIES_THETA = 0.1
_PINV_RATIO = 1e-12


@dataclass(frozen=True, slots=True)
class CCConstants:
    """Per-arm constants the hot paths need (SI)."""

    length_m: float
    pitch_radius_m: float
    bending_nm_per_rad: float  # E_p I_p / L
    tendon_n_per_m: float  # k = E_T A / L_t
    n_tendons: int
    cos_alpha: tuple[float, ...]  # tendon i at angle α_i from x_b (see tendon_alphas)
    sin_alpha: tuple[float, ...]
    paper_k_theta: float  # E_pI_p/L + n/2 k r²
    paper_k_delta_per_theta2: float  # n/2 k r²


def tendon_alphas(params: ArmParams) -> tuple[float, ...]:
    """Angle α_i (rad) of tendon i from x_b, in the arm package's convention
    ``q_i = r·θ·cos(δ + φ_i)`` with ``φ_i = phase + i·β`` (:func:`arm.kinematics.tendon_angles`,
    the paper's): ``q_i = r·θ·cos(δ − α_i)``, so ``α_i = −φ_i``. The controller, the plant and
    the servos number the tendons this way; an estimator that placed tendon i at +φ_i would
    swap tendons 1 and 3 and read the holding tensions as a force whenever δ ≠ 0°, 180°."""
    return tuple(-(params.tendon_phase_rad + i * params.tendon_spacing_rad)
                 for i in range(params.n_tendons))


@functools.lru_cache(maxsize=64)
def cc_constants(params: ArmParams) -> CCConstants:
    n = params.n_tendons
    alphas = tendon_alphas(params)
    k = params.tendon_stiffness_n_per_m
    r = params.pitch_radius_m
    return CCConstants(
        length_m=params.length_m,
        pitch_radius_m=r,
        bending_nm_per_rad=params.bending_stiffness_nm_per_rad,
        tendon_n_per_m=k,
        n_tendons=n,
        cos_alpha=tuple(math.cos(a) for a in alphas),
        sin_alpha=tuple(math.sin(a) for a in alphas),
        paper_k_theta=params.bending_stiffness_nm_per_rad + 0.5 * n * k * r * r,
        paper_k_delta_per_theta2=0.5 * n * k * r * r,
    )


def wrap_angle(a: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles (rad) to (−π, π]."""
    a_arr = np.asarray(a, dtype=float)
    return np.pi - np.mod(np.pi - a_arr, 2.0 * np.pi)


# -- θ-functions with removable singularities ---------------------------------------------------
def _jv_theta_terms(theta: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """A = (θ sin θ + cos θ − 1)/θ², B = (θ cos θ − sin θ)/θ², C = (1 − cos θ)/θ (arrays)."""
    t = np.asarray(theta, dtype=float)
    t2 = t * t
    small = np.abs(t) < _SERIES_THETA
    ts = np.where(small, 1.0, t)
    s = np.sin(ts)
    c = np.cos(ts)
    half = np.sin(0.5 * ts)
    A = np.where(small, 0.5 - t2 / 8.0 + t2 * t2 / 144.0 - t2**3 / 5760.0,
                 (ts * s - 2.0 * half * half) / (ts * ts))
    B = np.where(small, t * (-1.0 / 3.0 + t2 / 30.0 - t2 * t2 / 840.0 + t2**3 / 45360.0),
                 (ts * c - s) / (ts * ts))
    C = 2.0 * np.sin(0.5 * t) ** 2 / np.where(t == 0.0, 1.0, t)
    return A, B, C


def _jv_theta_terms_scalar(t: float) -> tuple[float, float, float]:
    if abs(t) < _SERIES_THETA:
        t2 = t * t
        A = 0.5 - t2 / 8.0 + t2 * t2 / 144.0 - t2 * t2 * t2 / 5760.0
        B = t * (-1.0 / 3.0 + t2 / 30.0 - t2 * t2 / 840.0 + t2 * t2 * t2 / 45360.0)
    else:
        h = math.sin(0.5 * t)
        A = (t * math.sin(t) - 2.0 * h * h) / (t * t)
        B = (t * math.cos(t) - math.sin(t)) / (t * t)
    h = math.sin(0.5 * t)
    C = 2.0 * h * h / t if t != 0.0 else 0.0
    return A, B, C


def _uv_theta_terms(theta: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """a = (1−cos θ)/θ², a1 = a'(θ)/θ, b = sin θ/θ, b1 = b'(θ)/θ, all regular at θ = 0."""
    t = np.asarray(theta, dtype=float)
    t2 = t * t
    small = t < _SERIES_THETA
    ts = np.where(small, 1.0, t)
    half = np.sin(0.5 * ts)
    s = np.sin(ts)
    c = np.cos(ts)
    a_series = 0.5 - t2 / 24.0 + t2 * t2 / 720.0 - t2**3 / 40320.0
    a = np.where(small, a_series, 2.0 * half * half / (ts * ts))
    a1 = np.where(small, -1.0 / 12.0 + t2 / 180.0 - t2 * t2 / 6720.0 + t2**3 / 453600.0,
                  (ts * s - 4.0 * half * half) / ts**4)
    b = np.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0 - t2**3 / 5040.0, s / ts)
    b1 = np.where(small, -1.0 / 3.0 + t2 / 30.0 - t2 * t2 / 840.0 + t2**3 / 45360.0,
                  (ts * c - s) / ts**3)
    return a, a1, b, b1


def _as_w(w: ArrayLike) -> NDArray[np.float64]:
    w_arr = np.asarray(w, dtype=float)
    if w_arr.shape[-1:] != (2,):
        raise InvalidSampleError(f"a configuration w = [u, v] must have shape (..., 2), got "
                                 f"{w_arr.shape}")
    return w_arr


# -- CC kinematics in w = [u, v] ----------------------------------------------------------------
def tip_position_uv(w: ArrayLike, params: ArmParams) -> NDArray[np.float64]:
    """Tip position ᵇp (m), shape (..., 3): ``L·[u a(θ), v a(θ), b(θ)]``."""
    w_arr = _as_w(w)
    theta = np.hypot(w_arr[..., 0], w_arr[..., 1])
    a, _, b, _ = _uv_theta_terms(theta)
    L = params.length_m
    return np.stack([L * w_arr[..., 0] * a, L * w_arr[..., 1] * a, L * b], axis=-1)


def jacobian_v_uv(w: ArrayLike, params: ArmParams) -> NDArray[np.float64]:
    """∂ᵇp/∂w (m/rad), shape (..., 3, 2), regular at θ = 0 (there ``L/2·[[1,0],[0,1],[0,0]]``)."""
    w_arr = _as_w(w)
    u = w_arr[..., 0]
    v = w_arr[..., 1]
    theta = np.hypot(u, v)
    a, a1, _, b1 = _uv_theta_terms(theta)
    L = params.length_m
    J = np.empty((*w_arr.shape[:-1], 3, 2))
    J[..., 0, 0] = L * (a + u * u * a1)
    J[..., 0, 1] = L * u * v * a1
    J[..., 1, 0] = J[..., 0, 1]
    J[..., 1, 1] = L * (a + v * v * a1)
    J[..., 2, 0] = L * u * b1
    J[..., 2, 1] = L * v * b1
    return J


def tip_rotation_uv(w: ArrayLike) -> NDArray[np.float64]:
    """``R_base_tip`` (..., 3, 3) of the CC tip: rotation by θ about (−sin δ, cos δ, 0)."""
    w_arr = _as_w(w)
    u = w_arr[..., 0]
    v = w_arr[..., 1]
    theta = np.hypot(u, v)
    c = np.cos(theta)
    a, _, b, _ = _uv_theta_terms(theta)  # a = (1−c)/θ², b = sin θ/θ
    R = np.empty((*w_arr.shape[:-1], 3, 3))
    # Rodrigues with rotation vector ω = (−v, u, 0): R = I + b [ω]× + a [ω]×².
    R[..., 0, 0] = 1.0 - a * u * u
    R[..., 0, 1] = -a * u * v
    R[..., 0, 2] = b * u
    R[..., 1, 0] = -a * u * v
    R[..., 1, 1] = 1.0 - a * v * v
    R[..., 1, 2] = b * v
    R[..., 2, 0] = -b * u
    R[..., 2, 1] = -b * v
    R[..., 2, 2] = c
    return R


def tendon_displacements_uv(w: ArrayLike, params: ArmParams) -> NDArray[np.float64]:
    """q_i = r (cos α_i u + sin α_i v) (m), positive = pulled in; shape (..., n)."""
    w_arr = _as_w(w)
    cst = cc_constants(params)
    ca = np.asarray(cst.cos_alpha)
    sa = np.asarray(cst.sin_alpha)
    return cst.pitch_radius_m * (w_arr[..., 0:1] * ca + w_arr[..., 1:2] * sa)


def tendon_tensions_uv(w: ArrayLike, q_actuator_m: ArrayLike,
                       params: ArmParams) -> NDArray[np.float64]:
    """Pull-only tensions τ_i = k·max(0, q_a,i − q_i(w)) (N), shape (..., n)."""
    q = tendon_displacements_uv(w, params)
    k = params.tendon_stiffness_n_per_m
    return k * np.maximum(0.0, np.asarray(q_actuator_m, dtype=float) - q)


def generalized_force_uv(w: ArrayLike, tensions_n: ArrayLike,
                         params: ArmParams) -> NDArray[np.float64]:
    """F* = ∇E − J_qᵀτ (N·m/rad, (..., 2)): the generalised tip load that holds the arm at w
    against the backbone and the tendon tensions; at equilibrium ``F* = J_vᵀ F``."""
    w_arr = _as_w(w)
    cst = cc_constants(params)
    tau = np.asarray(tensions_n, dtype=float)
    r = cst.pitch_radius_m
    gu = cst.bending_nm_per_rad * w_arr[..., 0] - r * (tau @ np.asarray(cst.cos_alpha))
    gv = cst.bending_nm_per_rad * w_arr[..., 1] - r * (tau @ np.asarray(cst.sin_alpha))
    return np.stack([gu, gv], axis=-1)


def holding_tensions_uv(w: ArrayLike, params: ArmParams,
                        pretension_n: float = 0.0) -> NDArray[np.float64]:
    """Smallest non-negative tensions holding the unloaded arm at w (J_qᵀτ = ∇E), plus a
    common pretension (which J_qᵀ cancels for equally spaced tendons). Shape (..., n), N."""
    w_arr = _as_w(w)
    cst = cc_constants(params)
    n = cst.n_tendons
    g = cst.bending_nm_per_rad * w_arr / cst.pitch_radius_m  # needed Σ τ_i (cos α, sin α)
    ca = np.asarray(cst.cos_alpha)
    sa = np.asarray(cst.sin_alpha)
    # The needed vector lies in the cone of two adjacent tendon directions: split it there.
    ang = np.arctan2(g[..., 1], g[..., 0])
    beta = 2.0 * math.pi / n
    phase = math.atan2(sa[0], ca[0])
    turn = 1.0 if ca[0] * sa[1] - sa[0] * ca[1] > 0.0 else -1.0  # tendon 1 is at phase ± β
    j = np.floor(np.mod(turn * (ang - phase), 2.0 * math.pi) / beta).astype(int) % n
    j2 = (j + 1) % n
    det = ca[j] * sa[j2] - sa[j] * ca[j2]
    t1 = (g[..., 0] * sa[j2] - g[..., 1] * ca[j2]) / det
    t2 = (ca[j] * g[..., 1] - sa[j] * g[..., 0]) / det
    tau = np.zeros((*w_arr.shape[:-1], n))
    np.put_along_axis(tau, j[..., None], np.maximum(t1, 0.0)[..., None], axis=-1)
    np.put_along_axis(tau, j2[..., None], np.maximum(t2, 0.0)[..., None], axis=-1)
    return tau + pretension_n


def unloaded_configuration_uv(q_actuator_m: ArrayLike, params: ArmParams) -> tuple[float, float]:
    """The configuration ``w = (u, v)`` (rad) the unloaded arm takes with its tendons held at
    ``q_actuator_m`` (m): the root of ``k_b·w = r·Σ a_i·k·max(0, q_a,i − r·a_iᵀw)`` with
    ``a_i = (cos α_i, sin α_i)`` (pull-only tendons, CC statics), by an exact active-set
    solve (the system is linear on each set of taut tendons). This is the reference an
    estimator compares the IMU with: what the servos *hold*, not what they were told, so a
    lagging, stalled or saturated servo is not read as a force. Regular at θ = 0."""
    cst = cc_constants(params)
    q = [float(x) for x in np.asarray(q_actuator_m, dtype=float).ravel()]
    if len(q) != cst.n_tendons:
        raise InvalidSampleError(f"q_actuator_m must have {cst.n_tendons} entries, got "
                                 f"{len(q)}")
    r = cst.pitch_radius_m
    k = cst.tendon_n_per_m
    kb = cst.bending_nm_per_rad
    ca = cst.cos_alpha
    sa = cst.sin_alpha
    n = cst.n_tendons
    # start from the least-squares fit (every tendon taut)
    u = 2.0 / (n * r) * sum(qi * c for qi, c in zip(q, ca, strict=True))
    v = 2.0 / (n * r) * sum(qi * s_ for qi, s_ in zip(q, sa, strict=True))
    taut = [True] * n
    for _ in range(2 * n + 2):
        a00 = a01 = a11 = b0 = b1 = 0.0
        for i in range(n):
            if taut[i]:
                a00 += ca[i] * ca[i]
                a01 += ca[i] * sa[i]
                a11 += sa[i] * sa[i]
                b0 += q[i] * ca[i]
                b1 += q[i] * sa[i]
        kr2 = k * r * r
        m00 = kb + kr2 * a00
        m01 = kr2 * a01
        m11 = kb + kr2 * a11
        det = m00 * m11 - m01 * m01
        c0 = k * r * b0
        c1 = k * r * b1
        u = (m11 * c0 - m01 * c1) / det
        v = (m00 * c1 - m01 * c0) / det
        new = [q[i] - r * (ca[i] * u + sa[i] * v) > 0.0 for i in range(n)]
        if new == taut:
            break
        taut = new
    return u, v


def unloaded_configuration_cov_uv(q_actuator_m: ArrayLike, sigma_m: ArrayLike,
                                  params: ArmParams) -> NDArray[np.float64]:
    """The covariance (2×2, rad²) of :func:`unloaded_configuration_uv` when each held
    displacement ``q_i`` is uncertain by ``sigma_m[i]`` (1σ, independent): on the taut set at
    the solution the root is linear in q, ``∂w/∂q_i = M⁻¹·k·r·a_i`` with
    ``M = k_b·I + k·r²·Σ_taut a_i·a_iᵀ``; a slack tendon moves nothing."""
    cst = cc_constants(params)
    q = [float(x) for x in np.asarray(q_actuator_m, dtype=float).ravel()]
    sig = [float(x) for x in np.asarray(sigma_m, dtype=float).ravel()]
    u, v = unloaded_configuration_uv(q, params)
    r = cst.pitch_radius_m
    k = cst.tendon_n_per_m
    kr2 = k * r * r
    m00 = m11 = cst.bending_nm_per_rad
    m01 = 0.0
    taut = [q[i] - r * (c * u + s_ * v) > 0.0
            for i, (c, s_) in enumerate(zip(cst.cos_alpha, cst.sin_alpha, strict=True))]
    for i, (c, s_) in enumerate(zip(cst.cos_alpha, cst.sin_alpha, strict=True)):
        if taut[i]:
            m00 += kr2 * c * c
            m01 += kr2 * c * s_
            m11 += kr2 * s_ * s_
    det = m00 * m11 - m01 * m01
    cov = np.zeros((2, 2))
    for i, (c, s_) in enumerate(zip(cst.cos_alpha, cst.sin_alpha, strict=True)):
        if taut[i] and sig[i] != 0.0:
            b0, b1 = k * r * c * sig[i], k * r * s_ * sig[i]
            d = np.array([(m11 * b0 - m01 * b1) / det, (m00 * b1 - m01 * b0) / det])
            cov += np.outer(d, d)
    return cov


# -- the paper's estimator -----------------------------------------------------------------------
def jacobian_v_psi(psi: ArrayLike, params: ArmParams) -> NDArray[np.float64]:
    """J_vψ = ∂ᵇp/∂[θ, δ] (m/rad), shape (..., 3, 2), with the 0/0 terms taken as limits."""
    psi_arr = np.asarray(psi, dtype=float)
    theta = psi_arr[..., 0]
    delta = psi_arr[..., 1]
    A, B, C = _jv_theta_terms(theta)
    cd = np.cos(delta)
    sd = np.sin(delta)
    L = params.length_m
    J = np.empty((*psi_arr.shape[:-1], 3, 2))
    J[..., 0, 0] = L * cd * A
    J[..., 1, 0] = L * sd * A
    J[..., 2, 0] = L * B
    J[..., 0, 1] = -L * sd * C
    J[..., 1, 1] = L * cd * C
    J[..., 2, 1] = 0.0
    return J


def paper_stiffness(psi: ArrayLike, params: ArmParams) -> NDArray[np.float64]:
    """The paper's K_ψ (N·m/rad), sign-corrected, τ = 0, all tendons: (..., 2, 2)."""
    psi_arr = np.asarray(psi, dtype=float)
    cst = cc_constants(params)
    theta = psi_arr[..., 0]
    K = np.zeros((*psi_arr.shape[:-1], 2, 2))
    K[..., 0, 0] = cst.paper_k_theta
    K[..., 1, 1] = cst.paper_k_delta_per_theta2 * theta * theta
    return K


def estimate_force_paper(R_base_tip: ArrayLike, psi_ref: ArrayLike,
                         params: ArmParams) -> NDArray[np.float64]:
    """The paper's IMU force estimate (N, base frame), shape (..., 3).

    ``R_base_tip`` (..., 3, 3) is the measured tip orientation in the base frame; ``psi_ref``
    (..., 2) the unloaded (reference) configuration [θ, δ] (rad). Leading axes broadcast.
    A single 3×3 input takes a scalar ``math`` fast path.
    """
    R_arr = np.asarray(R_base_tip, dtype=float)
    psi_arr = np.asarray(psi_ref, dtype=float)
    if R_arr.shape == (3, 3) and psi_arr.shape == (2,):
        if not (np.isfinite(R_arr).all() and np.isfinite(psi_arr).all()):
            raise InvalidSampleError("orientation or reference configuration is not finite")
        fx, fy, fz = estimate_force_paper_scalar(R_arr, float(psi_arr[0]), float(psi_arr[1]),
                                                 params)
        return np.array([fx, fy, fz])
    if psi_arr.shape[-1:] != (2,):
        raise InvalidSampleError(f"psi_ref must have shape (..., 2), got {psi_arr.shape}")
    if not np.isfinite(psi_arr).all():
        raise InvalidSampleError("the reference configuration contains NaN or inf")
    psi_bar = configuration_from_orientation(R_arr)
    d_theta = psi_bar[..., 0] - psi_arr[..., 0]
    d_delta = wrap_angle(psi_bar[..., 1] - psi_arr[..., 1])
    cst = cc_constants(params)
    theta = psi_arr[..., 0]
    f_theta = cst.paper_k_theta * d_theta
    f_delta = cst.paper_k_delta_per_theta2 * theta * theta * d_delta
    J = jacobian_v_psi(psi_arr, params)
    jt = J[..., :, 0]
    jd = J[..., :, 1]
    nt = np.sum(jt * jt, axis=-1)
    nd = np.sum(jd * jd, axis=-1)
    keep = nd > (_PINV_RATIO * _PINV_RATIO) * nt
    coef_d = np.where(keep, f_delta / np.where(keep, nd, 1.0), 0.0)
    return jt * (f_theta / nt)[..., None] + jd * coef_d[..., None]


def estimate_force_paper_scalar(R: ArrayLike, theta_ref: float, delta_ref: float,
                                params: ArmParams, *, self_theta: float = 0.0,
                                self_delta: float = 0.0) -> tuple[float, float, float]:
    """Scalar fast path of :func:`estimate_force_paper` for one 3×3 ``R`` (no validation).
    ``self_theta``, ``self_delta``: generalised self-load (N·m/rad, in ψ) removed from
    F* = K_ψ·Δψ before the pseudo-inverse (:mod:`estimation.selfload`)."""
    cst = cc_constants(params)
    row0 = R[0]  # type: ignore[index]
    row1 = R[1]  # type: ignore[index]
    r13 = float(row0[2])
    r23 = float(row1[2])
    r33 = float(R[2][2])  # type: ignore[index]
    theta_bar = math.atan2(math.hypot(r13, r23), r33)
    d_theta = theta_bar - theta_ref
    d_delta = math.atan2(r23, r13) - delta_ref
    if not -math.pi < d_delta <= math.pi:
        d_delta = math.pi - ((math.pi - d_delta) % (2.0 * math.pi))
    A, B, C = _jv_theta_terms_scalar(theta_ref)
    L = cst.length_m
    cd = math.cos(delta_ref)
    sd = math.sin(delta_ref)
    # F = J_vθ F*_θ/|J_vθ|² + J_vδ F*_δ/|J_vδ|² ; J_vθ = L[cd A, sd A, B], J_vδ = L C[−sd, cd, 0]
    ct = (cst.paper_k_theta * d_theta - self_theta) / (L * (A * A + B * B))
    fx = cd * A * ct
    fy = sd * A * ct
    fz = B * ct
    if C * C > (_PINV_RATIO * _PINV_RATIO) * (A * A + B * B):
        cdel = (cst.paper_k_delta_per_theta2 * theta_ref * theta_ref * d_delta
                - self_delta) / (L * C)
        fx -= sd * cdel
        fy += cd * cdel
    return fx, fy, fz


def jacobian_v_uv_scalar(u: float, v: float, length_m: float) -> tuple[float, ...]:
    """Scalar :func:`jacobian_v_uv`: ``(J00, J01, J11, J20, J21)`` (J10 = J01), m/rad."""
    t = math.hypot(u, v)
    if t < _SERIES_THETA:
        t2 = t * t
        a = 0.5 - t2 / 24.0 + t2 * t2 / 720.0 - t2 * t2 * t2 / 40320.0
        a1 = -1.0 / 12.0 + t2 / 180.0 - t2 * t2 / 6720.0 + t2 * t2 * t2 / 453600.0
        b1 = -1.0 / 3.0 + t2 / 30.0 - t2 * t2 / 840.0 + t2 * t2 * t2 / 45360.0
    else:
        h = math.sin(0.5 * t)
        s = math.sin(t)
        a = 2.0 * h * h / (t * t)
        a1 = (t * s - 4.0 * h * h) / (t * t * t * t)
        b1 = (t * math.cos(t) - s) / (t * t * t)
    L = length_m
    return (L * (a + u * u * a1), L * u * v * a1, L * (a + v * v * a1), L * u * b1, L * v * b1)
