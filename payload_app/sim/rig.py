"""Emulated hardware for an app in *another* process: the bench rig.

``continuum-payload demo`` runs the emulators inside the app's process. That is convenient, but
it is not what runs on a companion computer, and in CPython the emulators' threads compete with
the app's for the GIL, so latency and CPU measured that way are partly the emulation's. This rig
serves, from the process that creates it:

- the four XL430s (the Protocol 2.0 emulator on a pty, the arm plant behind it),
- a BNO08x in UART-RVC mode on a pty, fed from the plant's tip rotation and the vehicle's
  attitude (the mocked autopilot's own scripted motion, so the IMU and the ATTITUDE_QUATERNION
  stream agree as they do on a real vehicle),
- the perch bar and the mocked ArduPilot (the app's TCP link like SITL's SERIAL1, GCS links on
  UDP) — or, with ``autopilot_url``, no mocked autopilot: the app connects to a real one
  (ArduCopter SITL's SERIAL1), and the vehicle attitude comes from ``attitude``,

and writes the config with which ``continuum-payload run`` uses them through its *real*
drivers (``servos.driver = "dynamixel"`` with a tendon calibration file, ``imu.driver =
"bno08x-rvc"``): the code paths a Raspberry Pi runs, on pseudo-terminals.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from arm.servo_emulator import ServoEmulator, start_emulated_bus
from arm.tendon_mapping import save_calibration
from continuum_payload.errors import PayloadOperationError
from estimation.imu.emulator import NoiseModel, RvcEmulator
from payload_app.assembly import (
    AttitudeProvider,
    frame_calibration_from_config,
    tendon_mapping_from_config,
)
from payload_app.config import Config, parse_config, to_toml
from payload_app.sim.mock_autopilot import MockAutopilot
from payload_app.sim.vehicle_motion import HoverMotion
from payload_app.sim.world import SimWorld


class RigStateError(PayloadOperationError, RuntimeError):
    """A rig call that needs the rig started."""


SERVO_BAUD = 1_000_000


class EmulatedRig:
    """Emulated servos, IMU, world and autopilot for ``continuum-payload run`` in a subprocess.

    Args:
        config: the app's config as a two-level mapping (e.g. the demo's); its ``[arm]``,
            ``[servos]``, ``[imu]`` and ``[sim]`` settings shape the emulation, and
            :meth:`write_app_config` rewrites the driver keys to point at this rig.
        gcs: URLs of the mocked autopilot's GCS-side links.
        frame_hook: called with ``time.monotonic()`` taken just before each RVC frame is
            written to the IMU pty (one ``os.write`` of the whole frame): the bench's latency
            start. Taken before, not after, the write: ``os.write`` releases the GIL, and
            getting it back in this busy process can take milliseconds, during which the app
            may already have read the frame.
        autopilot_url: the app's ``mavlink.connection`` to a real autopilot; then no mocked
            autopilot is started (``gcs`` is unused).
        attitude: with ``autopilot_url``, ``q_ned_body`` (w, x, y, z) of the vehicle now, as
            that autopilot reports it (None: level).
    """

    def __init__(self, config: Mapping[str, Mapping[str, Any]], *,
                 gcs: Iterable[str] = ("udpin:127.0.0.1:0",),
                 frame_hook: Callable[[float], None] | None = None,
                 autopilot_url: str | None = None,
                 attitude: AttitudeProvider | None = None) -> None:
        self.config = {k: dict(v) for k, v in config.items()}
        self.cfg: Config = parse_config(self.config)
        self._gcs = tuple(gcs)
        self.frame_hook = frame_hook
        self.autopilot_url = autopilot_url
        self._attitude = attitude
        self.autopilot: MockAutopilot | None = None
        self.world: SimWorld | None = None
        self.servos: ServoEmulator | None = None
        self.servo_port = ""
        self.imu: RvcEmulator | None = None
        self._tmp = tempfile.TemporaryDirectory(prefix="continuum-rig-")
        self.directory = Path(self._tmp.name)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> EmulatedRig:
        cfg = self.cfg
        if self.autopilot_url is None:
            self.autopilot = MockAutopilot(companion="tcpin:127.0.0.1:0", gcs=self._gcs,
                                           motion=HoverMotion(wobble_deg=cfg.sim.wobble_deg))
            self.autopilot.start()
        mapping = tendon_mapping_from_config(cfg, calibrated=False)
        self.world = SimWorld(cfg.arm, mapping, cfg.sim, frame_calibration_from_config(cfg),
                              attitude=self.vehicle_attitude, vehicle=self.vehicle_state)
        self.servos, self.servo_port = start_emulated_bus(
            tuple(cfg.servos.ids), SERVO_BAUD, self.world.plant,
            plant_period_s=1.0 / cfg.servos.control_rate_hz)
        # The just-taut pulley positions of this (emulated) arm, as calibrate-tendons would
        # have measured them: the plant's own zero offsets.
        save_calibration(self.directory / "tendons.json", mapping)
        self.world.attach_servos(self.servos)
        self.world.start()
        noise = NoiseModel(orientation_sigma_rad=np.radians(cfg.imu.noise_deg))
        self.imu = RvcEmulator(self.world.imu_orientation, rate_hz=cfg.imu.rate_hz, noise=noise,
                               specific_force=self.world.imu_specific_force,
                               link_path=str(self.directory / "imu"))
        if self.frame_hook is not None:
            self._time_frames(self.imu, self.frame_hook)
        self.imu.start()
        return self

    def stop(self) -> None:
        for part in (self.imu, self.servos, self.world, self.autopilot):
            if part is not None:
                part.stop()
        self._tmp.cleanup()

    def __enter__(self) -> EmulatedRig:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ what the app sees
    def vehicle_attitude(self) -> NDArray[np.float64] | None:
        """``q_ned_body`` (w, x, y, z) now, from the mocked autopilot's scripted motion (or
        the real autopilot's ``attitude``)."""
        ap = self.autopilot
        if ap is None:
            return None if self._attitude is None else self._attitude()
        return ap.motion.state(ap.now()).q_ned_body_wxyz

    def vehicle_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64] | None] | None:
        """Attitude and acceleration (NED, without gravity) of the scripted motion now."""
        ap = self.autopilot
        if ap is None:
            return None
        s = ap.motion.state(ap.now())
        return s.q_ned_body_wxyz, s.accel_ned_mps2

    def app_config(self, log_dir: str | Path) -> dict[str, dict[str, Any]]:
        """The app's config with its real drivers pointed at this rig (call after start)."""
        if self.imu is None:
            raise RigStateError("EmulatedRig.app_config() needs a started rig")
        data = {k: dict(v) for k, v in self.config.items()}
        data["servos"].update(driver="dynamixel", port=self.servo_port, baud=SERVO_BAUD,
                              calibration_file=str(self.directory / "tendons.json"))
        data["imu"].update(driver="bno08x-rvc", port=self.imu.port, baud=115200)
        data["imu"].pop("noise_deg", None)
        data["mavlink"]["connection"] = (self.autopilot_url if self.autopilot is None
                                         else self.autopilot.companion_url)
        data["log"]["directory"] = str(log_dir)
        return data

    def write_app_config(self, log_dir: str | Path) -> Path:
        """Write :meth:`app_config` as TOML; returns its path (``--config`` for the app)."""
        path = self.directory / "app.toml"
        text = to_toml(self.app_config(log_dir))
        parse_config(self.app_config(log_dir))  # fail here, not in the subprocess
        path.write_text(text, encoding="utf-8")
        return path

    @staticmethod
    def _time_frames(emulator: RvcEmulator, hook: Callable[[float], None]) -> None:
        original = emulator._write

        def timed_write(data: bytes) -> None:
            if len(data) == 19:  # an RVC frame (not the boot banner)
                hook(time.monotonic())
            original(data)

        emulator._write = timed_write  # type: ignore[method-assign]
