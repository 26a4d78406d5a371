"""IMU sources behind one interface, chosen by the ``[imu]`` config's ``driver``.

- ``"bno08x-rvc"`` -> :class:`RvcSerialSource` (pyserial, 115200 8N1, UART-RVC frames);
- ``"bno08x-shtp"`` -> :class:`ShtpSerialSource` (pyserial, 3 Mbit/s, SH-2 rotation vector or
  game rotation vector and the accelerometer, configured with Set Feature; host bytes ≥ 100 µs
  apart);
- ``"emulated"`` -> :class:`~estimation.imu.emulated.EmulatedImuSource` (an emulator on a pty
  read through the real serial source, or ``emulated_protocol = "direct"`` for in-process
  samples; in its own module, which :func:`~estimation.imu.factory.create_imu_source`
  imports only for this driver);
- ``"replay"`` -> :class:`ReplayImuSource` (a CSV recorded with :class:`ImuCsvRecorder`).

Every source has ``read(timeout_s) -> list[ImuSample]`` (waits at most ``timeout_s``; returns
what arrived, possibly nothing), ``status()``, ``drain_events()`` and ``close()``. Serial
sources never raise when the port vanishes: they report it (``events``, ``status().connected``)
and reopen it with exponential back-off.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import select
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, Literal, Protocol, get_args

import serial

from continuum_payload.schema import parse_section, setting
from estimation.imu import shtp_parser as sh
from estimation.imu.errors import ImuConfigError, ImuReplayError
from estimation.imu.rvc_parser import RVC_FRAME_PERIOD_S, RvcParser
from estimation.imu.sample import CSV_COLUMNS, ImuSample, sample_from_row, sample_to_row
from estimation.imu.shtp_parser import ShtpParser

SHTP_REPORTS = {
    "rotation-vector": sh.REPORT_ROTATION_VECTOR,
    "game-rotation-vector": sh.REPORT_GAME_ROTATION_VECTOR,
}
HOST_BYTE_GAP_S = 100e-6
SHTP_MAX_RATE_HZ = 400.0  # the BNO08x's fastest rotation-vector report (2.5 ms)


@dataclass(frozen=True)
class SourceStatus:
    """A snapshot of a source's health."""

    driver: str
    connected: bool
    reconnects: int
    last_error: str | None
    samples: int
    counters: dict[str, int] = field(default_factory=dict)
    last_sample_age_s: float | None = None  # None before the first sample; watch it for silence


class ImuSource(ABC):
    """The interface the app reads the tip IMU through."""

    driver: str = "imu"

    def __init__(self) -> None:
        self._events: list[str] = []
        self.samples_read = 0
        self.last_sample_t_s: float | None = None  # host monotonic time of the newest sample

    def _age(self) -> float | None:
        t = self.last_sample_t_s
        return None if t is None else time.monotonic() - t

    def _count(self, samples: list[ImuSample]) -> list[ImuSample]:
        if samples:
            self.samples_read += len(samples)
            self.last_sample_t_s = time.monotonic()
        return samples

    @abstractmethod
    def read(self, timeout_s: float = 0.1) -> list[ImuSample]:
        """Samples that arrived, waiting up to ``timeout_s`` for the first; may be empty."""

    @abstractmethod
    def status(self) -> SourceStatus: ...

    def close(self) -> None:  # noqa: B027 - optional hook; sources without resources keep it
        """Release the port/files; idempotent."""

    def drain_events(self) -> list[str]:
        """Human-readable events since the last call (port lost, reopened, sensor reset…)."""
        ev, self._events = self._events, []
        return ev

    def _event(self, text: str) -> None:
        self._events.append(text)
        if len(self._events) > 1000:
            del self._events[:-1000]

    def __enter__(self) -> ImuSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------------------------
# Serial transport


class SerialPort(Protocol):
    """The subset of ``serial.Serial`` the sources use (so tests can inject a fake)."""

    timeout: float | None

    def fileno(self) -> int: ...
    def read(self, size: int = 1) -> bytes: ...
    def write(self, data: bytes) -> int | None: ...
    def flush(self) -> None: ...
    def close(self) -> None: ...


SerialFactory = Callable[[str, int], SerialPort]


