"""Exceptions of the arm model and drive. All are ``ValueError`` subclasses where the cause is
bad input, so callers can catch broadly or precisely."""

from __future__ import annotations


class ArmError(Exception):
    """Base class of every error raised by the ``arm`` package."""


class InvalidParameterError(ArmError, ValueError):
    """An arm parameter is missing, of the wrong type, non-finite or out of its range."""


class InvalidConfigurationError(ArmError, ValueError):
    """A configuration, tendon or position array is NaN/inf, has the wrong shape, or θ < 0."""


class OutOfWorkspaceError(ArmError, ValueError):
    """A request lies outside the arm's workspace (θ > θ_max, or an unreachable point)."""


class UnreachableError(OutOfWorkspaceError):
    """A tip position that no constant-curvature configuration of this arm reaches."""
