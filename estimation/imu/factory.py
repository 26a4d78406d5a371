"""The IMU source the ``[imu]`` config's ``driver`` names (:func:`create_imu_source`): the
serial sources and the replay of :mod:`estimation.imu.sources`, or, only when ``driver =
"emulated"`` and imported only then, the emulated source of :mod:`estimation.imu.emulated`."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from estimation.imu.sources import (
    ImuConfig,
    ImuSource,
    ReplayImuSource,
    RvcSerialSource,
    ShtpSerialSource,
    imu_config_from,
)

if TYPE_CHECKING:
    from estimation.imu.emulator import FaultModel, Trajectory

__all__ = ["create_imu_source"]


def create_imu_source(
    config: Mapping[str, Any] | ImuConfig | Any,
    *,
    trajectory: Trajectory | None = None,
    faults: FaultModel | None = None,
    specific_force: Trajectory | None = None,
) -> ImuSource:
    """Build the source the ``[imu]`` config asks for (``trajectory`` and the accelerometer's
    ``specific_force`` drive "emulated")."""
    cfg = imu_config_from(config)
    if cfg.driver == "bno08x-rvc":
        return RvcSerialSource(
            cfg.port,
            cfg.effective_baud,
            allow_motion_bytes=cfg.allow_motion_bytes,
            backoff_max_s=cfg.reconnect_backoff_max_s,
        )
    if cfg.driver == "bno08x-shtp":
        return ShtpSerialSource(
            cfg.port,
            cfg.effective_baud,
            report=cfg.report,
            rate_hz=cfg.rate_hz,
            backoff_max_s=cfg.reconnect_backoff_max_s,
        )
    if cfg.driver == "emulated":
        from estimation.imu.emulated import EmulatedImuSource
        from estimation.imu.emulator import NoiseModel

        noise = NoiseModel(orientation_sigma_rad=float(np.radians(cfg.noise_deg)))
        return EmulatedImuSource(
            trajectory,
            protocol=cfg.emulated_protocol,
            rate_hz=cfg.rate_hz,
            report=cfg.report,
            noise=noise,
            faults=faults,
            specific_force=specific_force,
        )
    return ReplayImuSource(cfg.replay_file, speed=cfg.replay_speed)
