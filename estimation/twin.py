"""Validation twin: a Kirchhoff rod (inextensible, unshearable elastica) for the NiTi backbone,
with the tendons as pull-only members held at the lengths the servos command.

This is deliberately *not* the constant-curvature (CC) model the estimators use. The rod's
curvature varies along its length under a tip load (it can even turn S-shaped); the CC model
is only used, as the app's controller would use it, to compute the servo commands that hold
a configuration when unloaded.

Scope: :class:`RodTwin` is solved in the bending plane (the paper's experiment loads the tip
in the x_b–z_b plane, "parallel to the bending plane"), so a tip force must lie in the plane
of δ; :class:`RodTwin3D` takes a tip force in any direction (bending about both axes and
torsion) and agrees with the planar twin to solver precision for in-plane loads.
Bending-plane coordinates: x' along RotZ(δ)·x_b, z along the backbone at the base; the
tangent angle φ(s) is measured from z towards x'.

Equations (s ∈ [0, L], EI = E_pI_p):
    x' = sin φ,  z' = cos φ,  φ' = m/EI,  m' = −cos φ·F_x' + sin φ·F_z
    x(0) = z(0) = φ(0) = 0,   m(L) = Σ_i d_i T_i,   T_i = k·max(0, q_a,i − d_i φ(L))
where m is the bending moment (positive bends towards +x'), d_i = r cos(α_i − δ) the in-plane
offset of tendon i, k = E_T A / L_t and q_a,i the servo's commanded tendon displacement. A
tendon routed parallel to the backbone shortens by exactly d_i·φ(L) (∫(1 − d_i κ) ds), and its
tension adds the constant moment d_i T_i to every cross-section; the tip force adds the moment
of F about the cross-section. Out-of-plane tendons (d_i = 0) carry no in-plane load. Solved
with ``scipy.integrate.solve_bvp`` from the CC arc as the initial guess.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_bvp

from arm import ArmParams
from continuum_payload.errors import PayloadOperationError
from estimation.force import (
    holding_tensions_uv,
    tendon_alphas,
    tendon_displacements_uv,
    tip_rotation_uv,
)
from estimation.force_errors import EstimationError, InvalidSampleError

__all__ = ["RodSolution", "RodTwin", "RodTwin3D", "TwinSolveError", "rot_y", "rot_z"]


class TwinSolveError(EstimationError, PayloadOperationError):
    """The rod boundary-value problem did not converge (load too large for the arm?)."""


def rot_z(a: float) -> NDArray[np.float64]:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(a: float) -> NDArray[np.float64]:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True, slots=True)
class RodSolution:
    """One equilibrium of the twin.

    Attributes:
        s_m: arc-length nodes (m), shape (N,).
        points_base_m: backbone points in the base frame (m), shape (N, 3).
        tip_angle_rad: φ(L), the tip's rotation in the bending plane (rad; may be < 0).
        R_base_tip: tip orientation in the base frame, RotZ(δ)·RotY(φ_L)·RotZ(−δ).
        tip_position_base_m: (3,) m.
        tensions_n: tendon tensions (N), shape (n,).
        moment_nm: bending moment along the rod (N·m), shape (N,).
    """

    s_m: NDArray[np.float64]
    points_base_m: NDArray[np.float64]
    tip_angle_rad: float
    R_base_tip: NDArray[np.float64]
    tip_position_base_m: NDArray[np.float64]
    tensions_n: NDArray[np.float64]
    moment_nm: NDArray[np.float64]


class RodTwin:
    """The rod twin of one arm: ``solve(psi_cmd, tip_force_base_n)``.

    Args:
        params: the arm (backbone, tendons) — the same physical constants the estimators use.
        pretension_n: extra tension the controller adds to every tendon when holding a pose.
        n_nodes: mesh nodes of the initial guess.
    """

    def __init__(self, params: ArmParams, *, pretension_n: float = 0.0, n_nodes: int = 41,
                 tol: float = 1e-9) -> None:
        if not (math.isfinite(pretension_n) and pretension_n >= 0.0):
            raise InvalidSampleError(f"pretension_n must be finite and ≥ 0, got {pretension_n}")
        self.params = params
        self.pretension_n = float(pretension_n)
        self.n_nodes = int(n_nodes)
        self.tol = float(tol)

    def actuator_commands(self, psi_cmd: ArrayLike) -> NDArray[np.float64]:
        """Servo-commanded tendon displacements q_a (m) that hold ``psi_cmd`` unloaded, as the
        app's controller computes them: q(ψ) + τ_hold/k with the smallest holding tensions."""
        theta, delta = (float(x) for x in np.asarray(psi_cmd, dtype=float))
        w = np.array([theta * math.cos(delta), theta * math.sin(delta)])
        tau = holding_tensions_uv(w, self.params, self.pretension_n)
        return tendon_displacements_uv(w, self.params) + tau / self.params.tendon_stiffness_n_per_m

    def solve(self, psi_cmd: ArrayLike, tip_force_base_n: ArrayLike = (0.0, 0.0, 0.0),
              *, q_actuator_m: ArrayLike | None = None) -> RodSolution:
        """Equilibrium of the rod with the servos holding ``psi_cmd`` and a tip force (N, base
        frame) that lies in the bending plane of δ."""
        p = self.params
        psi = np.asarray(psi_cmd, dtype=float)
        if psi.shape != (2,) or not np.isfinite(psi).all():
            raise InvalidSampleError(f"psi_cmd must be a finite [theta_rad, delta_rad], got {psi}")
        theta_cmd, delta = float(psi[0]), float(psi[1])
        F = np.asarray(tip_force_base_n, dtype=float)
        if F.shape != (3,) or not np.isfinite(F).all():
            raise InvalidSampleError(f"tip force must be a finite (3,) vector in N, got {F}")
        F_plane = rot_z(-delta) @ F
        if abs(F_plane[1]) > 1e-9 + 1e-6 * float(np.linalg.norm(F)):
            raise InvalidSampleError(
                f"the rod twin is planar: the tip force must lie in the bending plane δ = "
                f"{math.degrees(delta):.1f}°, but it has {F_plane[1]:.3g} N across it"
            )
        fx, fz = float(F_plane[0]), float(F_plane[2])
        q_a = (self.actuator_commands(psi) if q_actuator_m is None
               else np.asarray(q_actuator_m, dtype=float))
        alphas = np.array(tendon_alphas(p))
        d = p.pitch_radius_m * np.cos(alphas - delta)
        k = p.tendon_stiffness_n_per_m
        EI = p.backbone_modulus_pa * p.backbone_inertia_m4
        L = p.length_m

        def tensions(phi_L: float) -> NDArray[np.float64]:
            return k * np.maximum(0.0, q_a - d * phi_L)

        def rhs(_s: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
            phi = y[2]
            return np.vstack([np.sin(phi), np.cos(phi), y[3] / EI,
                              -np.cos(phi) * fx + np.sin(phi) * fz])

        def bc(ya: NDArray[np.float64], yb: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.array([ya[0], ya[1], ya[2], yb[3] - float(d @ tensions(float(yb[2])))])

        s = np.linspace(0.0, L, self.n_nodes)
        # Initial guess: the unloaded CC arc (tip angle θ_cmd), plus the small-load moment.
        phi0 = theta_cmd * s / L
        if theta_cmd > 1e-9:
            rho = L / theta_cmd
            x0 = rho * (1.0 - np.cos(phi0))
            z0 = rho * np.sin(phi0)
        else:
            x0 = np.zeros_like(s)
            z0 = s.copy()
        m0 = EI * theta_cmd / L + (z0[-1] - z0) * fx - (x0[-1] - x0) * fz
        y0 = np.vstack([x0, z0, phi0, m0])
        sol = solve_bvp(rhs, bc, s, y0, tol=self.tol, max_nodes=20000)
        if not sol.success:
            raise TwinSolveError(f"rod twin did not converge at ψ = {psi}, F = {F}: "
                                 f"{sol.message}")
        s_fine = np.linspace(0.0, L, 201)
        y = sol.sol(s_fine)
        phi_L = float(y[2, -1])
        R_plane = rot_z(delta)
        pts = (R_plane @ np.vstack([y[0], np.zeros_like(y[0]), y[1]])).T
        return RodSolution(
            s_m=s_fine,
            points_base_m=pts,
            tip_angle_rad=phi_L,
            R_base_tip=rot_z(delta) @ rot_y(phi_L) @ rot_z(-delta),
            tip_position_base_m=pts[-1].copy(),
            tensions_n=tensions(phi_L),
            moment_nm=y[3].copy(),
        )


class RodTwin3D:
    """The same rod in 3-D: a Kirchhoff rod (bending EI about both axes, torsion GJ with
    G = E/(2(1+ν)), J = 2I) with the tendons as pull-only members, for tip forces in any
    direction. Each tendon is routed parallel to the backbone at its body-frame offset r_i;
    its tension adds the body moment ``T_i·(−r_iy, r_ix, 0)`` to every cross-section and its
    pulled-in displacement is ``q_i = ∫ (u_y r_ix − u_x r_iy − u_z² r_i²/2) ds``; under twist
    u_z a tendon winds into a helix, which lengthens it (the u_z² term) and adds the torsional
    stiffness ``Σ T_i r_i²`` to GJ (first order in the twist).

    State along s: p (3), R (9), q (n); unknown parameters: p(L) (3) and q(L) (n); the body
    moment is ``Rᵀ[(p(L) − p) × F] + Σ T_i(q_i(L))·(−r_iy, r_ix, 0)``. In the bending plane it
    reduces exactly to :class:`RodTwin`.
    """

    def __init__(self, params: ArmParams, *, pretension_n: float = 0.0,
                 poisson_ratio: float = 0.33, n_nodes: int = 41, tol: float = 1e-8) -> None:
        self._planar = RodTwin(params, pretension_n=pretension_n, n_nodes=n_nodes, tol=tol)
        if not 0.0 <= poisson_ratio < 0.5:
            raise InvalidSampleError(f"poisson_ratio must be in [0, 0.5), got {poisson_ratio}")
        self.params = params
        self.pretension_n = float(pretension_n)
        self.poisson_ratio = float(poisson_ratio)
        self.n_nodes = int(n_nodes)
        self.tol = float(tol)

    def actuator_commands(self, psi_cmd: ArrayLike) -> NDArray[np.float64]:
        return self._planar.actuator_commands(psi_cmd)

    def solve(self, psi_cmd: ArrayLike, tip_force_base_n: ArrayLike = (0.0, 0.0, 0.0),
              *, q_actuator_m: ArrayLike | None = None) -> RodSolution:
        p = self.params
        psi = np.asarray(psi_cmd, dtype=float)
        if psi.shape != (2,) or not np.isfinite(psi).all():
            raise InvalidSampleError(f"psi_cmd must be a finite [theta_rad, delta_rad], got {psi}")
        F = np.asarray(tip_force_base_n, dtype=float)
        if F.shape != (3,) or not np.isfinite(F).all():
            raise InvalidSampleError(f"tip force must be a finite (3,) vector in N, got {F}")
        q_a = (self.actuator_commands(psi) if q_actuator_m is None
               else np.asarray(q_actuator_m, dtype=float))
        alphas = np.array(tendon_alphas(p))
        rx = p.pitch_radius_m * np.cos(alphas)
        ry = p.pitch_radius_m * np.sin(alphas)
        r2 = rx * rx + ry * ry
        k = p.tendon_stiffness_n_per_m
        EI = p.backbone_modulus_pa * p.backbone_inertia_m4
        GJ = p.backbone_modulus_pa / (2.0 * (1.0 + self.poisson_ratio)) * 2.0 \
            * p.backbone_inertia_m4
        L = p.length_m

        def rhs(_s: NDArray[np.float64], y: NDArray[np.float64],
                par: NDArray[np.float64]) -> NDArray[np.float64]:
            pos = y[0:3]
            R = y[3:12].reshape(3, 3, -1)  # R[i, j, node]
            T = k * np.maximum(0.0, q_a - par[3:])
            arm = par[0:3, None] - pos
            mw = np.cross(arm.T, F).T  # world-frame moment of F, (3, m)
            mb = np.einsum("jim,jm->im", R, mw)  # Rᵀ m
            mb[0] += float(T @ -ry)
            mb[1] += float(T @ rx)
            # Tendons under tension also resist twist (each becomes a helix): +Σ T_i r_i².
            ux, uy, uz = mb[0] / EI, mb[1] / EI, mb[2] / (GJ + float(T @ r2))
            dpos = R[:, 2, :]
            # R' = R û : columns c_x' = uz c_y − uy c_z, c_y' = ux c_z − uz c_x,
            # c_z' = uy c_x − ux c_y.
            cx, cy, cz = R[:, 0, :], R[:, 1, :], R[:, 2, :]
            dR = np.empty_like(R)
            dR[:, 0, :] = uz * cy - uy * cz
            dR[:, 1, :] = ux * cz - uz * cx
            dR[:, 2, :] = uy * cx - ux * cy
            dq = (uy[None, :] * rx[:, None] - ux[None, :] * ry[:, None]
                  - 0.5 * (uz * uz)[None, :] * r2[:, None])
            return np.vstack([dpos, dR.reshape(9, -1), dq])

        def bc(ya: NDArray[np.float64], yb: NDArray[np.float64],
               par: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.concatenate([ya[0:3], ya[3:12] - np.eye(3).ravel(), ya[12:],
                                   yb[0:3] - par[0:3], yb[12:] - par[3:]])

        theta, delta = float(psi[0]), float(psi[1])
        s = np.linspace(0.0, L, self.n_nodes)
        frac = s / L
        w_s = np.stack([theta * math.cos(delta) * frac, theta * math.sin(delta) * frac], -1)
        pos0 = np.stack([_arc_point(theta * f, delta, L * f) for f in frac])
        R0 = tip_rotation_uv(w_s)
        q0 = tendon_displacements_uv(w_s, p)
        y0 = np.vstack([pos0.T, R0.reshape(-1, 9).T, q0.T])
        par0 = np.concatenate([pos0[-1], q0[-1]])
        sol = solve_bvp(rhs, bc, s, y0, p=par0, tol=self.tol, max_nodes=20000)
        if not sol.success:
            raise TwinSolveError(f"3-D rod twin did not converge at ψ = {psi}, F = {F}: "
                                 f"{sol.message}")
        s_fine = np.linspace(0.0, L, 201)
        y = sol.sol(s_fine)
        R_tip = y[3:12, -1].reshape(3, 3)
        T = k * np.maximum(0.0, q_a - sol.p[3:])
        pts = y[0:3].T.copy()
        # Bending moment magnitude along the rod (world frame), for inspection.
        arm = sol.p[0:3, None] - y[0:3]
        mw = np.cross(arm.T, F)
        tip_angle = math.atan2(math.hypot(R_tip[0, 2], R_tip[1, 2]), R_tip[2, 2])
        return RodSolution(s_m=s_fine, points_base_m=pts, tip_angle_rad=tip_angle,
                           R_base_tip=R_tip, tip_position_base_m=pts[-1].copy(),
                           tensions_n=T, moment_nm=np.linalg.norm(mw, axis=1))


def _arc_point(theta: float, delta: float, length: float) -> NDArray[np.float64]:
    if length <= 0.0:
        return np.zeros(3)
    if abs(theta) < 1e-9:
        return np.array([0.0, 0.0, length])
    rho = length / theta
    return np.array([math.cos(delta) * rho * (1 - math.cos(theta)),
                     math.sin(delta) * rho * (1 - math.cos(theta)), rho * math.sin(theta)])
