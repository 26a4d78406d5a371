"""Constant-curvature kinematics of one segment (Zhang, Zhao, Wang; see docs/model.md).

Frames: the base frame {b} has z_b along the straight backbone (from base to tip) and x_b
towards tendon 0. The tip (end disk) frame {g} is ``T_b_g = RotZ(δ)·[RotY(θ), p]·RotZ(−δ)``:
a rotation by θ about the axis (−sin δ, cos δ, 0). Configuration ``psi = [theta_rad,
delta_rad]`` with θ ≥ 0; every function accepts one pair (fast scalar path) or an array of
shape ``(..., 2)`` and broadcasts. Lengths in m, angles in rad.

Tendon displacement convention: ``q_i > 0`` means tendon i is pulled in (shortened) by q_i
metres relative to the straight pose, ``q_i = r·θ·cos(δ + φ_i)`` with ``φ_i = phase + i·β``,
β = 2π/n — the paper's equation (its tendon i sits at angle −φ_i from x_b, i.e. the paper
numbers tendons clockwise seen from above). For the paper's arm (n = 4, phase 0): tendon 0 on
+x_b, tendon 1 on −y_b, tendon 2 on −x_b, tendon 3 on +y_b.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from arm import _curvature as cv
from arm._arrays import as_vectors, assemble, split_psi
from arm.errors import InvalidConfigurationError, OutOfWorkspaceError, UnreachableError
from arm.params import ArmParams

DEFAULT_PARAMS = ArmParams()


def tendon_angles(params: ArmParams = DEFAULT_PARAMS) -> np.ndarray:
    """Angles ``φ_i = phase + i·β`` entering ``q_i = r·θ·cos(δ + φ_i)`` (rad), shape (n,)."""
    return np.array(_tendon_angle_list(params))


@functools.lru_cache(maxsize=64)
def _tendon_angle_list(params: ArmParams) -> tuple[float, ...]:
    beta = params.tendon_spacing_rad
    return tuple(params.tendon_phase_rad + beta * i for i in range(params.n_tendons))


@functools.lru_cache(maxsize=64)
def _tendon_angle_trig(params: ArmParams) -> tuple[tuple[float, float], ...]:
    """(cos φ_i, sin φ_i), with round-off below 1e-15 snapped to 0 so that antagonistic
    tendons cancel exactly (cos(π/2) is 6e-17 in floating point)."""

    def snap(x: float) -> float:
        return 0.0 if abs(x) < 1e-15 else x

    return tuple((snap(math.cos(phi)), snap(math.sin(phi))) for phi in _tendon_angle_list(params))


def tendon_trig(delta: Any, params: ArmParams = DEFAULT_PARAMS) -> tuple[np.ndarray, np.ndarray]:
    """cos(δ + φ_i) and sin(δ + φ_i), each shape ``(..., n)``, by angle addition."""
    pairs = np.array(_tendon_angle_trig(params))
    c = np.cos(np.asarray(delta, dtype=float))[..., None]
    s = np.sin(np.asarray(delta, dtype=float))[..., None]
    return c * pairs[:, 0] - s * pairs[:, 1], s * pairs[:, 0] + c * pairs[:, 1]


def _tendon_trig(delta: float, params: ArmParams) -> tuple[list[float], list[float]]:
    """cos(δ + φ_i) and sin(δ + φ_i) for every tendon, as floats (by angle addition)."""
    c, s = math.cos(delta), math.sin(delta)
    pairs = _tendon_angle_trig(params)
    return [c * cp - s * sp for cp, sp in pairs], [s * cp + c * sp for cp, sp in pairs]


def _jq_entries(theta: float, cos_i: list[float], sin_i: list[float], r: float) -> list[float]:
    rows: list[float] = []
    for ci, si in zip(cos_i, sin_i, strict=True):
        rows += (r * ci, -r * theta * si)
    return rows


def _transform_entries(c: Any, s: Any, sin_t: Any, cos_t: Any, v: Any, la: Any, lb: Any) -> tuple:
    """Row-major entries of T_b_g from cos δ, sin δ, sin θ, cos θ, 1 − cos θ, L·a(θ), L·b(θ)."""
    vsc = v * s * c
    return (
        1.0 - v * c * c, -vsc, sin_t * c, la * c,
        -vsc, 1.0 - v * s * s, sin_t * s, la * s,
        -sin_t * c, -sin_t * s, cos_t, lb,
        0.0, 0.0, 0.0, 1.0,
    )  # fmt: skip


def _jv_entries(c: Any, s: Any, la: Any, da: Any, db: Any) -> tuple:
    """Row-major entries of J_vψ from cos δ, sin δ, L·a(θ), L·a'(θ), L·b'(θ)."""
    return (c * da, -s * la, s * da, c * la, db, 0.0)


def tip_transform(psi: Any, params: ArmParams = DEFAULT_PARAMS) -> np.ndarray:
    """Homogeneous transform ``T_b_g`` of the tip in the base frame, shape ``(..., 4, 4)`` (m)."""
    theta, delta, scalar = split_psi(psi)
    ns = cv.SCALAR if scalar else cv.ARRAY
    length = params.length_m
    entries = _transform_entries(
        ns.cos(delta), ns.sin(delta), ns.sin(theta), ns.cos(theta),
        cv.one_minus_cos(theta, ns), length * cv.arc_x(theta, ns), length * cv.arc_z(theta, ns),
    )  # fmt: skip
    return assemble(entries, 4, 4, scalar)


def tip_rotation(psi: Any, params: ArmParams = DEFAULT_PARAMS) -> np.ndarray:
    """Rotation ``R_b_g`` of the tip in the base frame, shape ``(..., 3, 3)``."""
    return tip_transform(psi, params)[..., :3, :3]


def tip_position(psi: Any, params: ArmParams = DEFAULT_PARAMS) -> np.ndarray:
    """Tip position ``p_b_g`` in the base frame (m), shape ``(..., 3)``."""
    theta, delta, scalar = split_psi(psi)
    ns = cv.SCALAR if scalar else cv.ARRAY
    la = params.length_m * cv.arc_x(theta, ns)
    lb = params.length_m * cv.arc_z(theta, ns)
    return assemble((la * ns.cos(delta), la * ns.sin(delta), lb), 1, 3, scalar).reshape(
        (*np.shape(theta), 3)
    )


def backbone_points(psi: Any, params: ArmParams = DEFAULT_PARAMS, n_points: int = 21) -> np.ndarray:
    """Points along the backbone from base (s = 0) to tip (s = L) in the base frame (m),
    shape ``(..., n_points, 3)``; for drawing."""
    if n_points < 2:
        raise InvalidConfigurationError(f"n_points must be at least 2, got {n_points}")
    theta, delta, _ = split_psi(psi)
    theta = np.asarray(theta, dtype=float)[..., None]
    delta = np.asarray(delta, dtype=float)[..., None]
    s = np.linspace(0.0, params.length_m, n_points)
    theta_s = theta * s / params.length_m
    a = s * cv.arc_x(theta_s, cv.ARRAY)
    b = s * cv.arc_z(theta_s, cv.ARRAY)
    return np.stack(np.broadcast_arrays(a * np.cos(delta), a * np.sin(delta), b), axis=-1)


def tendon_displacements(psi: Any, params: ArmParams = DEFAULT_PARAMS) -> np.ndarray:
    """Tendon displacements ``q_i = r·θ·cos(δ + φ_i)`` (m, > 0 pulled in), shape ``(..., n)``."""
    theta, delta, _ = split_psi(psi)
    cos_i, _ = tendon_trig(delta, params)
    return params.pitch_radius_m * np.asarray(theta, dtype=float)[..., None] * cos_i


def configuration_from_tendons(
    q: Any, params: ArmParams = DEFAULT_PARAMS
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares configuration from tendon displacements.

    ``q`` (m, shape ``(..., n)``) is linear in the regular coordinates ``u = θ cos δ``,
    ``v = θ sin δ``: ``q_i = r (u cos φ_i − v sin φ_i)``. Returns ``(psi, residual_m)`` where
    ``residual_m`` is the RMS of what the fit cannot explain (a common-mode offset, stretch,
    slack): a consistency figure. At θ = 0 the returned δ is 0.
    """
    arr, single = as_vectors(q, params.n_tendons, "q (tendon displacements)", "m")
    if single:
        return _configuration_from_tendons_one(arr.tolist(), params)
    phi = tendon_angles(params)
    # Columns of M are orthogonal with norm² n/2 (equally spaced angles): pinv = 2/(n r) Mᵀ.
    m = np.stack([np.cos(phi), -np.sin(phi)], axis=-1)  # (n, 2)
    uv = (2.0 / (params.n_tendons * params.pitch_radius_m)) * (arr @ m)
    fit = params.pitch_radius_m * (uv @ m.T)
    residual = np.sqrt(np.mean((arr - fit) ** 2, axis=-1))
    theta = np.hypot(uv[..., 0], uv[..., 1])
    delta = np.arctan2(uv[..., 1], uv[..., 0])
    return np.stack([theta, delta], axis=-1), residual


