"""Constant-curvature model, statics and stiffness of the cable-driven continuum arm, and its
tendon drive.

Configurations are ``psi = [theta_rad, delta_rad]`` (bending angle θ ≥ 0, bending-plane angle
δ), or arrays of shape ``(..., 2)``; every model function broadcasts over the leading axes.
Units are SI: m, rad, N, Pa. Frames: the base frame {b} has z along the straight backbone,
x towards tendon 1.
"""

from arm.errors import (
    ArmError,
    InvalidConfigurationError,
    InvalidParameterError,
    OutOfWorkspaceError,
    UnreachableError,
)
from arm.params import ArmParams

__all__ = [
    "ArmError",
    "ArmParams",
    "InvalidConfigurationError",
    "InvalidParameterError",
    "OutOfWorkspaceError",
    "UnreachableError",
]
