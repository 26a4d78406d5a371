"""BNO08x emulators writing real bytes into a pty, driven by an orientation trajectory.

A trajectory is a callable ``t_s -> q_imuworld_imu`` (w, x, y, z): the IMU's orientation in
its own world frame ``t_s`` seconds after the emulator started (the arm plant or a helper here
provides it). Each emulator owns a pseudo-terminal and a stable symlink to its slave side
(:attr:`port`), which pyserial opens like a real ``/dev/ttyUSB0``:

- :class:`RvcEmulator`: prints the ASCII boot banner, then 19-byte UART-RVC frames at 100 Hz.
- :class:`ShtpEmulator`: at boot sends the SHTP advertisement (channel 0), reset complete
  (channel 1) and the unsolicited SH-2 initialize response (channel 2); answers the host's Set
  Feature (0xFD) with a Get Feature Response (0xFC) and then streams that rotation report on
  channel 3 (base timestamp + report) at the requested interval (≥ 2.5 ms, i.e. ≤ 400 Hz),
  with the accelerometer report (0x01) in the same cargo once the host enables it too;
  answers Get Feature Request (0xFE) and Product ID Request (0xF9); a reset command on the
  executable channel reboots it.

Optional :class:`NoiseModel` (white orientation noise, constant bias rotation) and
:class:`FaultModel` (corrupt a fraction of bytes, drop frames, go silent, vanish and come back).
Both emulators also work without a thread: :meth:`frame_at` / ``feed_host`` are pure enough for
byte-level tests.
"""

from __future__ import annotations

import abc
import contextlib
import math
import os
import select
import shutil
import tempfile
import threading
import time
import tty
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from estimation.frames import (
    quat_multiply_wxyz,
    quat_normalize,
    quat_wxyz_to_matrix,
    quat_wxyz_to_ypr_zyx,
    slerp_wxyz,
)
from estimation.imu import shtp_parser as sh
from estimation.imu.errors import ImuArgumentError, ImuConfigError
from estimation.imu.rvc_parser import encode_rvc_frame

Trajectory = Callable[[float], ArrayLike]
GRAVITY_MPS2 = 9.80665

RVC_BANNER = (
    b"\r\n%Hillcrest Labs 10004563\r\n%SW Ver 3.2.13\r\n%(c) 2017 Hillcrest Laboratories, Inc.\r\n"
)


def constant_trajectory(q_wxyz: ArrayLike = (1.0, 0.0, 0.0, 0.0)) -> Trajectory:
    """A trajectory holding one orientation (w, x, y, z)."""
    q = quat_normalize(q_wxyz)
    return lambda _t: q


def waypoint_trajectory(times_s: Sequence[float], quats_wxyz: ArrayLike) -> Trajectory:
    """Piecewise-slerp through ``(times_s[i], quats_wxyz[i])``, holding the ends.

    ``times_s`` strictly increasing; ``quats_wxyz`` shape (n, 4), scalar-first.
    """
    ts = np.asarray(times_s, dtype=float)
    qs = quat_normalize(np.asarray(quats_wxyz, dtype=float))
    if ts.ndim != 1 or qs.shape != (ts.size, 4) or ts.size == 0:
        raise ImuArgumentError(
            "waypoint_trajectory needs n times and an (n, 4) array of quaternions")
    if np.any(np.diff(ts) <= 0):
        raise ImuArgumentError("waypoint_trajectory times must be strictly increasing")

    def trajectory(t: float) -> np.ndarray:
        if t <= ts[0]:
            return qs[0]
        if t >= ts[-1]:
            return qs[-1]
        i = int(np.searchsorted(ts, t, side="right"))
        u = (t - ts[i - 1]) / (ts[i] - ts[i - 1])
        return slerp_wxyz(qs[i - 1], qs[i], u)

    return trajectory


