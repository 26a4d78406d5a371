"""Exceptions of the IMU input layer (all carry a message saying what to fix)."""

from __future__ import annotations


class ImuError(Exception):
    """Base class of IMU input errors."""


class ImuConfigError(ImuError, ValueError):
    """The ``[imu]`` config is wrong; the message names the key and the accepted values."""


class ImuFrameError(ImuError, ValueError):
    """A byte frame cannot be decoded (bad length, checksum, framing or field range)."""


class ImuReplayError(ImuError, ValueError):
    """A recorded IMU CSV cannot be read (missing column, bad number, wrong header)."""
