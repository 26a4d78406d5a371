"""Statics of one segment: elastic energy gradient, holding tensions, loaded equilibrium.

Energy (docs/model.md): ``U(ψ) = E(ψ) + Σ_i (k/2)·max(0, q_act,i − q_i(ψ))²`` with
``E = θ²·E_p·I_p/(2L)``, ``k = E_T·A/L_t`` and ``q_act`` the tendon length the servos hold
(m, > 0 pulled in). Tendons only pull: tension ``τ_i = k·max(0, q_act,i − q_i(ψ)) ≥ 0``.
Equilibrium under a tip wrench ``w = [F (N), M (N·m)]`` in the base frame is the paper's
``J_qψᵀ τ + J_xψᵀ w = ∇E``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from arm._arrays import as_vectors, split_psi
from arm.errors import InvalidConfigurationError
from arm.kinematics import (
    DEFAULT_PARAMS,
    jacobian_delta_over_theta,
    jacobian_x,
    tendon_angles,
)
from arm.params import ArmParams


class EquilibriumError(InvalidConfigurationError):
    """The loaded equilibrium could not be found (load beyond what the arm can hold)."""


def elastic_gradient(psi: Any, params: ArmParams = DEFAULT_PARAMS) -> np.ndarray:
    """``∇E = [θ·E_p·I_p/L, 0]`` (N·m/rad), shape ``(..., 2)``."""
    theta, _, _ = split_psi(psi)
    theta = np.asarray(theta, dtype=float)
    k_b = params.bending_stiffness_nm_per_rad
    return np.stack([k_b * theta, np.zeros_like(theta)], axis=-1)


def generalized_force(psi: Any, wrench: Any, params: ArmParams = DEFAULT_PARAMS) -> np.ndarray:
    """``F* = J_xψᵀ w`` for a tip wrench ``w = [Fx, Fy, Fz, Mx, My, Mz]`` (N, N·m, base frame),
    shape ``(..., 2)`` (N·m/rad)."""
    w, _ = as_vectors(wrench, 6, "wrench", "N and N·m")
    return np.einsum("...ij,...i->...j", jacobian_x(psi, params), w)


def _required_tendon_force(
    psi: Any, params: ArmParams, wrench: Any | None
) -> tuple[np.ndarray, np.ndarray]:
    """The planar vector b (N) that the tendons must supply, in the regular form
    ``A x = b`` with ``A = r [cos(δ+φ_i); −sin(δ+φ_i)]``: the δ row of the equilibrium is
    divided by θ analytically, so this is finite at θ = 0. Returns ``(b, delta)``."""
    theta, delta, _ = split_psi(psi)
    theta = np.asarray(theta, dtype=float)
    delta = np.asarray(delta, dtype=float)
    g_theta = params.bending_stiffness_nm_per_rad * theta
    g_delta_over_theta = np.zeros_like(theta)
    if wrench is not None:
        w, _ = as_vectors(wrench, 6, "wrench", "N and N·m")
        jx = jacobian_x(np.stack([theta, delta], axis=-1), params)
        g_theta = g_theta - np.einsum("...i,...i->...", jx[..., :, 0], w)
        g_delta_over_theta = g_delta_over_theta - np.einsum(
            "...i,...i->...", jacobian_delta_over_theta(np.stack([theta, delta], -1), params), w
        )
    r = params.pitch_radius_m
    b = np.stack(np.broadcast_arrays(g_theta / r, g_delta_over_theta / r), axis=-1)
    return b, delta


def holding_tensions(
    psi: Any,
    params: ArmParams = DEFAULT_PARAMS,
    wrench: Any | None = None,
    pretension_n: float = 0.0,
) -> np.ndarray:
    """Tendon tensions (N, shape ``(..., n)``) that hold ``psi`` under a tip wrench.

    Tendons only pull: every tension is at least ``pretension_n``. Of the infinitely many
    solutions of ``J_qψᵀ τ = ∇E − J_xψᵀ w`` this returns the one without co-contraction: the
    floor on every tendon plus the least extra tension in the two tendons that bracket the
    required pulling direction (with n equally spaced tendons the floor itself exerts no net
    generalized force). At θ = 0 the δ equation is taken in its regular form (divided by θ).
    """
    if not (math.isfinite(pretension_n) and pretension_n >= 0.0):
        raise InvalidConfigurationError(
            f"pretension_n must be a finite tension >= 0 N, got {pretension_n!r}"
        )
    if wrench is None:
        theta, delta_one, scalar = split_psi(psi)
        if scalar:
            return np.array(_holding_tensions_one(theta, delta_one, params, pretension_n))
    b, delta = _required_tendon_force(psi, params, wrench)
    n = params.n_tendons
    beta = params.tendon_spacing_rad
    # Tendon i pulls along the planar direction at angle alpha_i = -(delta + phi_i).
    alpha0 = -(delta + params.tendon_phase_rad)
    direction = np.arctan2(b[..., 1], b[..., 0])
    m = np.mod(alpha0 - direction, 2.0 * math.pi)
    i = np.minimum(np.floor(m / beta).astype(int), n - 1)
    j = (i + 1) % n
    a_i = alpha0 - i * beta
    a_j = alpha0 - j * beta
    e_i = np.stack([np.cos(a_i), np.sin(a_i)], axis=-1)
    e_j = np.stack([np.cos(a_j), np.sin(a_j)], axis=-1)
    det = e_i[..., 0] * e_j[..., 1] - e_i[..., 1] * e_j[..., 0]
    x_i = (b[..., 0] * e_j[..., 1] - b[..., 1] * e_j[..., 0]) / det
    x_j = (e_i[..., 0] * b[..., 1] - e_i[..., 1] * b[..., 0]) / det
    tau = np.full((*b.shape[:-1], n), float(pretension_n))
    idx = np.arange(n)
    tau = tau + np.maximum(x_i, 0.0)[..., None] * (idx == i[..., None])
    tau = tau + np.maximum(x_j, 0.0)[..., None] * (idx == j[..., None])
    return tau


def _holding_tensions_one(theta: float, delta: float, params: ArmParams,
                          pretension_n: float) -> list[float]:
    """:func:`holding_tensions` without a wrench for one configuration, in floats (the
    controller's per-tick path; the same steps, tested against the batch path)."""
    n = params.n_tendons
    beta = params.tendon_spacing_rad
    b0 = params.bending_stiffness_nm_per_rad * theta / params.pitch_radius_m
    alpha0 = -(delta + params.tendon_phase_rad)
    m = (alpha0 - math.atan2(0.0, b0)) % (2.0 * math.pi)
    i = min(math.floor(m / beta), n - 1)
    j = (i + 1) % n
    a_i = alpha0 - i * beta
    a_j = alpha0 - j * beta
    ci, si, cj, sj = math.cos(a_i), math.sin(a_i), math.cos(a_j), math.sin(a_j)
    det = ci * sj - si * cj
    tau = [float(pretension_n)] * n
    tau[i] += max(b0 * sj / det, 0.0)
    tau[j] += max(-si * b0 / det, 0.0)
    return tau


def tendon_tensions(psi: Any, q_actuator: Any, params: ArmParams = DEFAULT_PARAMS) -> np.ndarray:
    """Pull-only tensions ``τ_i = k·max(0, q_act,i − q_i(ψ))`` (N), shape ``(..., n)``."""
    from arm.kinematics import tendon_displacements

    q_act, _ = as_vectors(q_actuator, params.n_tendons, "q_actuator", "m")
    stretch = q_act - tendon_displacements(psi, params)
    return params.tendon_stiffness_n_per_m * np.maximum(stretch, 0.0)


def equilibrium_configuration(
    q_actuator: Any,
    params: ArmParams = DEFAULT_PARAMS,
    tip_force_base: Any | None = None,
    tip_moment_base: Any | None = None,
    psi0: Any | None = None,
    tol: float = 1e-12,
    max_iter: int = 60,
) -> np.ndarray:
    """The configuration the arm takes when the servos hold tendon lengths ``q_actuator``
    (m, > 0 pulled in, shape (n,)) and the tip carries a force (N) and moment (N·m) in the
    base frame. Pull-only tendons (slack ones carry nothing).

    Solves ``∇E − J_qᵀτ(ψ) − J_xᵀ w = 0`` by damped Newton in the regular coordinates
    ``(u, v) = (θ cos δ, θ sin δ)`` (no singularity at the straight pose). Returns psi (2,).
    Raises :class:`EquilibriumError` when no equilibrium is found (e.g. a load so large the
    arm would fold past 180°).
    """
    q_act, _ = as_vectors(q_actuator, params.n_tendons, "q_actuator", "m")
    if q_act.ndim != 1:
        raise InvalidConfigurationError("equilibrium_configuration takes one q_actuator (n,)")
    force = (
        np.zeros(3)
        if tip_force_base is None
        else as_vectors(tip_force_base, 3, "tip_force_base", "N")[0]
    )
    moment = (
        np.zeros(3)
        if tip_moment_base is None
        else as_vectors(tip_moment_base, 3, "tip_moment_base", "N·m")[0]
    )
    wrench = np.concatenate([force, moment])
    phi = tendon_angles(params)
    r = params.pitch_radius_m
    k = params.tendon_stiffness_n_per_m
    k_b = params.bending_stiffness_nm_per_rad
    m = r * np.stack([np.cos(phi), -np.sin(phi)], axis=-1)  # q = m @ (u, v)

    def residual(uv: np.ndarray) -> np.ndarray:
        theta = math.hypot(uv[0], uv[1])
        delta = math.atan2(uv[1], uv[0]) if theta > 0.0 else 0.0
        tau = k * np.maximum(q_act - m @ uv, 0.0)
        jx = jacobian_x([theta, delta], params)
        jd = jacobian_delta_over_theta([theta, delta], params)
        c, s = math.cos(delta), math.sin(delta)
        # ∂x/∂(u,v) = J_θ·(c, s) + (J_δ/θ)·(−s, c): regular at θ = 0.
        j_uv = np.stack([jx[:, 0] * c - jd * s, jx[:, 0] * s + jd * c], axis=-1)
        return k_b * uv - m.T @ tau - j_uv.T @ wrench

    if psi0 is None:
        uv = np.linalg.lstsq(m, q_act - q_act.mean(), rcond=None)[0]
    else:
        th0, de0, _ = split_psi(psi0, "psi0")
        uv = np.array([th0 * math.cos(de0), th0 * math.sin(de0)])
    res = residual(uv)
    h = 1e-7
    for _ in range(max_iter):
        norm = float(np.linalg.norm(res))
        if norm < tol:
            break
        jac = np.empty((2, 2))
        for col in range(2):
            step = np.zeros(2)
            step[col] = h
            jac[:, col] = (residual(uv + step) - residual(uv - step)) / (2 * h)
        try:
            delta_uv = -np.linalg.solve(jac, res)
        except np.linalg.LinAlgError:
            delta_uv = -res / k_b
        t = 1.0
        while t > 1e-6:
            trial = uv + t * delta_uv
            trial_res = residual(trial)
            if np.linalg.norm(trial_res) < norm:
                uv, res = trial, trial_res
                break
            t *= 0.5
        else:
            break
    theta = math.hypot(uv[0], uv[1])
    if not np.linalg.norm(res) < max(1e3 * tol, 1e-9) or theta > math.pi:
        raise EquilibriumError(
            f"no equilibrium found for q_actuator={q_act.tolist()} m, force={force.tolist()} N "
            f"(residual {float(np.linalg.norm(res)):.3g} N·m/rad, "
            f"theta {math.degrees(theta):.1f} deg)"
        )
    return np.array([theta, math.atan2(uv[1], uv[0]) if theta > 0.0 else 0.0])
