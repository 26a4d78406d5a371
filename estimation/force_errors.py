"""Exceptions of the force estimators, replay and validation (all ``ValueError`` subclasses
where the cause is bad input)."""

from __future__ import annotations


class EstimationError(Exception):
    """Base class of every error raised by the ``estimation`` estimators."""


class InvalidSampleError(EstimationError, ValueError):
    """A sample (orientation, configuration, tensions, direction prior) is malformed."""


class UnknownEstimatorError(EstimationError, ValueError):
    """``ForceEstimator.create`` was given a name it does not know."""


class LogFormatError(EstimationError, ValueError):
    """A replay log is not in the documented format (missing column, bad number...)."""