def open_serial(port: str, baud: int) -> SerialPort:
    """Open a real port with pyserial: 8N1, no flow control, non-blocking until a read."""
    return serial.Serial(  # type: ignore[return-value]
        port=port,
        baudrate=baud,
        bytesize=serial.EIGHTBITS,
        parity=serial.PARITY_NONE,
        stopbits=serial.STOPBITS_ONE,
        timeout=0,
        exclusive=True,
    )


def write_spaced(
    port: SerialPort,
    data: bytes,
    min_gap_s: float = HOST_BYTE_GAP_S,
    clock: Callable[[], float] = time.perf_counter,
) -> None:
    """Write ``data`` one byte at a time, each byte ≥ ``min_gap_s`` after the previous one.

    The BNO08x UART-SHTP datasheet requires host bytes separated by at least 100 µs. Each byte
    is flushed (drained onto the wire) before the gap is timed.
    """
    last = -math.inf
    for b in data:
        while clock() - last < min_gap_s:
            remaining = min_gap_s - (clock() - last)
            if remaining > 200e-6:
                time.sleep(remaining - 100e-6)
        port.write(bytes((b,)))
        port.flush()
        last = clock()


READ_CHUNK = 4096  # bytes per read: more than a burst of frames the OS buffers between reads


class _SerialImuSource(ImuSource):
    """Open/read/reconnect logic shared by the BNO08x serial sources."""

    def __init__(
        self,
        port: str,
        baud: int,
        parser: RvcParser | ShtpParser,
        *,
        serial_factory: SerialFactory = open_serial,
        backoff_initial_s: float = 0.05,
        backoff_max_s: float = 2.0,
    ) -> None:
        super().__init__()
        if not port:
            raise ImuConfigError("imu.port", f'is required with driver = "{self.driver}"')
        self.port = port
        self.baud = int(baud)
        self.parser = parser
        self._factory = serial_factory
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self._backoff = backoff_initial_s
        self._serial: SerialPort | None = None
        self._next_attempt = 0.0
        self.reconnects = 0
        self.open_failures = 0
        self.last_error: str | None = None
        self._ever_connected = False
        self._closed = False

    @property
    def connected(self) -> bool:
        return self._serial is not None

    def _try_open(self) -> bool:
        now = time.monotonic()
        if now < self._next_attempt or self._closed:
            return False
        try:
            self._serial = self._factory(self.port, self.baud)
            self._serial.timeout = 0  # reads never block: read() waits in select
        except (serial.SerialException, OSError, ValueError) as exc:
            self.open_failures += 1
            self.last_error = f"cannot open {self.port}: {exc}"
            if self.open_failures == 1 or self.open_failures % 20 == 0:
                self._event(f"IMU port {self.port} unavailable ({exc}); retrying")
            self._next_attempt = now + self._backoff
            self._backoff = min(self.backoff_max_s, self._backoff * 2.0)
            return False
        if self._ever_connected:
            self.reconnects += 1
            self._event(f"IMU port {self.port} reopened (reconnect #{self.reconnects})")
        else:
            self._event(f"IMU port {self.port} opened at {self.baud} Bd")
        self._ever_connected = True
        self._backoff = self.backoff_initial_s
        self.open_failures = 0
        self.parser.reset_sequence()
        try:
            self._on_open(self._serial)
        except (serial.SerialException, OSError) as exc:
            self._lost(exc)
            return False
        return True

    def _lost(self, exc: BaseException) -> None:
        self.last_error = f"lost {self.port}: {exc}"
        self._event(f"IMU port {self.port} lost ({exc}); reopening with back-off")
        if self._serial is not None:
            with contextlib.suppress(Exception):
                self._serial.close()
        self._serial = None
        self._next_attempt = time.monotonic() + self._backoff
        self._backoff = min(self.backoff_max_s, self._backoff * 2.0)

    def _on_open(self, port: SerialPort) -> None:
        """Hook: configure the sensor right after the port opened."""

    def _after_read(self, port: SerialPort) -> None:
        """Hook: periodic protocol housekeeping (e.g. re-sending a configuration)."""

    def read(self, timeout_s: float = 0.1) -> list[ImuSample]:
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            if self._serial is None and not self._try_open():
                wait = min(deadline, self._next_attempt) - time.monotonic()
                if time.monotonic() >= deadline:
                    return []
                time.sleep(max(0.0, min(wait, 0.05)))
                continue
            ser = self._serial
            assert ser is not None
            remaining = deadline - time.monotonic()
            try:
                # Wait here, read with pyserial in its non-blocking mode (timeout 0, set at
                # open): one select and one read of everything that arrived, per frame, where
                # read(1) + in_waiting + read(n) cost two reads, an ioctl and a second select.
                ready, _, _ = select.select([ser.fileno()], [], [], max(0.0, min(remaining, 0.1)))
                data = ser.read(READ_CHUNK) if ready else b""
                t_arrival = time.monotonic()
                samples = self.parser.feed(data, t_arrival) if data else []
                self._after_read(ser)
            except (serial.SerialException, OSError, ValueError) as exc:
                self._lost(exc)
                samples = []
            if samples:
                return self._count(samples)
            if time.monotonic() >= deadline:
                return []

    def status(self) -> SourceStatus:
        return SourceStatus(
            driver=self.driver,
            connected=self.connected,
            reconnects=self.reconnects,
            last_error=self.last_error,
            samples=self.samples_read,
            counters=self.parser.counters(),
            last_sample_age_s=self._age(),
        )

    def close(self) -> None:
        self._closed = True
        if self._serial is not None:
            with contextlib.suppress(Exception):
                self._serial.close()
        self._serial = None


