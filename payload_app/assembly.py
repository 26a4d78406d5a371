"""What the service is assembled from, read off the config: the frame calibration, the tendon
mapping, the servo bus settings, and the simulated world an emulated servo driver needs.

Shared by the service (:mod:`payload_app.runtime`), the commands and the simulation
(:mod:`payload_app.sim`), so none of them imports another for these. The service knows no
simulation: a servo driver that needs a simulated world behind it (``servos.driver =
"emulated"``: the plant the emulated servos pull on, the IMU emulator's view of the tip, the
bar) gets it from :func:`world_for`, which returns what the simulation registered with
:func:`register_world` (``import payload_app.sim`` does; the demo, ``run`` with an emulated
config and the tests import it).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from arm.servo_bus import BusConfig
from arm.tendon_mapping import TendonCalibrationFileError, TendonMapping, load_calibration
from continuum_payload.errors import PayloadInitError
from estimation.calibration import FrameCalibration
from payload_app.config import Config, ServosConfig


class WorldDriverError(PayloadInitError, ValueError):
    """A simulated world registered for a servo driver that runs on real hardware."""


EMULATED_BUS_BAUD = 1_000_000


class StartupError(PayloadInitError, RuntimeError):
    """A part failed to start; the message says which and why."""


def frame_calibration_from_config(cfg: Config) -> FrameCalibration:
    """The IMU mounting and world rotations: ``imu.calibration_file`` if set, else the
    ``*_ypr_deg`` keys of ``[imu]``."""
    if cfg.imu.calibration_file:
        return FrameCalibration.from_imu_config(cfg.imu)
    return FrameCalibration.from_ypr_deg(
        imuworld_in_ned_ypr_deg=cfg.imu.imuworld_in_ned_ypr_deg,
        imu_in_tip_ypr_deg=cfg.imu.imu_in_tip_ypr_deg,
        base_in_body_ypr_deg=cfg.imu.base_in_body_ypr_deg)


def tendon_mapping_from_config(cfg: Config, *, calibrated: bool = True) -> TendonMapping:
    """The servo ↔ tendon mapping of ``[servos]``, with the zero offsets of
    ``servos.calibration_file`` when ``calibrated``. Real servos need that file: their
    just-taut pulley positions are a property of the assembled arm. Raises
    :class:`StartupError` naming the key when it is missing or unusable."""
    s = cfg.servos
    mapping = TendonMapping(ids=tuple(s.ids), pulley_radius_m=s.pulley_radius_m,
                            directions=tuple(s.directions))
    if not calibrated:
        return mapping
    if not s.calibration_file:
        if s.driver == "dynamixel":
            raise StartupError(
                "servos: servos.calibration_file is not set: the tendon zero offsets of this "
                "arm are unknown; run `continuum-payload calibrate-tendons --config FILE`")
        return mapping
    try:
        return load_calibration(s.calibration_file, mapping)
    except TendonCalibrationFileError as exc:
        raise StartupError(f"servos: servos.calibration_file: {exc}") from None


def servo_bus_config(s: ServosConfig, *, port: str | None = None) -> BusConfig:
    """The servo bus settings of ``[servos]``, as the service opens the bus: the dynamixel
    driver on ``servos.port`` at ``servos.baud``; the emulated one on the emulator's pty
    ``port`` at 1 Mbit/s. The emulator is a user-space thread of this process (and runs the
    plant's equilibrium solve): on a loaded machine it answers late now and then, so emulated
    servos get a longer packet timeout and only count as lost after about a second of missed
    cycles. Raises :class:`arm.servo_bus.ServoConfigError` for a setting the bus refuses."""
    if s.driver == "emulated":
        return BusConfig(port=port or "(emulated)", ids=tuple(s.ids), baud=EMULATED_BUS_BAUD,
                         drop_after_failures=max(10, round(s.control_rate_hz)),
                         latency_timer_ms=50.0)
    return BusConfig(port=port or s.port, ids=tuple(s.ids), baud=s.baud)


# ------------------------------------------------------------------------------------------
# The simulated world behind emulated drivers
# ------------------------------------------------------------------------------------------
AttitudeProvider = Callable[[], NDArray[np.float64] | None]  # q_ned_body (w, x, y, z)
#: The vehicle now: ``(q_ned_body (w, x, y, z), accel_ned_mps2 (3,) or None = unknown, 0)``.
VehicleProvider = Callable[[], tuple[NDArray[np.float64], NDArray[np.float64] | None] | None]


class World(Protocol):
    """What the service uses of a simulated world (:class:`payload_app.sim.world.SimWorld`)."""

    @property
    def plant(self) -> Any: ...  # what the emulated servos pull on (arm.plant.ArmPlant)

    @property
    def true_force_n(self) -> float: ...

    def attach_servos(self, emulator: Any) -> None: ...

    def schedule_servo_silence(self, emulator: Any) -> None: ...

    def imu_orientation(self, _t_emulator_s: float = 0.0, /) -> NDArray[np.float64]: ...

    def imu_specific_force(self, _t_emulator_s: float = 0.0, /) -> NDArray[np.float64]: ...

    def on_perch_state(self, state_name: str) -> None: ...

    def start(self) -> None: ...

    def stop(self) -> None: ...


class WorldFactory(Protocol):
    """Builds the world for one service: its config, tendon mapping and frame calibration, and
    where the world reads the vehicle's attitude (and acceleration, when it knows it)."""

    def __call__(self, cfg: Config, mapping: TendonMapping, calibration: FrameCalibration, *,
                 attitude: AttitudeProvider, vehicle: VehicleProvider | None) -> World: ...


#: the servo drivers that run against a simulated world, and the world each has (registered)
WORLD_DRIVERS = ("emulated",)
_worlds: dict[str, WorldFactory] = {}


def register_world(driver: str, factory: WorldFactory) -> None:
    """Make ``factory`` the world of servo driver ``driver`` (one of :data:`WORLD_DRIVERS`)."""
    if driver not in WORLD_DRIVERS:
        raise WorldDriverError(f"servo driver {driver!r} runs on real hardware, not in a world")
    _worlds[driver] = factory


def world_for(driver: str) -> WorldFactory | None:
    """The world servo driver ``driver`` needs (None: real hardware, no world). Raises
    :class:`StartupError` for an emulated driver whose world nobody registered."""
    if driver not in WORLD_DRIVERS:
        return None
    try:
        return _worlds[driver]
    except KeyError:
        raise StartupError(
            f"servos: servos.driver = {driver!r} needs the simulated world, which is not "
            "loaded: import payload_app.sim before starting the service") from None
