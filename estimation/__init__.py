"""Tip IMU input, frames, and contact-force estimation."""

from estimation.estimators import ForceEstimate, ForceEstimator, ForceSample
from estimation.observer import ObserverEstimator

__all__ = ["ForceEstimate", "ForceEstimator", "ForceSample", "ObserverEstimator"]