class RvcSerialSource(_SerialImuSource):
    """A BNO08x in UART-RVC mode on a serial port (115200 8N1, 100 Hz; receive only)."""

    driver = "bno08x-rvc"

    def __init__(
        self, port: str, baud: int = 115200, *, allow_motion_bytes: bool = False,
        frame_period_s: float = RVC_FRAME_PERIOD_S, **kwargs: Any
    ) -> None:
        super().__init__(port, baud, RvcParser(allow_motion_bytes=allow_motion_bytes,
                                               frame_period_s=frame_period_s), **kwargs)


class ShtpSerialSource(_SerialImuSource):
    """A BNO08x in UART-SHTP mode (3 Mbit/s): enables a rotation report and the accelerometer
    and reads them.

    After opening the port, and again whenever the sensor reports a reset, it sends Set Feature
    for ``report`` at ``rate_hz`` (≤ 400), then for the accelerometer (0x01) at the same rate,
    and waits for the Get Feature Responses; for a report without one within
    ``configure_timeout_s`` it sends that command again. ``configured`` tells whether the
    sensor confirmed the rotation report (``confirmed_interval_us`` is the interval it
    reported), ``accel_configured`` the accelerometer. Each rotation sample carries the
    accelerometer reading the parser paired with it (within 1.5 report periods, see
    :class:`~estimation.imu.shtp_parser.ShtpParser`), else none (the estimators then take
    the base's load for the tip mass).
    """

    driver = "bno08x-shtp"

    def __init__(
        self,
        port: str,
        baud: int = 3_000_000,
        *,
        report: str = "game-rotation-vector",
        rate_hz: float = 100.0,
        configure_timeout_s: float = 0.5,
        host_byte_gap_s: float = HOST_BYTE_GAP_S,
        **kwargs: Any,
    ) -> None:
        if report not in SHTP_REPORTS:
            raise ImuConfigError(
                "imu.report", f"must be one of {sorted(SHTP_REPORTS)}, got {report!r}")
        if not (math.isfinite(rate_hz) and 0 < rate_hz <= SHTP_MAX_RATE_HZ):
            raise ImuConfigError(
                "imu.rate_hz", f"must be in (0, {SHTP_MAX_RATE_HZ:g}] for SH-2, got {rate_hz}")
        super().__init__(port, baud, ShtpParser(accel_max_age_s=1.5 / rate_hz), **kwargs)
        self.report = report
        self.report_id = SHTP_REPORTS[report]
        self.rate_hz = float(rate_hz)
        self.report_interval_us = round(1e6 / rate_hz)
        self.configure_timeout_s = configure_timeout_s
        self.host_byte_gap_s = host_byte_gap_s
        self._seq_ch2 = 0
        self._sent_at: float | None = None
        self._resets_seen = 0
        self.configured = False
        self.accel_configured = False
        self.confirmed_interval_us: int | None = None
        self.configure_attempts = 0

    def _send_set_feature(self, port: SerialPort) -> None:
        """Set Feature for each report the sensor has not confirmed (the rotation one first)."""
        for report_id, done in ((self.report_id, self.configured),
                                (sh.REPORT_ACCELEROMETER, self.accel_configured)):
            if done:
                continue
            frame = sh.set_feature_packet(self._seq_ch2, report_id, self.report_interval_us)
            self._seq_ch2 = (self._seq_ch2 + 1) & 0xFF
            write_spaced(port, frame, self.host_byte_gap_s)
        self._sent_at = time.monotonic()
        self.configure_attempts += 1

    def _on_open(self, port: SerialPort) -> None:
        self.configured = self.accel_configured = False
        self._resets_seen = self.parser.events.resets  # type: ignore[union-attr]
        self._send_set_feature(port)

    def _after_read(self, port: SerialPort) -> None:
        events = self.parser.events  # type: ignore[union-attr]
        for resp in events.feature_responses:
            if resp.report_id == self.report_id:
                self.confirmed_interval_us = resp.report_interval_us
                self.configured = resp.report_interval_us > 0
            elif resp.report_id == sh.REPORT_ACCELEROMETER:
                self.accel_configured = resp.report_interval_us > 0
            else:
                continue
            self._event(
                f"BNO08x confirmed report 0x{resp.report_id:02X} every "
                f"{resp.report_interval_us} us"
            )
        events.feature_responses.clear()
        if events.resets != self._resets_seen:
            self._resets_seen = events.resets
            self.configured = self.accel_configured = False
            self._event("BNO08x reset reported; re-sending the report configuration")
            self._send_set_feature(port)
            return
        if (
            not (self.configured and self.accel_configured)
            and self._sent_at is not None
            and time.monotonic() - self._sent_at > self.configure_timeout_s
        ):
            self._send_set_feature(port)


