"""Tip IMU input: BNO08x parsers (UART-RVC, SH-2 over UART), sources, emulators, replay.

The emulated source (:mod:`estimation.imu.emulated`) and the emulators are not imported here:
:func:`create_imu_source` loads them only for ``driver = "emulated"``.

Typical use (the app)::

    from estimation.imu import ImuConfig, create_imu_source
    source = create_imu_source(config["imu"], trajectory=plant.imu_orientation)
    for sample in source.read(timeout_s=0.1): ...
"""

from estimation.imu.errors import ImuConfigError, ImuError, ImuFrameError, ImuReplayError
from estimation.imu.factory import create_imu_source
from estimation.imu.sample import ImuSample
from estimation.imu.sources import (
    DRIVERS,
    ImuConfig,
    ImuCsvRecorder,
    ImuSource,
    ReplayImuSource,
    RvcSerialSource,
    ShtpSerialSource,
    SourceStatus,
    read_samples_csv,
    write_samples_csv,
)

__all__ = [
    "DRIVERS",
    "ImuConfig",
    "ImuConfigError",
    "ImuCsvRecorder",
    "ImuError",
    "ImuFrameError",
    "ImuReplayError",
    "ImuSample",
    "ImuSource",
    "ReplayImuSource",
    "RvcSerialSource",
    "ShtpSerialSource",
    "SourceStatus",
    "create_imu_source",
    "read_samples_csv",
    "write_samples_csv",
]
