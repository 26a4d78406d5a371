"""Input checking and output assembly shared by the model functions.

A configuration ``psi`` is either one pair ``[theta_rad, delta_rad]`` (any sequence or a numpy
array of shape (2,)) — evaluated on a scalar fast path with :mod:`math` — or an array of shape
``(..., 2)``, evaluated vectorised. Both paths use the same formulas (see ``_curvature``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from arm.errors import InvalidConfigurationError

Psi = tuple[Any, Any, bool]


def split_psi(psi: Any, name: str = "psi") -> Psi:
    """Return ``(theta, delta, scalar)`` from a configuration or a batch of them.

    Raises :class:`InvalidConfigurationError` for a wrong shape, a non-finite entry, or θ < 0.
    """
    if (type(psi) is np.ndarray and psi.shape == (2,)) or (
        isinstance(psi, Sequence) and len(psi) == 2 and not isinstance(psi[0], Sequence)
    ):
        try:
            theta, delta = (float(v) for v in (psi.tolist() if type(psi) is np.ndarray else psi))
        except (TypeError, ValueError):
            raise InvalidConfigurationError(
                f"{name} must hold two numbers [theta_rad, delta_rad], got {psi!r}"
            ) from None
        if not (math.isfinite(theta) and math.isfinite(delta)):
            raise InvalidConfigurationError(
                f"{name} must be finite, got theta={theta!r} rad, delta={delta!r} rad"
            )
        if theta < 0.0:
            raise InvalidConfigurationError(
                f"{name}: theta must be >= 0 rad (bend towards delta+pi instead), got {theta!r}"
            )
        return theta, delta, True
    try:
        arr = np.asarray(psi, dtype=float)
    except (TypeError, ValueError):
        raise InvalidConfigurationError(
            f"{name} must be numeric with shape (..., 2), got {type(psi).__name__}"
        ) from None
    if arr.ndim == 0 or arr.shape[-1] != 2:
        raise InvalidConfigurationError(
            f"{name} must have shape (..., 2) = [theta_rad, delta_rad], got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise InvalidConfigurationError(
            f"{name} must be finite; first bad entry at index {tuple(int(i) for i in bad)}"
        )
    theta = arr[..., 0]
    if np.any(theta < 0.0):
        raise InvalidConfigurationError(
            f"{name}: theta must be >= 0 rad (bend towards delta+pi instead); "
            f"min theta = {float(theta.min())!r}"
        )
    return theta, arr[..., 1], False


def as_vectors(value: Any, size: int, name: str, unit: str) -> tuple[np.ndarray, bool]:
    """A finite array of shape ``(..., size)`` and whether it was a single vector."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidConfigurationError(
            f"{name} must be numeric with shape (..., {size}) in {unit}"
        ) from None
    if arr.ndim == 0 or arr.shape[-1] != size:
        raise InvalidConfigurationError(
            f"{name} must have shape (..., {size}) in {unit}, got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise InvalidConfigurationError(f"{name} must be finite (no NaN or inf), in {unit}")
    return arr, arr.ndim == 1


def assemble(entries: Sequence[Any], rows: int, cols: int, scalar: bool) -> np.ndarray:
    """Build a ``(..., rows, cols)`` array from row-major entries (floats or arrays)."""
    if scalar:
        return np.array(entries, dtype=float).reshape(rows, cols)
    parts = np.broadcast_arrays(*[np.asarray(e, dtype=float) for e in entries])
    return np.stack(parts, axis=-1).reshape((*parts[0].shape, rows, cols))
