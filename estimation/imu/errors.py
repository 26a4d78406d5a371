"""Exceptions of the IMU input layer (all carry a message saying what to fix; categories as
in :mod:`continuum_payload.errors`)."""

from __future__ import annotations

from continuum_payload.errors import (
    ContinuumPayloadError,
    PayloadInitError,
    PayloadOperationError,
)
from continuum_payload.schema import ConfigError


class ImuError(ContinuumPayloadError):
    """Base class of IMU input errors."""


class ImuConfigError(ImuError, ConfigError):
    """The ``[imu]`` config is wrong: ``key`` is the dotted key (``"imu.rate_hz"``) and the
    message names it and the accepted values. A :class:`ConfigError`, as the app's own."""


class ImuArgumentError(ImuError, PayloadInitError, ValueError):
    """An IMU helper given values it cannot use: a trajectory with unsorted times, a report
    interval beyond the 32 bits of a Set Feature command."""


class ImuFrameError(ImuError, PayloadOperationError, ValueError):
    """A byte frame cannot be decoded (bad length, checksum, framing or field range)."""


class ImuReplayError(ImuError, PayloadInitError, ValueError):
    """A recorded IMU CSV cannot be read (missing column, bad number, wrong header)."""
