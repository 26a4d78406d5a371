"""``observer``: an extended Kalman filter over the configuration and the tip force.

State ``x = [u, v, F_x, F_y, F_z]``: the configuration in the coordinates
``(u, v) = θ(cos δ, sin δ)`` (rad; regular at the straight pose, where δ is undefined) and the
tip force in the base frame (N). Each sample is one predict + one update with the stacked
measurements:

1. IMU: ``w̄ = (u, v)`` projected from the tare-corrected ``R_base_tip``; noise
   ``imu_sigma_deg`` per axis.
2. CC statics as a pseudo-measurement ``0 = ∇E(w) − J_qᵀ τ(w) − J_v(w)ᵀ F`` with pull-only
   tendons ``τ_i = k·max(0, q_a,i − q_i(w))`` held at the commanded displacements; its noise
   is ``model_abs_sigma_nm``. The CC model's systematic error (the rod twin puts it at ≤ 3 %
   of the seen force, ``model_rel_sigma``) is a bias, not noise: it is added to the reported
   covariance instead, together with the residual orientation bias ``imu_bias_sigma_deg``.
3. Tendon tensions (servo Present Load), when the sample carries them: ``τ(w)`` with noise
   ``tension_sigma_n``. They measure the same tip rotation as the IMU (each tendon stretches by
   r·Δφ(L)), but do not depend on the base attitude or the IMU's heading drift.
4. A direction prior, when given: the force components perpendicular to ``d`` are zero
   (noise ``prior_sigma_n``).

Process model: w follows the commanded configuration (feed-forward of ψ_ref changes) plus a
random walk (``config_rate_sigma_rad_s``, loose: the load moves it); F is a first-order
Gauss–Markov process with stationary standard deviation ``unseen_sigma_n`` and short-term
random walk ``force_rate_sigma_n_s`` (≈0.1 s response at 100 Hz). Hence the
covariance is honest: along a force direction no measurement sees (the in-plane direction
perpendicular to J_v, the axial one at θ = 0) it stays at ``unseen_sigma_n``², never NaN.
Without a direction prior that component is a Schmidt "consider" state: the update does not
move it (only the CC model's second-order terms would couple it to the data), so the estimate
is the minimum-norm force there, like the paper's, but with an honest covariance.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from arm import ArmParams
from estimation.estimators import (
    GRAVITY_M_S2,
    GRAVITY_WORLD_NED,
    ForceEstimate,
    ForceEstimator,
    ForceSample,
    _unit,
)
from estimation.force import cc_constants, jacobian_v_uv_scalar
from estimation.force_errors import InvalidSampleError
from estimation.projection import uv_from_orientation_scalar

__all__ = ["ObserverEstimator"]


class ObserverEstimator(ForceEstimator):
    """EKF force observer (see the module docstring). Options (all SI, with defaults):
    ``imu_sigma_deg`` 0.1, ``tension_sigma_n`` 0.5, ``model_rel_sigma`` 0.03,
    ``model_abs_sigma_nm`` 2e-4, ``force_rate_sigma_n_s`` 0.02, ``unseen_sigma_n`` 2.0,
    ``config_rate_sigma_rad_s`` 1.0, ``imu_bias_sigma_deg`` 0.1,
    ``prior`` (None, "gravity", ("base"|"world", [x,y,z])),
    ``prior_sigma_n`` 1e-3, ``use_tensions`` True, ``pretension_n`` 0."""

    name = "observer"

    def __init__(self, params: ArmParams, *, tension_sigma_n: float = 0.5,
                 model_rel_sigma: float = 0.03, model_abs_sigma_nm: float = 2e-4,
                 force_rate_sigma_n_s: float = 0.02, config_rate_sigma_rad_s: float = 1.0,
                 prior: Any = None, prior_sigma_n: float = 1e-3, use_tensions: bool = True,
                 **common: Any) -> None:
        super().__init__(params, **common)
        for key, value in (("tension_sigma_n", tension_sigma_n),
                           ("model_rel_sigma", model_rel_sigma),
                           ("model_abs_sigma_nm", model_abs_sigma_nm),
                           ("config_rate_sigma_rad_s", config_rate_sigma_rad_s)):
            if not (math.isfinite(value) and value > 0.0):
                raise InvalidSampleError(f"observer option {key} must be positive, got {value}")
        for key, value in (("force_rate_sigma_n_s", force_rate_sigma_n_s),
                           ("prior_sigma_n", prior_sigma_n), ("unseen_sigma_n",
                                                              self.unseen_sigma_n)):
            if not (math.isfinite(value) and value >= 0.0):
                raise InvalidSampleError(f"observer option {key} must be finite and ≥ 0, "
                                         f"got {value}")
        self.tension_sigma_n = float(tension_sigma_n)
        self.model_rel_sigma = float(model_rel_sigma)
        self.model_abs_sigma_nm = float(model_abs_sigma_nm)
        self.force_rate_sigma = float(force_rate_sigma_n_s)
        self.config_rate_sigma = float(config_rate_sigma_rad_s)
        self.prior_sigma_n = float(prior_sigma_n)
        self.use_tensions = bool(use_tensions)
        self._prior_base: NDArray[np.float64] | None = None
        self._prior_world: NDArray[np.float64] | None = None
        self._gravity = False
        if prior is None or prior == "none":
            pass
        elif prior == "gravity":
            self._prior_world = GRAVITY_WORLD_NED.copy()
            self._gravity = True
        elif (isinstance(prior, tuple | list) and len(prior) == 2
              and prior[0] in ("base", "world")):
            v = _unit(prior[1], f"prior direction ({prior[0]})")
            if prior[0] == "base":
                self._prior_base = v
            else:
                self._prior_world = v
        else:
            raise InvalidSampleError(f"prior must be None, 'gravity', ('base', [x, y, z]) or "
                                     f"('world', [x, y, z]); got {prior!r}")
        cst = cc_constants(params)
        self._ca = np.asarray(cst.cos_alpha)
        self._sa = np.asarray(cst.sin_alpha)
        self._x = np.zeros(5)
        self._P = np.zeros((5, 5))
        self._t_prev: float | None = None
        self._w_ref_prev = np.zeros(2)

    def reset(self) -> None:
        self._t_prev = None

    @property
    def state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(x, P): the filter state [u, v, Fx, Fy, Fz] and its covariance (copies)."""
        return self._x.copy(), self._P.copy()

    def _direction(self, sample: ForceSample) -> tuple[NDArray[np.float64] | None, bool]:
        d = sample.prior_direction_base()
        if d is not None:
            return d, False
        if self._prior_base is not None:
            return self._prior_base, False
        if self._prior_world is not None:
            return sample.R_world_base.T @ self._prior_world, self._gravity
        return None, False

    def update(self, sample: ForceSample) -> ForceEstimate:
        p = self.params
        cst = cc_constants(p)
        L = cst.length_m
        r = cst.pitch_radius_m
        k = cst.tendon_n_per_m
        EI_L = cst.bending_nm_per_rad
        th_ref = float(sample.psi_ref[0])
        de_ref = float(sample.psi_ref[1])
        w_ref = np.array([th_ref * math.cos(de_ref), th_ref * math.sin(de_ref)])
        sF2 = self.unseen_sigma_n**2
        x = self._x
        P = self._P
        if self._t_prev is None:
            x[:2] = w_ref
            x[2:] = 0.0
            P[:] = 0.0
            P[0, 0] = P[1, 1] = 0.05**2
            P[2, 2] = P[3, 3] = P[4, 4] = sF2
        else:
            dt = min(max(sample.t_s - self._t_prev, 0.0), 1.0)
            a = math.exp(-0.5 * dt * self.force_rate_sigma**2 / sF2)
            x[:2] += w_ref - self._w_ref_prev
            x[2:] *= a
            P[2:, :] *= a
            P[:, 2:] *= a
            qw = self.config_rate_sigma**2 * dt
            P[0, 0] += qw
            P[1, 1] += qw
            qf = sF2 * (1.0 - a * a)
            P[2, 2] += qf
            P[3, 3] += qf
            P[4, 4] += qf
        self._t_prev = sample.t_s
        self._w_ref_prev = w_ref

        R = self.corrected_R_base_tip(sample)
        ub, vb = uv_from_orientation_scalar(R)
        u, v = float(x[0]), float(x[1])
        F = x[2:]
        q_a = self.actuator_commands(sample)
        q = r * (self._ca * u + self._sa * v)
        slack = q_a - q
        taut = slack > 0.0
        tau = k * np.where(taut, slack, 0.0)
        j00, j01, j11, j20, j21 = jacobian_v_uv_scalar(u, v, L)
        JvT_F0 = j00 * F[0] + j01 * F[1] + j20 * F[2]
        JvT_F1 = j01 * F[0] + j11 * F[1] + j21 * F[2]
        g0 = EI_L * u - r * float(tau @ self._ca) - JvT_F0
        g1 = EI_L * v - r * float(tau @ self._sa) - JvT_F1
        # ∂g/∂w: backbone + taut tendons − load geometric term (central differences of J_vᵀF).
        h = 1e-6
        jp = jacobian_v_uv_scalar(u + h, v, L)
        jm = jacobian_v_uv_scalar(u - h, v, L)
        dgu0 = ((jp[0] - jm[0]) * F[0] + (jp[1] - jm[1]) * F[1] + (jp[3] - jm[3]) * F[2]) / (2 * h)
        dgu1 = ((jp[1] - jm[1]) * F[0] + (jp[2] - jm[2]) * F[1] + (jp[4] - jm[4]) * F[2]) / (2 * h)
        jp = jacobian_v_uv_scalar(u, v + h, L)
        jm = jacobian_v_uv_scalar(u, v - h, L)
        dgv0 = ((jp[0] - jm[0]) * F[0] + (jp[1] - jm[1]) * F[1] + (jp[3] - jm[3]) * F[2]) / (2 * h)
        dgv1 = ((jp[1] - jm[1]) * F[0] + (jp[2] - jm[2]) * F[1] + (jp[4] - jm[4]) * F[2]) / (2 * h)
        ct = self._ca[taut]
        st = self._sa[taut]
        kr2 = k * r * r
        Kuu = EI_L + kr2 * float(ct @ ct) - dgu0
        Kuv = kr2 * float(ct @ st) - dgv0
        Kvu = kr2 * float(ct @ st) - dgu1
        Kvv = EI_L + kr2 * float(st @ st) - dgv1

        rows: list[list[float]] = [
            [1.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0, 0.0],
            [Kuu, Kuv, -j00, -j01, -j20],
            [Kvu, Kvv, -j01, -j11, -j21],
        ]
        innov: list[float] = [ub - u, vb - v, -g0, -g1]
        s_imu2 = self.imu_sigma_rad**2
        s_mod = self.model_abs_sigma_nm
        rdiag: list[float] = [s_imu2, s_imu2, s_mod * s_mod, s_mod * s_mod]
        tens = self.corrected_tensions(sample) if self.use_tensions else None
        if tens is not None:
            s_t2 = self.tension_sigma_n**2
            for i in range(p.n_tendons):
                if taut[i]:
                    rows.append([-k * r * self._ca[i], -k * r * self._sa[i], 0.0, 0.0, 0.0])
                else:
                    rows.append([0.0, 0.0, 0.0, 0.0, 0.0])
                innov.append(float(tens[i] - tau[i]))
                rdiag.append(s_t2)
        d, gravity = self._direction(sample)
        if d is not None:
            # Orthonormal basis of the plane perpendicular to d.
            e = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            b1 = np.cross(d, e)
            b1 /= np.linalg.norm(b1)
            b2 = np.cross(d, b1)
            for b in (b1, b2):
                rows.append([0.0, 0.0, float(b[0]), float(b[1]), float(b[2])])
                innov.append(-float(b @ F))
                rdiag.append(self.prior_sigma_n**2)
        H = np.array(rows)
        PHt = P @ H.T
        S = H @ PHt
        S[np.diag_indices_from(S)] += rdiag
        try:
            Kg = np.linalg.solve(S, PHt.T).T
        except np.linalg.LinAlgError:
            return self._invalid(sample, "singular innovation covariance")
        if d is None:
            # Schmidt ("consider") update for the force direction the CC statics cannot see,
            # n ⟂ range(J_v): only the model's second-order terms couple it to the data, and
            # they are not trusted, so it is not updated (estimate stays, variance stays).
            n = np.cross((j00, j01, j20), (j01, j11, j21))
            nn = float(n @ n)
            if nn > 0.0:
                n /= math.sqrt(nn)
                Kg[2:, :] -= np.outer(n, n @ Kg[2:, :])
        x += Kg @ np.asarray(innov)
        IKH = np.eye(5) - Kg @ H
        P[:] = IKH @ P @ IKH.T + (Kg * rdiag) @ Kg.T
        P[:] = 0.5 * (P + P.T)
        if not (np.isfinite(x).all() and np.isfinite(P).all()):
            self._t_prev = None
            return self._invalid(sample, "filter diverged; re-initialised")
        theta_bar = math.hypot(ub, vb)
        psi_bar = np.array([theta_bar, math.atan2(vb, ub)])
        force = x[2:].copy()
        mass = float(force @ d) / GRAVITY_M_S2 if (gravity and d is not None) else None
        # Systematic errors the filter's white-noise model averages away are added to the
        # reported covariance: the CC model's relative error on the seen force, and the
        # residual orientation bias after tare (heading drift, tare error) mapped through
        # F = J_v(J_vᵀJ_v)⁻¹K_w Δw.
        J = np.array([[j00, j01], [j01, j11], [j20, j21]])
        JtJ = J.T @ J
        det = JtJ[0, 0] * JtJ[1, 1] - JtJ[0, 1] * JtJ[1, 0]
        cov = P[2:, 2:].copy()
        if det > 1e-18:
            JtJ_inv = np.array([[JtJ[1, 1], -JtJ[0, 1]], [-JtJ[1, 0], JtJ[0, 0]]]) / det
            pinvT = J @ JtJ_inv  # (J_vᵀ)⁺
            f_seen = pinvT @ (J.T @ force)
            G = pinvT @ np.array([[Kuu, Kuv], [Kvu, Kvv]])
            cov += (self.model_rel_sigma**2) * np.outer(f_seen, f_seen)
            cov += self.imu_bias_sigma_rad**2 * (G @ G.T)
        return ForceEstimate(sample.t_s, force, cov, True, psi_bar, load_mass_kg=mass)

    def _invalid(self, sample: ForceSample, why: str) -> ForceEstimate:
        return ForceEstimate(sample.t_s, np.zeros(3), self.unseen_sigma_n**2 * np.eye(3), False,
                             np.zeros(2), reason=why)
