"""Configuration-space and task-space stiffness of one segment.

``K_ψ = H_ψ − [∂J_qψᵀ/∂ψ]·τ + J_qψᵀ·K_q·J_qψ`` (N·m/rad), with ``H_ψ = diag(E_p I_p/L, 0)`` and
``K_q = diag(k·taut_i)``, ``k = E_T·A/L_t``.

**The sign of the tendon term.** The paper prints ``− J_qᵀ K_q J_q``. With its own numbers
(H_θθ = 91.8 N·mm/rad, J_qᵀK_qJ_q = 2r²k·diag(1, θ²) = diag(802, 802·θ²) N·mm/rad) that makes
K_ψ negative definite at every test pose, which no stable arm has. The statics come from the
energy ``U(ψ) = E(ψ) + Σ (k/2)(q_act,i − q_i(ψ))²``: its gradient
``∇E − J_qᵀ τ`` (τ_i = k(q_act,i − q_i)) reproduces the paper's equilibrium, and its Hessian is

    ∂²U/∂ψ² = H_ψ − Σ_i τ_i ∂²q_i/∂ψ² + J_qᵀ K_q J_q,

because ∂τ_i/∂ψ = −k ∂q_i/∂ψ. The tendon term is the Hessian of a positive quadratic energy,
so it is positive whatever the sign convention chosen for q and τ. Tendons only pull: a slack
tendon (``taut_i = False``) stores no energy and drops out of K_q.

With β = 2π/n, q_i is linear in θ, so the active term ``[∂J_qᵀ/∂ψ]τ`` has a zero θθ entry:
it changes K_θδ and K_δδ only (by θ²·E_pI_p/L on K_δδ at the unloaded equilibrium).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from arm._arrays import as_vectors, split_psi
from arm.errors import InvalidConfigurationError
from arm.kinematics import DEFAULT_PARAMS, _tendon_trig, jacobian_v, tendon_trig
from arm.params import ArmParams

_TAUT_LIMIT_THETA = 1e-9


def _tension_inputs(
    params: ArmParams, tensions: Any | None, taut: Any | None
) -> tuple[np.ndarray | None, np.ndarray]:
    n = params.n_tendons
    tau = None
    if tensions is not None:
        tau, _ = as_vectors(tensions, n, "tensions", "N")
        if np.any(tau < 0.0):
            raise InvalidConfigurationError(
                "tensions must be >= 0 N: tendons only pull (a slack tendon has tension 0)"
            )
    if taut is None:
        mask = np.ones(n, dtype=bool) if tau is None else tau > 0.0
    else:
        mask = np.asarray(taut, dtype=bool)
        if mask.ndim == 0 or mask.shape[-1] != n:
            raise InvalidConfigurationError(
                f"taut must be a boolean mask of shape (..., {n}), got shape {mask.shape}"
            )
    return tau, mask


def _passive_entries(
    theta: float, cos_i: list[float], sin_i: list[float], params: ArmParams
) -> tuple[float, ...]:
    """K_ψ for one configuration with τ = 0 and every tendon taut, as plain floats (the fast
    path of the 400 Hz loop); ``cos_i``/``sin_i`` are cos/sin(δ + φ_i)."""
    r = params.pitch_radius_m
    kr2 = params.tendon_stiffness_n_per_m * r * r
    s_cc = s_cs = s_ss = 0.0
    for ci, si in zip(cos_i, sin_i, strict=True):
        s_cc += ci * ci
        s_cs += ci * si
        s_ss += si * si
    k_td = -kr2 * theta * s_cs
    return (
        params.bending_stiffness_nm_per_rad + kr2 * s_cc,
        k_td,
        k_td,
        kr2 * theta * theta * s_ss,
    )


def configuration_stiffness(
    psi: Any,
    params: ArmParams = DEFAULT_PARAMS,
    tensions: Any | None = None,
    taut: Any | None = None,
) -> np.ndarray:
    """``K_ψ`` (N·m/rad), shape ``(..., 2, 2)``, symmetric.

    Args:
        psi: configuration ``[theta_rad, delta_rad]`` or ``(..., 2)``.
        tensions: tendon tensions τ (N, ``(..., n)``, ≥ 0) for the active term. ``None`` is the
            paper's simplification τ = 0 (no active term).
        taut: which tendons are taut (bool ``(..., n)``). Default: all when ``tensions`` is
            ``None`` (the paper's K_q), else ``tensions > 0``.
    """
    theta, delta, scalar = split_psi(psi)
    r = params.pitch_radius_m
    k = params.tendon_stiffness_n_per_m
    k_b = params.bending_stiffness_nm_per_rad
    if scalar and tensions is None and taut is None:
        cos_i, sin_i = _tendon_trig(delta, params)
        return np.array(_passive_entries(theta, cos_i, sin_i, params)).reshape(2, 2)
    tau, mask = _tension_inputs(params, tensions, taut)
    theta = np.asarray(theta, dtype=float)[..., None]
    ci, si = tendon_trig(delta, params)
    kq = k * mask
    k_tt = k_b + r * r * np.sum(kq * ci * ci, axis=-1)
    k_td = -r * r * theta[..., 0] * np.sum(kq * ci * si, axis=-1)
    k_dd = r * r * theta[..., 0] ** 2 * np.sum(kq * si * si, axis=-1)
    if tau is not None:
        # −[∂J_qᵀ/∂ψ]τ: ∂²q_i/∂θ∂δ = −r sin(δ+φ_i), ∂²q_i/∂δ² = −r θ cos(δ+φ_i).
        k_td = k_td + r * np.sum(si * tau, axis=-1)
        k_dd = k_dd + r * theta[..., 0] * np.sum(ci * tau, axis=-1)
    k_tt, k_td, k_dd = np.broadcast_arrays(k_tt, k_td, k_dd)
    out = np.stack([k_tt, k_td, k_td, k_dd], axis=-1)
    return out.reshape((*k_tt.shape, 2, 2))


def _pinv_jv_t(psi: np.ndarray, params: ArmParams) -> np.ndarray:
    return np.linalg.pinv(np.swapaxes(jacobian_v(psi, params), -1, -2))


def task_stiffness(
    psi: Any,
    params: ArmParams = DEFAULT_PARAMS,
    tensions: Any | None = None,
    taut: Any | None = None,
    force_base: Any | None = None,
) -> np.ndarray:
    """The paper's task-space stiffness ``K_X = ∂F_ext/∂p`` (N/m), shape ``(..., 3, 3)``:

        K_X = [∂(J_vᵀ)⁺/∂ψ]·F*·J_v⁺ + (J_vᵀ)⁺·K_ψ·J_v⁺,   F* = J_vᵀ·F_ext.

    The first term vanishes without a tip force (``force_base``, N, base frame); when one is
    given, the derivative of the pseudo-inverse is taken by central differences (step 1e-6 rad)
    of the analytic J_v. K_X has rank ≤ 2: the segment has two degrees of freedom, so there is
    no stiffness along the direction it cannot move (the axial direction of an inextensible
    backbone). Constant curvature overstates translational stiffness under load (docs/model.md).
    """
    theta, delta, _ = split_psi(psi)
    psi_arr = np.stack(np.broadcast_arrays(np.asarray(theta, float), np.asarray(delta, float)), -1)
    k_psi = configuration_stiffness(psi_arr, params, tensions, taut)
    jv = jacobian_v(psi_arr, params)
    jv_pinv = np.linalg.pinv(jv)
    jvt_pinv = np.linalg.pinv(np.swapaxes(jv, -1, -2))
    k_x = jvt_pinv @ k_psi @ jv_pinv
    if force_base is not None:
        force, _ = as_vectors(force_base, 3, "force_base", "N")
        f_star = np.einsum("...ij,...i->...j", jv, force)
        h = 1e-6
        cols = []
        for axis in range(2):
            step = np.zeros(2)
            step[axis] = h
            lo = psi_arr - step if axis == 1 else psi_arr - step * (psi_arr[..., :1] >= h)
            hi = psi_arr + step
            spacing = (hi - lo)[..., axis][..., None, None]
            d_pinv = (_pinv_jv_t(hi, params) - _pinv_jv_t(lo, params)) / spacing
            cols.append(np.einsum("...ij,...j->...i", d_pinv, f_star))
        k_x = k_x + np.stack(cols, axis=-1) @ jv_pinv
    return k_x


def task_compliance(
    psi: Any,
    params: ArmParams = DEFAULT_PARAMS,
    tensions: Any | None = None,
    taut: Any | None = None,
) -> np.ndarray:
    """Tip translational compliance ``C = J_v K_ψ⁻¹ J_vᵀ`` (m/N), shape ``(..., 3, 3)``:
    ``dp = C·dF`` for a small tip force. Evaluated in the scaled coordinates (dθ, θ·dδ) so it
    stays finite at the straight pose; at θ = 0 with tensions given, the tensions are taken to
    be at the unloaded equilibrium (active term → E_pI_p/L in the scaled δδ entry).
    """
    theta, delta, _ = split_psi(psi)
    theta = np.asarray(theta, dtype=float)
    delta = np.asarray(delta, dtype=float)
    tau, mask = _tension_inputs(params, tensions, taut)
    r = params.pitch_radius_m
    k = params.tendon_stiffness_n_per_m
    k_b = params.bending_stiffness_nm_per_rad
    ci, si = tendon_trig(delta, params)
    kq = k * mask
    kt_tt = k_b + r * r * np.sum(kq * ci * ci, axis=-1)
    kt_td = -r * r * np.sum(kq * ci * si, axis=-1)
    kt_dd = r * r * np.sum(kq * si * si, axis=-1)
    if tau is not None:
        regular = theta > _TAUT_LIMIT_THETA
        safe = np.where(regular, theta, 1.0)
        kt_td = kt_td + np.where(regular, r * np.sum(si * tau, axis=-1) / safe, 0.0)
        kt_dd = kt_dd + np.where(regular, r * np.sum(ci * tau, axis=-1) / safe, k_b)
    kt_tt, kt_td, kt_dd = np.broadcast_arrays(kt_tt, kt_td, kt_dd)
    k_scaled = np.stack([kt_tt, kt_td, kt_td, kt_dd], -1).reshape((*kt_tt.shape, 2, 2))
    from arm.kinematics import jacobian_delta_over_theta

    psi_arr = np.stack([theta, delta], axis=-1)
    j_scaled = np.stack(
        [
            jacobian_v(psi_arr, params)[..., :, 0],
            jacobian_delta_over_theta(psi_arr, params)[..., :3],
        ],
        axis=-1,
    )
    return j_scaled @ np.linalg.solve(k_scaled, np.swapaxes(j_scaled, -1, -2))
