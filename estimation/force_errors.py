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


class UnknownEstimatorError(EstimationError, PayloadInitError, ValueError):
    """``ForceEstimator.create`` was given a name it does not know."""


class LogFormatError(EstimationError, PayloadInitError, ValueError):
    """A replay log is not in the documented format (missing column, bad number...)."""