def _rotvec_to_quat_wxyz(v: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.array([1.0, 0.5 * v[0], 0.5 * v[1], 0.5 * v[2]])
    axis = v / angle
    return np.concatenate([[math.cos(0.5 * angle)], math.sin(0.5 * angle) * axis])


@dataclass(frozen=True)
class NoiseModel:
    """Measurement errors: ``q_meas = q_true ⊗ exp(bias) ⊗ exp(noise)`` (rotations in IMU axes).

    ``orientation_sigma_rad``: std of white noise per axis; ``bias_rotvec_rad``: a constant
    rotation vector; ``accel_sigma_mps2``: RVC acceleration noise.
    """

    orientation_sigma_rad: float = 0.0
    bias_rotvec_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_sigma_mps2: float = 0.0


@dataclass(frozen=True)
class FaultModel:
    """Faults to inject. Times are seconds since :meth:`start`.

    - ``corrupt_byte_fraction``: each emitted byte replaced by a random other byte with this
      probability;
    - ``drop_frame_fraction``: frames not sent (their sequence number still advances);
    - ``stop_after_s``: go silent (port stays open) from this time on;
    - ``vanish_after_s``: the port disappears (pty closed, symlink removed);
    - ``return_after_s``: the port comes back (new pty behind the same symlink, sensor reboots).
    """

    corrupt_byte_fraction: float = 0.0
    drop_frame_fraction: float = 0.0
    stop_after_s: float | None = None
    vanish_after_s: float | None = None
    return_after_s: float | None = None


class _PtyEmulator(abc.ABC):
    """Pty, symlink, pacing thread and fault injection shared by both emulators, and the
    accelerometer's reading: ``specific_force(t_s)`` (m/s², IMU axes, e.g.
    :meth:`payload_app.sim.world.SimWorld.imu_specific_force`: the tip's own motion
    included), else gravity alone at the frame's orientation (a sensor at rest, in a world
    frame whose z is up). The noise model's constant bias rotates it as it rotates the
    orientation (one sensor); ``accel_sigma_mps2`` adds white noise."""

    def __init__(
        self,
        trajectory: Trajectory,
        *,
        rate_hz: float,
        noise: NoiseModel | None = None,
        faults: FaultModel | None = None,
        link_path: str | None = None,
        seed: int | None = 0,
        specific_force: Trajectory | None = None,
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ImuConfigError("imu.rate_hz", f"must be a positive number, got {rate_hz}")
        self.trajectory = trajectory
        self.specific_force = specific_force
        self.rate_hz = float(rate_hz)
        self.noise = noise or NoiseModel()
        self.faults = faults or FaultModel()
        self._rng = np.random.default_rng(seed)
        self._tmpdir: str | None = None
        self._remove_tmpdir: weakref.finalize | None = None
        if link_path is None:
            self._tmpdir = tempfile.mkdtemp(prefix="bno08x-emu-")
            link_path = os.path.join(self._tmpdir, "tty")
            # an emulator never started or never stopped leaves no folder behind either:
            # removed at stop(), when collected, or at interpreter exit, whichever comes first
            self._remove_tmpdir = weakref.finalize(self, shutil.rmtree, self._tmpdir, True)
        self.link_path = link_path
        self._master: int | None = None
        self._slave: int | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._t0 = 0.0
        self.frames_sent = 0
        self.frames_dropped = 0
        self.bytes_corrupted = 0
        self.bytes_unsent = 0  # nobody reading and the pty buffer full
        self.vanished = False
        self._vanish_done = False
        self._return_done = False

    # -- port lifecycle ---------------------------------------------------------------------
    @property
    def port(self) -> str:
        """The path to open with pyserial (a symlink to the pty slave)."""
        return self.link_path

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        tmp = self.link_path + ".new"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.link_path)
        self.vanished = False

    def _close_pty(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.link_path)
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None

    def vanish(self) -> None:
        """Make the port disappear now (like unplugging a USB adapter)."""
        with self._lock:
            self._close_pty()
            self.vanished = True

    def restore(self) -> None:
        """Bring the port back (same :attr:`port` path) and reboot the sensor."""
        with self._lock:
            if self._master is None:
                self._open_pty()
            self._on_boot()

    def reboot(self) -> None:
        """The sensor resets by itself (brown-out): boot output again, configuration lost."""
        with self._lock:
            self._on_boot()

    def start(self) -> _PtyEmulator:
        if self._remove_tmpdir is not None and not self._remove_tmpdir.alive:
            assert self._tmpdir is not None  # started again after stop(): a folder again
            os.makedirs(self._tmpdir, exist_ok=True)
            self._remove_tmpdir = weakref.finalize(self, shutil.rmtree, self._tmpdir, True)
        self._open_pty()
        self._t0 = time.monotonic()
        self._on_boot()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=type(self).__name__, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        with self._lock:
            self._close_pty()
        if self._remove_tmpdir is not None:
            self._remove_tmpdir()

    def __enter__(self) -> _PtyEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def elapsed_s(self) -> float:
        return time.monotonic() - self._t0

    # -- byte output with faults -------------------------------------------------------------
    def _corrupt(self, data: bytes) -> bytes:
        p = self.faults.corrupt_byte_fraction
        if p <= 0.0:
            return data
        arr = bytearray(data)
        hits = np.nonzero(self._rng.random(len(arr)) < p)[0]
        for i in hits:
            arr[i] ^= int(self._rng.integers(1, 256))
        self.bytes_corrupted += len(hits)
        return bytes(arr)

    def _write(self, data: bytes) -> None:
        """Write bytes to the pty master (with corruption); never blocks, never raises."""
        data = self._corrupt(data)
        if self._master is None:
            return
        try:
            n = os.write(self._master, data)
            self.bytes_unsent += len(data) - n
        except BlockingIOError:
            self.bytes_unsent += len(data)
        except OSError:
            self.bytes_unsent += len(data)

    def _emit_frame(self, frame: bytes) -> None:
        if (
            self.faults.drop_frame_fraction > 0
            and self._rng.random() < self.faults.drop_frame_fraction
        ):
            self.frames_dropped += 1
            return
        self._write(frame)
        self.frames_sent += 1

    def measured_orientation(self, t_s: float, true_wxyz: np.ndarray | None = None
                             ) -> np.ndarray:
        """Trajectory at ``t_s`` (or ``true_wxyz``) with the noise model applied, (w, x, y,
        z), w ≥ 0."""
        q = quat_normalize(self.trajectory(t_s) if true_wxyz is None else true_wxyz)
        bias = np.asarray(self.noise.bias_rotvec_rad, dtype=float)
        if np.any(bias):
            q = quat_multiply_wxyz(q, _rotvec_to_quat_wxyz(bias))
        if self.noise.orientation_sigma_rad > 0:
            v = self._rng.normal(0.0, self.noise.orientation_sigma_rad, 3)
            q = quat_multiply_wxyz(q, _rotvec_to_quat_wxyz(v))
        q = quat_normalize(q)
        return -q if q[0] < 0 else q

    def measured_specific_force(self, t_s: float, q_measured: np.ndarray,
                                true_imu: np.ndarray | None = None) -> np.ndarray:
        """The accelerometer's reading (m/s², IMU axes) for a frame at ``t_s`` whose measured
        orientation is ``q_measured``, without white noise (see the class docstring);
        ``true_imu``: the true specific force of the frame's instant, if known (else the
        ``specific_force`` trajectory's at ``t_s``)."""
        if self.specific_force is None:
            # at rest: +g along the world's up axis (the BNO08x world is z-up)
            return quat_wxyz_to_matrix(q_measured).T @ np.array([0.0, 0.0, GRAVITY_MPS2])
        f_imu = np.asarray(self.specific_force(t_s) if true_imu is None else true_imu,
                           dtype=float)
        bias = np.asarray(self.noise.bias_rotvec_rad, dtype=float)
        if np.any(bias):  # the sensor's axes are where its biased orientation says
            f_imu = quat_wxyz_to_matrix(_rotvec_to_quat_wxyz(bias)).T @ f_imu
        return f_imu

    def accelerometer_reading(self, t_s: float, q_measured: np.ndarray,
                              true_imu: np.ndarray | None = None) -> np.ndarray:
        """:meth:`measured_specific_force` with the noise model's white noise: what a frame
        sends."""
        f_imu = self.measured_specific_force(t_s, q_measured, true_imu)
        if self.noise.accel_sigma_mps2 > 0:
            f_imu = f_imu + self._rng.normal(0.0, self.noise.accel_sigma_mps2, 3)
        return f_imu

    # -- the pacing loop ---------------------------------------------------------------------
    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            t = self.elapsed_s()
            f = self.faults
            if f.vanish_after_s is not None and t >= f.vanish_after_s and not self._vanish_done:
                self._vanish_done = True
                self.vanish()
            if (
                f.return_after_s is not None
                and self._vanish_done
                and not self._return_done
                and t >= f.return_after_s
            ):
                self._return_done = True
                self.restore()
            with self._lock:
                self._poll_host()
                silent = f.stop_after_s is not None and t >= f.stop_after_s
                if not self.vanished and not silent:
                    self._scheduled_s = next_t - self._t0  # when this frame is due
                    self._tick(t)
            period = self._period_s()
            next_t += period
            now = time.monotonic()
            if next_t < now - period:
                # This thread was late (a loaded machine): the frames it could not sample on
                # time are missed, not sent in a burst of one instant's orientation. A sensor
                # keeps its rate; the host's reader is what falls behind, and it finds the
                # frames spaced by the period (what RvcParser's back-dating assumes).
                missed = int((now - next_t) / period)
                self._missed(missed)
                next_t += missed * period
            self._wait(max(0.0, next_t - now))

    def _wait(self, timeout_s: float) -> None:
        master = self._master
        if master is None or not self._reads_host():
            self._stop.wait(timeout_s)
            return
        with contextlib.suppress(OSError, ValueError):
            select.select([master], [], [], timeout_s)

    # -- hooks for the concrete emulators ----------------------------------------------------
    def _missed(self, frames: int) -> None:
        """``frames`` sample times passed while the emulator could not run."""
        return

    def _period_s(self) -> float:
        return 1.0 / self.rate_hz

    def _reads_host(self) -> bool:
        return False

    def _poll_host(self) -> None:
        return

    def _on_boot(self) -> None:
        return

    @abc.abstractmethod
    def _tick(self, t_s: float) -> None:
        """Send what is due at ``t_s`` (each emulator its own frames)."""


class RvcEmulator(_PtyEmulator):
    """BNO08x in UART-RVC mode on a pty: banner at boot, then frames at ``rate_hz`` (100).

    The frames' acceleration is the accelerometer's specific force ``a − g`` in IMU axes
    (:meth:`accelerometer_reading`, called right after the frame's orientation); it is sent
    in mg, as the sensor does.
    """

    def __init__(
        self,
        trajectory: Trajectory,
        *,
        rate_hz: float = 100.0,
        noise: NoiseModel | None = None,
        faults: FaultModel | None = None,
        link_path: str | None = None,
        seed: int | None = 0,
        banner: bool = True,
        specific_force: Trajectory | None = None,
    ) -> None:
        super().__init__(
            trajectory, rate_hz=rate_hz, noise=noise, faults=faults, link_path=link_path,
            seed=seed, specific_force=specific_force,
        )
        self.banner = banner
        self._index = 0
        #: the last frame's true sample: (time, orientation, specific force in IMU axes)
        self._last_true: tuple[float, np.ndarray, np.ndarray | None] | None = None
        self._on_time_force: np.ndarray | None = None

    def _on_boot(self) -> None:
        self._index = 0
        if self.banner:
            self._write(RVC_BANNER)

    def _on_time_orientation(self, t_s: float) -> np.ndarray:
        """The true orientation at the time this frame was due (``_scheduled_s``), when the
        thread runs late (by up to a period): interpolated between the previous frame's
        sample and now. A sensor samples on its own clock; a late emulator thread must not
        report a later instant as the due one (the host stamps frames on that grid)."""
        q_now = quat_normalize(self.trajectory(t_s))
        # the accelerometer of the same instant (a frame carries both from one sample): at a
        # thread 5 ms late the tip's acceleration at top speed moves by metres per second²
        f_now = (None if self.specific_force is None
                 else np.asarray(self.specific_force(t_s), dtype=float))
        due = getattr(self, "_scheduled_s", t_s)
        prev = self._last_true
        self._last_true = (t_s, q_now, f_now)
        self._on_time_force = f_now
        if prev is None or not prev[0] < due < t_s - 1e-4:
            return q_now
        u = (due - prev[0]) / (t_s - prev[0])
        if f_now is not None and prev[2] is not None:
            self._on_time_force = prev[2] + u * (f_now - prev[2])
        q0 = prev[1] if float(np.dot(prev[1], q_now)) >= 0.0 else -prev[1]
        return quat_normalize(q0 + u * (q_now - q0))  # nlerp over ≤ 2 periods

    def frame_at(self, t_s: float) -> bytes:
        """The next RVC frame for time ``t_s`` (advances the index)."""
        q = self.measured_orientation(t_s, self._on_time_orientation(t_s))
        yaw, pitch, roll = quat_wxyz_to_ypr_zyx(q)
        f_imu = self.accelerometer_reading(t_s, q, self._on_time_force)
        accel_mg = tuple(round(float(a) / GRAVITY_MPS2 * 1000.0) for a in f_imu)
        frame = encode_rvc_frame(
            self._index,
            math.degrees(yaw),
            math.degrees(pitch),
            math.degrees(roll),
            accel_mg,  # type: ignore[arg-type]
        )
        self._index = (self._index + 1) & 0xFF
        return frame

    def _tick(self, t_s: float) -> None:
        self._emit_frame(self.frame_at(t_s))

    def _missed(self, frames: int) -> None:
        self._index = (self._index + frames) & 0xFF  # the host sees them as dropped frames


MIN_REPORT_INTERVAL_US = 2500  # 400 Hz


class ShtpEmulator(_PtyEmulator):
    """BNO08x in UART-SHTP mode on a pty (see the module docstring for what it answers).

    Streams nothing until the host enables a rotation report with Set Feature, like the sensor.
    ``host_commands`` lists (report id, interval µs) of the Set Feature commands received.
    Once the host enables the accelerometer (0x01) too, each rotation report's cargo carries an
    accelerometer record first (:meth:`accelerometer_reading` at the same instant, Q8 m/s²):
    the emulator reports both at the rotation report's interval.
    """

    def __init__(
        self,
        trajectory: Trajectory,
        *,
        noise: NoiseModel | None = None,
        faults: FaultModel | None = None,
        link_path: str | None = None,
        seed: int | None = 0,
        accuracy_rad: float = 0.05,
        accuracy_status: int = 3,
        specific_force: Trajectory | None = None,
    ) -> None:
        super().__init__(
            trajectory, rate_hz=100.0, noise=noise, faults=faults, link_path=link_path,
            seed=seed, specific_force=specific_force,
        )
        self.accuracy_rad = accuracy_rad
        self.accuracy_status = accuracy_status
        self._host = sh.UartFrameDecoder()
        self._channel_seq = [0] * 6
        self._report_seq: dict[int, int] = {}
        self.enabled_report: int | None = None
        self.report_interval_us = 0
        self.accel_enabled = False
        self.host_commands: list[tuple[int, int]] = []
        self.host_bytes = 0
        self.boots = 0

    def _reads_host(self) -> bool:
        return True

    def _period_s(self) -> float:
        if self.enabled_report is None or self.report_interval_us <= 0:
            return 0.01
        return self.report_interval_us * 1e-6

    def _send(self, channel: int, cargo: bytes) -> bytes:
        seq = self._channel_seq[channel]
        self._channel_seq[channel] = (seq + 1) & 0xFF
        return sh.shtp_message(channel, seq, cargo)

    def _on_boot(self) -> None:
        self.boots += 1
        self._channel_seq = [0] * 6
        self._report_seq.clear()
        self.enabled_report = None
        self.report_interval_us = 0
        self.accel_enabled = False
        self._host = sh.UartFrameDecoder()
        # Advertisement: 0x00 then TLVs (tag 1 GUID, tag 2 max cargo write, tag 3 max read).
        advert = bytes([0x00, 1, 4, 0, 0, 0, 0, 2, 2, 0x00, 0x01, 3, 2, 0x00, 0x01])
        self._write(self._send(sh.CHANNEL_COMMAND, advert))
        self._write(self._send(sh.CHANNEL_EXECUTABLE, bytes([sh.EXECUTABLE_RESET_COMPLETE])))
        init = bytes([sh.COMMAND_RESPONSE, 0, sh.SH2_CMD_INITIALIZE | sh.SH2_INIT_UNSOLICITED])
        self._write(self._send(sh.CHANNEL_CONTROL, init + bytes(13)))

    def _poll_host(self) -> None:
        master = self._master
        if master is None:
            return
        while True:
            try:
                data = os.read(master, 4096)
            except (BlockingIOError, OSError):
                return
            if not data:
                return
            self.feed_host(data)

    def feed_host(self, data: bytes) -> None:
        """Handle bytes from the host (Set/Get Feature, Product ID, reset)."""
        self.host_bytes += len(data)
        for protocol, payload in self._host.feed(data):
            if protocol != sh.PROTOCOL_SHTP or len(payload) < 5:
                continue
            channel, cargo = payload[2], payload[4:]
            if channel == sh.CHANNEL_EXECUTABLE and cargo[0] == sh.EXECUTABLE_RESET:
                self._on_boot()
                continue
            if channel != sh.CHANNEL_CONTROL:
                continue
            cmd = sh.parse_host_command(cargo)
            if cmd is not None:
                report_id, interval_us = cmd
                self.host_commands.append(cmd)
                if report_id == sh.REPORT_ACCELEROMETER:
                    self.accel_enabled = interval_us > 0
                if interval_us == 0:
                    if self.enabled_report == report_id:
                        self.enabled_report = None
                    actual = 0
                else:
                    actual = max(MIN_REPORT_INTERVAL_US, interval_us)
                    if report_id in (sh.REPORT_ROTATION_VECTOR, sh.REPORT_GAME_ROTATION_VECTOR):
                        self.enabled_report = report_id
                        self.report_interval_us = actual
                self._write(
                    self._send(sh.CHANNEL_CONTROL, sh.get_feature_response(report_id, actual))
                )
            elif cargo[0] == sh.GET_FEATURE_REQUEST and len(cargo) >= 2:
                fid = cargo[1]
                enabled = fid == self.enabled_report or (
                    fid == sh.REPORT_ACCELEROMETER and self.accel_enabled)
                interval = self.report_interval_us if enabled else 0
                self._write(self._send(sh.CHANNEL_CONTROL, sh.get_feature_response(fid, interval)))
            elif cargo[0] == sh.PRODUCT_ID_REQUEST:
                pid = bytes([sh.PRODUCT_ID_RESPONSE, 0, 3, 2]) + (10004563).to_bytes(4, "little")
                pid += (400).to_bytes(4, "little") + (13).to_bytes(2, "little") + bytes(2)
                self._write(self._send(sh.CHANNEL_CONTROL, pid))

    def frame_at(self, t_s: float) -> bytes | None:
        """The next report message for ``t_s`` (None if no report is enabled)."""
        rid = self.enabled_report
        if rid is None:
            return None
        q = self.measured_orientation(t_s)
        seq = self._report_seq.get(rid, 0)
        self._report_seq[rid] = (seq + 1) & 0xFF
        rec = sh.rotation_report(
            rid,
            seq,
            (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
            accuracy_status=self.accuracy_status,
            accuracy_rad=self.accuracy_rad,
        )
        if self.accel_enabled:
            aseq = self._report_seq.get(sh.REPORT_ACCELEROMETER, 0)
            self._report_seq[sh.REPORT_ACCELEROMETER] = (aseq + 1) & 0xFF
            f = self.accelerometer_reading(t_s, q)
            rec = sh.accelerometer_report(
                aseq, (float(f[0]), float(f[1]), float(f[2])),
                accuracy_status=self.accuracy_status) + rec
        return self._send(sh.CHANNEL_REPORTS, sh.base_timestamp_record(0) + rec)

    def _tick(self, t_s: float) -> None:
        frame = self.frame_at(t_s)
        if frame is not None:
            self._emit_frame(frame)