def _configuration_from_tendons_one(
    q: list[float], params: ArmParams
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`configuration_from_tendons` for one vector, in floats (the controller's per-tick
    path; the same formulas, tested against the batch path)."""
    pairs = _tendon_angle_trig(params)
    r = params.pitch_radius_m
    k = 2.0 / (params.n_tendons * r)
    u = k * math.fsum(qi * cp for qi, (cp, _sp) in zip(q, pairs, strict=True))
    v = -k * math.fsum(qi * sp for qi, (_cp, sp) in zip(q, pairs, strict=True))
    sq = math.fsum((qi - r * (u * cp - v * sp)) ** 2 for qi, (cp, sp) in zip(q, pairs, strict=True))
    return (np.array([math.hypot(u, v), math.atan2(v, u)]),
            np.array(math.sqrt(sq / params.n_tendons)))


def configuration_from_tip_position(
    p: Any, params: ArmParams = DEFAULT_PARAMS, tolerance_m: float = 1e-3
) -> np.ndarray:
    """Closed-form inverse kinematics: the configuration whose tip is at ``p`` (m, base frame).

    An inextensible constant-curvature segment reaches a 2-D surface: δ = atan2(y, x),
    θ = 2·atan2(hypot(x, y), z), and then |p| must equal the chord L·sinc(θ/2). A point farther
    than ``tolerance_m`` from that surface raises :class:`UnreachableError` naming the nearest
    reachable point; a reachable point with θ > θ_max raises :class:`OutOfWorkspaceError`.
    Returns psi of shape ``(..., 2)``.
    """
    arr, _ = as_vectors(p, 3, "p (tip position)", "m")
    rho = np.hypot(arr[..., 0], arr[..., 1])
    theta = 2.0 * np.arctan2(rho, arr[..., 2])
    delta = np.where(rho > 0.0, np.arctan2(arr[..., 1], arr[..., 0]), 0.0)
    psi = np.stack([theta, delta], axis=-1)
    reached = tip_position(psi, params)
    miss = np.linalg.norm(reached - arr, axis=-1)
    if np.any(miss > tolerance_m):
        i = np.unravel_index(int(np.argmax(miss)), miss.shape)
        raise UnreachableError(
            f"tip position {np.round(arr[i] * 1e3, 2).tolist()} mm is {miss[i] * 1e3:.2f} mm off "
            f"the arm's reachable surface (tolerance {tolerance_m * 1e3:.2f} mm); the nearest "
            f"reachable point in that direction is {np.round(reached[i] * 1e3, 2).tolist()} mm"
        )
    if np.any(theta > params.theta_max_rad):
        worst = float(np.max(theta))
        raise OutOfWorkspaceError(
            f"tip position needs theta = {math.degrees(worst):.2f} deg, beyond theta_max = "
            f"{params.theta_max_deg:.2f} deg"
        )
    return psi


def check_workspace(psi: Any, params: ArmParams = DEFAULT_PARAMS) -> None:
    """Raise :class:`OutOfWorkspaceError` unless 0 ≤ θ ≤ θ_max (and psi is finite)."""
    theta, _, _ = split_psi(psi)
    worst = float(np.max(theta))
    if worst > params.theta_max_rad:
        raise OutOfWorkspaceError(
            f"theta = {math.degrees(worst):.3f} deg is beyond theta_max = "
            f"{params.theta_max_deg:.3f} deg"
        )


def jacobian_q(psi: Any, params: ArmParams = DEFAULT_PARAMS) -> np.ndarray:
    """``J_qψ = ∂q/∂ψ`` (m/rad), shape ``(..., n, 2)``: rows ``[r cos(δ+φ_i), −r θ sin(δ+φ_i)]``."""
    theta, delta, scalar = split_psi(psi)
    r = params.pitch_radius_m
    if scalar:
        cos_i, sin_i = _tendon_trig(delta, params)
        return np.array(_jq_entries(theta, cos_i, sin_i, r)).reshape(params.n_tendons, 2)
    cos_i, sin_i = tendon_trig(delta, params)
    return np.stack([r * cos_i, -r * np.asarray(theta)[..., None] * sin_i], axis=-1)


def jacobian_v(psi: Any, params: ArmParams = DEFAULT_PARAMS) -> np.ndarray:
    """``J_vψ = ∂p_b_g/∂ψ`` (m/rad), shape ``(..., 3, 2)``; regular at θ = 0."""
    theta, delta, scalar = split_psi(psi)
    ns = cv.SCALAR if scalar else cv.ARRAY
    length = params.length_m
    entries = _jv_entries(
        ns.cos(delta), ns.sin(delta), length * cv.arc_x(theta, ns),
        length * cv.arc_x_prime(theta, ns), length * cv.arc_z_prime(theta, ns),
    )  # fmt: skip
    return assemble(entries, 3, 2, scalar)


def jacobian_omega(psi: Any, params: ArmParams = DEFAULT_PARAMS) -> np.ndarray:
    """``J_ωψ``: tip angular velocity in the base frame per ψ̇ (rad/s per rad/s), ``(..., 3, 2)``."""
    theta, delta, scalar = split_psi(psi)
    ns = cv.SCALAR if scalar else cv.ARRAY
    c, s = ns.cos(delta), ns.sin(delta)
    sin_t = ns.sin(theta)
    v = cv.one_minus_cos(theta, ns)
    return assemble((-s, -c * sin_t, c, -s * sin_t, 0.0, v), 3, 2, scalar)


def jacobian_x(psi: Any, params: ArmParams = DEFAULT_PARAMS) -> np.ndarray:
    """Geometric Jacobian ``J_xψ = [J_vψ; J_ωψ]``, shape ``(..., 6, 2)``."""
    return np.concatenate([jacobian_v(psi, params), jacobian_omega(psi, params)], axis=-2)


def jacobian_delta_over_theta(psi: Any, params: ArmParams = DEFAULT_PARAMS) -> np.ndarray:
    """The δ-column of ``J_xψ`` divided by θ, shape ``(..., 6)``: finite at θ = 0.

    The δ-column of every Jacobian vanishes like θ; statics needs it divided by θ (the δ row of
    the equilibrium carries a factor θ), and this computes that ratio without dividing.
    """
    theta, delta, _ = split_psi(psi)
    theta = np.asarray(theta, dtype=float)
    delta = np.asarray(delta, dtype=float)
    c, s = np.cos(delta), np.sin(delta)
    ratio = params.length_m * cv.arc_x_over_theta(theta, cv.ARRAY)
    sinc_t = cv.sinc(theta, cv.ARRAY)
    a = cv.arc_x(theta, cv.ARRAY)
    zero = np.zeros_like(theta)
    return np.stack(
        np.broadcast_arrays(-s * ratio, c * ratio, zero, -c * sinc_t, -s * sinc_t, a), axis=-1
    )
