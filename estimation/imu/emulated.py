"""The emulated tip IMU (``[imu] driver = "emulated"``): the pty emulators of
:mod:`estimation.imu.emulator` read through the real serial sources, or samples made
in-process. :func:`estimation.imu.sources.create_imu_source` imports this module only for that
driver, so the real IMU path never loads an emulator."""

from __future__ import annotations

import time
from typing import get_args

from estimation.imu.emulator import (
    FaultModel,
    NoiseModel,
    RvcEmulator,
    ShtpEmulator,
    Trajectory,
    _PtyEmulator,
    constant_trajectory,
)
from estimation.imu.errors import ImuConfigError
from estimation.imu.sample import ImuSample
from estimation.imu.sources import (
    EmulatedProtocol,
    ImuSource,
    RvcSerialSource,
    ShtpSerialSource,
    SourceStatus,
)

__all__ = ["EmulatedImuSource"]


class EmulatedImuSource(ImuSource):
    """Simulated tip IMU driven by ``trajectory`` (``t_s -> q_imuworld_imu`` wxyz).

    ``protocol = "rvc"`` or ``"shtp"``: starts the matching pty emulator and reads it with the
    real serial source and parser (the whole byte path runs). ``"direct"``: produces samples
    in-process at ``rate_hz`` from the trajectory (with the same noise model), no pty.
    ``specific_force`` (``t_s -> m/s²`` in IMU axes): the accelerometer's reading the RVC
    frames, the SH-2 accelerometer reports and direct samples carry (see
    :class:`~estimation.imu.emulator.RvcEmulator`).
    """

    driver = "emulated"

    def __init__(
        self,
        trajectory: Trajectory | None = None,
        *,
        protocol: str = "rvc",
        rate_hz: float = 100.0,
        report: str = "game-rotation-vector",
        noise: NoiseModel | None = None,
        faults: FaultModel | None = None,
        seed: int | None = 0,
        specific_force: Trajectory | None = None,
    ) -> None:
        super().__init__()
        self.trajectory = trajectory or constant_trajectory()
        self.protocol = protocol
        self.emulator: _PtyEmulator | None = None
        self.inner: ImuSource | None = None
        if protocol == "rvc":
            self.emulator = RvcEmulator(
                self.trajectory, rate_hz=rate_hz, noise=noise, faults=faults, seed=seed,
                specific_force=specific_force,
            ).start()
            self.inner = RvcSerialSource(self.emulator.port, frame_period_s=1.0 / rate_hz)
        elif protocol == "shtp":
            self.emulator = ShtpEmulator(
                self.trajectory, noise=noise, faults=faults, seed=seed,
                specific_force=specific_force,
            ).start()
            self.inner = ShtpSerialSource(self.emulator.port, report=report, rate_hz=rate_hz)
        elif protocol == "direct":
            self._direct = RvcEmulator(self.trajectory, noise=noise, seed=seed,  # noise model only
                                       specific_force=specific_force)
            self._period = 1.0 / rate_hz
            self._t0 = time.monotonic()
            self._next_t = self._t0
            self._seq = 0
        else:
            raise ImuConfigError(
                "imu.emulated_protocol", f"must be one of {get_args(EmulatedProtocol)}, "
                f"got {protocol!r}")

    def read(self, timeout_s: float = 0.1) -> list[ImuSample]:
        if self.inner is not None:
            samples = self.inner.read(timeout_s)
            for ev in self.inner.drain_events():
                self._event(ev)
            return self._count(samples)
        deadline = time.monotonic() + max(0.0, timeout_s)
        now = time.monotonic()
        if now < self._next_t:
            if self._next_t > deadline:
                time.sleep(max(0.0, deadline - now))
                return []
            time.sleep(self._next_t - now)
        out: list[ImuSample] = []
        now = time.monotonic()
        if now - self._next_t > 1.0:  # not read for a long time: skip ahead like a full FIFO
            skipped = int((now - self._next_t) / self._period)
            self._next_t += skipped * self._period
            self._seq = (self._seq + skipped) & 0xFF
        while self._next_t <= now and len(out) < 1000:
            q = self._direct.measured_orientation(self._next_t - self._t0)
            f = self._direct.measured_specific_force(self._next_t - self._t0, q)
            out.append(
                ImuSample(
                    t_host_s=self._next_t,
                    q_imuworld_imu_wxyz=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
                    source=self.driver,
                    sequence=self._seq,
                    accel_imu_mps2=(float(f[0]), float(f[1]), float(f[2])),
                )
            )
            self._seq = (self._seq + 1) & 0xFF
            self._next_t += self._period
        return self._count(out)

    def status(self) -> SourceStatus:
        if self.inner is not None:
            st = self.inner.status()
            return SourceStatus(
                self.driver,
                st.connected,
                st.reconnects,
                st.last_error,
                self.samples_read,
                st.counters,
            )
        return SourceStatus(self.driver, True, 0, None, self.samples_read, {})

    def close(self) -> None:
        if self.inner is not None:
            self.inner.close()
        if self.emulator is not None:
            self.emulator.stop()
            self.emulator = None
