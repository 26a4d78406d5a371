"""Exceptions of the arm model and drive. All are ``ValueError`` subclasses where the cause is
bad input, so callers can catch broadly or precisely; each is in one category of
:mod:`continuum_payload.errors` (a bad parameter is an init error, a bad or unreachable
request an operation error)."""

from __future__ import annotations

from continuum_payload.errors import (
    ContinuumPayloadError,
    PayloadInitError,
    PayloadOperationError,
    PayloadTimeoutError,
)


class ArmError(ContinuumPayloadError):
    """Base class of every error raised by the ``arm`` package (servo bus errors apart:
    :class:`arm.servo_bus.ServoBusError`)."""


class InvalidParameterError(ArmError, PayloadInitError, ValueError):
    """An arm parameter is missing, of the wrong type, non-finite or out of its range."""


class InvalidConfigurationError(ArmError, PayloadOperationError, ValueError):
    """A configuration, tendon or position array is NaN/inf, has the wrong shape, or θ < 0."""


class OutOfWorkspaceError(ArmError, PayloadOperationError, ValueError):
    """A request lies outside the arm's workspace (θ > θ_max, or an unreachable point)."""


class UnreachableError(OutOfWorkspaceError):
    """A tip position that no constant-curvature configuration of this arm reaches."""


class MotionTimeoutError(ArmError, PayloadTimeoutError):
    """A motion was still running when the caller stopped waiting for it."""
