"""Exceptions of the force estimators, replay and validation (all ``ValueError`` subclasses
where the cause is bad input; categories as in :mod:`continuum_payload.errors`)."""

from __future__ import annotations

from continuum_payload.errors import (
    ContinuumPayloadError,
    PayloadInitError,
    PayloadOperationError,
)


class EstimationError(ContinuumPayloadError):
    """Base class of every error raised by the ``estimation`` package (IMU input apart:
    :class:`estimation.imu.errors.ImuError`)."""


class InvalidSampleError(EstimationError, PayloadOperationError, ValueError):
    """A sample (orientation, configuration, tensions, direction prior) is malformed."""


class EstimatorParameterError(EstimationError, PayloadInitError, ValueError):
    """A construction argument of an estimation part (a time window, a history length) is
    out of its range."""


class UnknownEstimatorError(EstimationError, PayloadInitError, ValueError):
    """``ForceEstimator.create`` was given a name it does not know."""


class LogFormatError(EstimationError, PayloadInitError, ValueError):
    """A replay log is not in the documented format (missing column, bad number...).

    ``line`` is the 1-based line of a text log where the fault is, ``offset`` the byte of a
    binary log where reading stopped (None when the fault is not at one place): a reader of a
    log cut by a crash keeps what comes before it."""

    def __init__(self, message: str, *, line: int | None = None,
                 offset: int | None = None) -> None:
        super().__init__(message)
        self.line = line
        self.offset = offset
