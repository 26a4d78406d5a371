"""Projection of a measured tip orientation onto the constant-curvature configuration space.

The tip frame of a constant-curvature segment is ``R_base_tip = RotZ(δ)·RotY(θ)·RotZ(−δ)``, so
``r33 = cos θ``, ``r13 = cos δ sin θ`` and ``r23 = sin δ sin θ``. The paper projects with
``θ̄ = acos(r33)``; we compute the same angle as ``atan2(hypot(r13, r23), r33)``, which keeps
full precision near θ = 0 and θ = π where ``acos`` loses half the digits. δ̄ = atan2(r23, r13).

Besides ``psi = [theta_rad, delta_rad]`` this module offers the coordinates
``w = [u, v] = [θ cos δ, θ sin δ]`` (rad), which are regular at the straight pose (δ is
undefined there). ``(u, v)`` are the rotation-vector components of the tilt: the tip rotation
is a rotation by θ about the axis ``(−sin δ, cos δ, 0)``, i.e. rotation vector ``(−v, u, 0)``.
Every function broadcasts over leading axes.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from estimation.force_errors import InvalidSampleError

__all__ = [
    "configuration_from_orientation",
    "configuration_from_orientation_scalar",
    "psi_from_uv",
    "uv_from_orientation",
    "uv_from_orientation_scalar",
    "uv_from_psi",
]


def _as_rotation(R: ArrayLike) -> NDArray[np.float64]:
    R_arr = np.asarray(R, dtype=float)
    if R_arr.shape[-2:] != (3, 3):
        raise InvalidSampleError(
            f"a tip orientation must be a 3x3 rotation matrix (shape (...,3,3)), got shape "
            f"{R_arr.shape}"
        )
    if not np.all(np.isfinite(R_arr)):
        raise InvalidSampleError("the tip orientation contains NaN or infinite entries")
    return R_arr


def configuration_from_orientation(R: ArrayLike) -> NDArray[np.float64]:
    """``psi = [θ̄, δ̄]`` (rad) from ``R_base_tip`` of shape ``(..., 3, 3)``; result ``(..., 2)``.

    θ̄ = atan2(hypot(r13, r23), r33) ∈ [0, π]; δ̄ = atan2(r23, r13) ∈ (−π, π] (0 at θ̄ = 0).
    Raises :class:`InvalidSampleError` for a wrong shape or non-finite entries.
    """
    R_arr = _as_rotation(R)
    r13 = R_arr[..., 0, 2]
    r23 = R_arr[..., 1, 2]
    r33 = R_arr[..., 2, 2]
    theta = np.arctan2(np.hypot(r13, r23), r33)
    delta = np.arctan2(r23, r13)
    return np.stack([theta, delta], axis=-1)


def configuration_from_orientation_scalar(R: ArrayLike) -> tuple[float, float]:
    """Fast path of :func:`configuration_from_orientation` for one ``3×3`` matrix (no checks
    beyond indexing; NaN in → NaN out)."""
    r13 = float(R[0][2])  # type: ignore[index]
    r23 = float(R[1][2])  # type: ignore[index]
    r33 = float(R[2][2])  # type: ignore[index]
    return math.atan2(math.hypot(r13, r23), r33), math.atan2(r23, r13)


def uv_from_orientation(R: ArrayLike) -> NDArray[np.float64]:
    """``w = [u, v] = θ̄·[cos δ̄, sin δ̄]`` (rad) from ``R_base_tip`` ``(..., 3, 3)`` → ``(..., 2)``.

    Computed as ``[r13, r23]·θ̄/sin θ̄`` with ``θ̄/sin θ̄ → 1`` at the straight pose, so it is
    smooth through θ = 0.
    """
    R_arr = _as_rotation(R)
    r13 = R_arr[..., 0, 2]
    r23 = R_arr[..., 1, 2]
    h = np.hypot(r13, r23)
    theta = np.arctan2(h, R_arr[..., 2, 2])
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(h > 1e-300, theta / np.where(h > 1e-300, h, 1.0), 1.0)
    return np.stack([r13 * scale, r23 * scale], axis=-1)


def uv_from_orientation_scalar(R: ArrayLike) -> tuple[float, float]:
    """Fast path of :func:`uv_from_orientation` for one ``3×3`` matrix."""
    r13 = float(R[0][2])  # type: ignore[index]
    r23 = float(R[1][2])  # type: ignore[index]
    h = math.hypot(r13, r23)
    theta = math.atan2(h, float(R[2][2]))  # type: ignore[index]
    scale = theta / h if h > 1e-300 else 1.0
    return r13 * scale, r23 * scale


def uv_from_psi(psi: ArrayLike) -> NDArray[np.float64]:
    """``[θ cos δ, θ sin δ]`` from ``psi = [θ, δ]`` ``(..., 2)``."""
    psi_arr = np.asarray(psi, dtype=float)
    theta = psi_arr[..., 0]
    delta = psi_arr[..., 1]
    return np.stack([theta * np.cos(delta), theta * np.sin(delta)], axis=-1)


def psi_from_uv(w: ArrayLike) -> NDArray[np.float64]:
    """``[θ, δ] = [hypot(u, v), atan2(v, u)]`` from ``w = [u, v]`` ``(..., 2)``."""
    w_arr = np.asarray(w, dtype=float)
    return np.stack(
        [np.hypot(w_arr[..., 0], w_arr[..., 1]), np.arctan2(w_arr[..., 1], w_arr[..., 0])],
        axis=-1,
    )
