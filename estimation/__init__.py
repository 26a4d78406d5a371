"""Tip IMU input, frames, and contact-force estimation.

Every estimator module is imported here: each registers its estimator by name with
:meth:`ForceEstimator.create` when it loads (the factory imports none of them)."""

from estimation.estimators import ForceEstimate, ForceEstimator, ForceSample
from estimation.observer import ObserverEstimator

__all__ = ["ForceEstimate", "ForceEstimator", "ForceSample", "ObserverEstimator"]