# --------------------------------------------------------------------------------------------
# Recording and replay


class ImuCsvRecorder:
    """Append samples to a CSV (header first), flushed per call, for later replay."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._fh = self.path.open("a", newline="", encoding="utf-8")
        self._writer = csv.writer(self._fh)
        if new:
            self._writer.writerow(CSV_COLUMNS)
            self._fh.flush()

    def write(self, samples: Iterable[ImuSample]) -> None:
        for s in samples:
            self._writer.writerow(sample_to_row(s))
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> ImuCsvRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_samples_csv(path: str | os.PathLike[str], samples: Iterable[ImuSample]) -> None:
    """Write samples to a new CSV (overwriting)."""
    with Path(path).open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for s in samples:
            w.writerow(sample_to_row(s))


def read_samples_csv(path: str | os.PathLike[str]) -> list[ImuSample]:
    """All samples of a recorded CSV; raises :class:`ImuReplayError` naming line and column."""
    p = Path(path)
    if not p.is_file():
        raise ImuReplayError(f"IMU replay file not found: {p}")
    with p.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        missing = {"t_host_s", "qw", "qx", "qy", "qz"} - set(reader.fieldnames or [])
        if missing:
            raise ImuReplayError(f"IMU replay file {p} lacks columns {sorted(missing)}")
        return [sample_from_row(row, line=i + 2) for i, row in enumerate(reader)]


class ReplayImuSource(ImuSource):
    """Replays a recorded CSV. ``speed = 0``: as fast as read() is called (``batch`` samples
    per call); ``speed > 0``: paced at that multiple of real time. Samples keep their recorded
    ``t_host_s`` (so a recorded attitude log aligns). ``finished`` once all were returned."""

    driver = "replay"

    def __init__(
        self, path: str | os.PathLike[str], *, speed: float = 0.0, batch: int = 100
    ) -> None:
        super().__init__()
        if not (math.isfinite(speed) and speed >= 0):
            raise ImuConfigError("imu.replay_speed", f"must be ≥ 0, got {speed}")
        self.path = Path(path)
        self._samples = read_samples_csv(self.path)
        self.speed = float(speed)
        self.batch = max(1, int(batch))
        self._i = 0
        self._wall0: float | None = None

    @property
    def finished(self) -> bool:
        return self._i >= len(self._samples)

    def read(self, timeout_s: float = 0.1) -> list[ImuSample]:
        if self.finished:
            time.sleep(min(timeout_s, 0.01))
            return []
        if self.speed == 0.0:
            out = self._samples[self._i : self._i + self.batch]
            self._i += len(out)
            return self._count(out)
        if self._wall0 is None:
            self._wall0 = time.monotonic()
        t_rec0 = self._samples[0].t_host_s
        deadline = time.monotonic() + max(0.0, timeout_s)
        nxt = self._samples[self._i]
        due = self._wall0 + (nxt.t_host_s - t_rec0) / self.speed
        if due > time.monotonic():
            time.sleep(max(0.0, min(due, deadline) - time.monotonic()))
        now_rec = t_rec0 + (time.monotonic() - self._wall0) * self.speed
        out = []
        while not self.finished and self._samples[self._i].t_host_s <= now_rec:
            out.append(self._samples[self._i])
            self._i += 1
        return self._count(out)

    def status(self) -> SourceStatus:
        return SourceStatus(
            self.driver,
            not self.finished,
            0,
            None,
            self.samples_read,
            {"remaining": len(self._samples) - self._i},
            self._age(),
        )


# --------------------------------------------------------------------------------------------
# Config and factory


_MOUNT_KEYS = ("mount_yaw_deg", "mount_pitch_deg", "mount_roll_deg")  # yaw, pitch, roll order


Driver = Literal["bno08x-rvc", "bno08x-shtp", "emulated", "replay"]
Report = Literal["game-rotation-vector", "rotation-vector"]
EmulatedProtocol = Literal["rvc", "shtp", "direct"]
DRIVERS: tuple[str, ...] = get_args(Driver)
#: serial rate of each BNO08x protocol, fixed by the sensor (datasheet 1.2.3 RVC, 1.2.5 SH-2)
FIXED_BAUD = {"bno08x-rvc": 115200, "bno08x-shtp": 3_000_000}


@dataclass(frozen=True, slots=True)
class ImuConfig:
    """``[imu]``: the tip IMU, the one schema of this section (the app's config uses it too).

    Mounting rotations are yaw/pitch/roll (Z-Y'-X'', deg): ``imu_in_tip_ypr_deg`` the IMU on
    the end disk, ``base_in_body_ypr_deg`` the arm base on the airframe (FRD),
    ``imuworld_in_ned_ypr_deg`` the sensor's world frame in NED (heading offset). Ranges are
    field metadata (:func:`continuum_payload.schema.setting`); what depends on the driver is
    checked by :meth:`check`.
    """

    driver: Driver = "emulated"
    port: str = ""
    baud: int = setting(0, 0, 12_000_000)  # 0 = the driver's default (115200 RVC, 3000000 SH-2)
    report: Report = "game-rotation-vector"
    rate_hz: float = setting(100.0, 1.0, 1000.0)  # at most 100 RVC, 400 SH-2: see check()
    emulated_protocol: EmulatedProtocol = "rvc"
    replay_file: str = ""  # CSV sample log (driver = "replay")
    replay_speed: float = setting(1.0, 0.0, 1e6)
    reconnect_backoff_max_s: float = setting(2.0, 0.01, 60.0)
    noise_deg: float = setting(0.0, 0.0, 90.0)  # emulated sensor's white orientation noise
    calibration_file: str = ""  # frame calibration (JSON); overrides the *_ypr_deg keys
    imu_in_tip_ypr_deg: tuple[float, ...] = setting((0.0, 0.0, 0.0), -360.0, 360.0)
    base_in_body_ypr_deg: tuple[float, ...] = setting((0.0, 0.0, 0.0), -360.0, 360.0)
    imuworld_in_ned_ypr_deg: tuple[float, ...] = setting((0.0, 0.0, 0.0), -360.0, 360.0)
    allow_motion_bytes: bool = False  # a BNO086 in RVC mode sends motion intent/request bytes

    @property
    def effective_baud(self) -> int:
        if self.baud:
            return self.baud
        return FIXED_BAUD.get(self.driver, FIXED_BAUD["bno08x-rvc"])  # emulated: the RVC rate

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["baud"] = self.effective_baud
        return d

    def check(self) -> None:
        """The checks across keys (each key's type and range are the parser's); raises
        :class:`ImuConfigError` naming the key. Files are not looked at (the app resolves
        relative paths first)."""
        d = self.driver
        if d in FIXED_BAUD and not self.port:
            raise ImuConfigError("imu.port", f'is required with driver = "{d}" '
                                 '(e.g. "/dev/ttyAMA1" or "/dev/serial0")')
        if d == "replay" and not self.replay_file:
            raise ImuConfigError("imu.replay_file", 'is required with driver = "replay"')
        fixed = FIXED_BAUD.get(d)
        if fixed is not None and self.baud not in (0, fixed):
            raise ImuConfigError(
                "imu.baud", f'is fixed at {fixed} for driver = "{d}" by the BNO08x (datasheet '
                f"1.2.3/1.2.5), got {self.baud}; set baud = {fixed} or leave it out")
        if d == "bno08x-rvc" and self.rate_hz > 100.0:
            raise ImuConfigError("imu.rate_hz", "UART-RVC streams at 100 Hz; use at most 100")
        if (d == "bno08x-shtp" or (d == "emulated" and self.emulated_protocol == "shtp")) \
                and self.rate_hz > SHTP_MAX_RATE_HZ:
            raise ImuConfigError("imu.rate_hz", f"SH-2 reports at most {SHTP_MAX_RATE_HZ:g} Hz; "
                                 f"got {self.rate_hz:g}")
        for key in ("imu_in_tip_ypr_deg", "base_in_body_ypr_deg", "imuworld_in_ned_ypr_deg"):
            if len(getattr(self, key)) != 3:
                raise ImuConfigError(f"imu.{key}",
                                     "must be 3 numbers [yaw, pitch, roll] in degrees")

    @classmethod
    def from_mapping(cls, raw: Mapping[str, Any], *, strict: bool = True) -> ImuConfig:
        """Validate a ``[imu]`` table as the app's config does (the same parser);
        :class:`ImuConfigError` names the key (``imu.rate_hz``) and the fix.

        Also accepts the mounting keys ``mount_roll_deg``, ``mount_pitch_deg``,
        ``mount_yaw_deg`` (the IMU in the tip frame, Z-Y'-X'') for ``imu_in_tip_ypr_deg``.
        ``strict = False`` ignores unknown keys (when the caller validated them already).
        """
        d = dict(raw)
        mount = {k: d.pop(k) for k in _MOUNT_KEYS if k in d}
        if mount:
            if "imu_in_tip_ypr_deg" in d:
                raise ImuConfigError(
                    "imu.imu_in_tip_ypr_deg", "give the mounting either as imu_in_tip_ypr_deg "
                    "or as mount_roll_deg/mount_pitch_deg/mount_yaw_deg, not both")
            d["imu_in_tip_ypr_deg"] = [mount.get(k, 0.0) for k in _MOUNT_KEYS]
        if not strict:
            known = {f.name for f in fields(cls)}
            d = {k: v for k, v in d.items() if k in known}
        cfg: ImuConfig = parse_section("imu", cls, d, error=ImuConfigError)
        cfg.check()
        return cfg


def imu_config_from(config: Mapping[str, Any] | ImuConfig | Any) -> ImuConfig:
    """An :class:`ImuConfig` from a ``[imu]`` mapping (strict), an ImuConfig (the app's parsed
    ``cfg.imu`` is one), or another dataclass with the same keys (unknown fields ignored)."""
    if isinstance(config, ImuConfig):
        return config
    if isinstance(config, Mapping):
        return ImuConfig.from_mapping(config)
    if is_dataclass(config) and not isinstance(config, type):
        raw = asdict(config)
        if raw.get("driver") == "bno08x-shtp" and raw.get("baud") == 115200:
            raw["baud"] = 0  # the app's generic default (an RVC rate): use the SHTP rate
        return ImuConfig.from_mapping(raw, strict=False)
    raise ImuConfigError("imu", f"must be a table, got {type(config).__name__}")
