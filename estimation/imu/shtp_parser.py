"""BNO08x SH-2 over UART (UART-SHTP): framing, SHTP packets, SH-2 reports (bytes only).

Layers, bottom up (BNO08x datasheet §1.2.3, SH-2 SHTP/Reference Manuals; layouts checked
against Adafruit_CircuitPython_BNO08x and CEVA's sh2 library):

1. **UART framing** (:class:`UartFrameDecoder`, :func:`encode_uart_frame`): each message is
   ``0x7E, protocol id, escaped payload, 0x7E``; inside, 0x7E and 0x7D are sent as 0x7D followed
   by the byte XOR 0x20. Protocol id 0x01 carries an SHTP packet (0x00 is the buffer-status
   query/answer, counted and ignored).
2. **SHTP packet**: header length LSB, length MSB (bit 15 = continuation, masked), channel,
   sequence number (per channel and direction), then cargo; length includes the 4-byte header.
   Channels: 0 SHTP command (advertisement), 1 executable (reset complete), 2 sensor-hub
   control, 3 input sensor reports, 4 wake reports, 5 gyro-integrated rotation vector.
3. **SH-2 reports**: on channel 3 the cargo is a base-timestamp record ``0xFB`` (u32, 100 µs)
   followed by sensor reports; rotation vector 0x05 (14 bytes) and game rotation vector 0x08
   (12 bytes) are ``id, sequence, status, delay, i, j, k, real`` (int16 Q14) and, for 0x05,
   ``accuracy`` (int16 Q12, rad). Status bits 1:0 are the accuracy (0 unreliable … 3 high);
   bits 7:2 are the delay's high 6 bits (delay in 100 µs). The accelerometer 0x01 (10 bytes)
   is ``id, sequence, status, delay, x, y, z`` (int16 Q8, m/s², sensor axes, gravity
   included: the specific force ``a − g``, +g up at rest; SH-2 Reference Manual 6.5.9, the
   same layout in Adafruit's and CEVA's drivers). On channel 2 the sensor answers a
   Set Feature command (0xFD, 17 bytes) with a Get Feature Response (0xFC, same layout).

The accelerometer is paired with the rotation report (:class:`ShtpParser`): a rotation sample
carries the newest accelerometer reading taken within ``accel_max_age_s`` of it (sensor time:
arrival minus the report's latency), the reading in the same cargo first; none otherwise.

The parser never opens a port; the transport writes :func:`set_feature_packet` bytes with the
datasheet's ≥100 µs gap between host bytes.
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass, field

from estimation.imu.errors import ImuArgumentError, ImuFrameError
from estimation.imu.sample import ImuSample

FLAG = 0x7E
ESCAPE = 0x7D
ESCAPE_XOR = 0x20
PROTOCOL_BSQ = 0x00
PROTOCOL_SHTP = 0x01

CHANNEL_COMMAND = 0
CHANNEL_EXECUTABLE = 1
CHANNEL_CONTROL = 2
CHANNEL_REPORTS = 3
CHANNEL_WAKE_REPORTS = 4
CHANNEL_GYRO_RV = 5

REPORT_ACCELEROMETER = 0x01
REPORT_ROTATION_VECTOR = 0x05
REPORT_GAME_ROTATION_VECTOR = 0x08
REPORT_GEOMAGNETIC_ROTATION_VECTOR = 0x09
GET_FEATURE_REQUEST = 0xFE
SET_FEATURE_COMMAND = 0xFD
GET_FEATURE_RESPONSE = 0xFC
BASE_TIMESTAMP = 0xFB
TIMESTAMP_REBASE = 0xFA
PRODUCT_ID_REQUEST = 0xF9
PRODUCT_ID_RESPONSE = 0xF8
COMMAND_REQUEST = 0xF2
COMMAND_RESPONSE = 0xF1
EXECUTABLE_RESET = 0x01  # host -> sensor on channel 1: reset
EXECUTABLE_RESET_COMPLETE = 0x01  # sensor -> host on channel 1
SH2_CMD_INITIALIZE = 0x04
SH2_INIT_UNSOLICITED = 0x80

Q14 = 1.0 / (1 << 14)
Q8 = 1.0 / (1 << 8)
Q12 = 1.0 / (1 << 12)
TIME_UNIT_S = 100e-6
MAX_SHTP_PACKET = 1024  # larger than any BNO08x packet (advertisement ≈ 300 bytes)
NORM_TOLERANCE = 0.02  # Q14 rounding leaves | |q| - 1 | < 2e-4 on a healthy report
MAX_LATENCY_S = 0.5  # a larger base-timestamp delta + delay is corrupt (no batching is used)
#: an accelerometer reading further than this (sensor time) from a rotation sample is not
#: paired with it (the source sets 1.5 report periods)
ACCEL_MAX_AGE_S = 0.015

#: Lengths of the channel-3/4 records (SH-2 Reference Manual, section 6.5), so unknown-to-us
#: reports inside one cargo can be skipped rather than ending the cargo.
REPORT_LENGTHS: dict[int, int] = {
    0x01: 10,  # accelerometer
    0x02: 10,  # gyroscope calibrated
    0x03: 10,  # magnetic field calibrated
    0x04: 10,  # linear acceleration
    0x05: 14,  # rotation vector
    0x06: 10,  # gravity
    0x07: 16,  # gyroscope uncalibrated
    0x08: 12,  # game rotation vector
    0x09: 14,  # geomagnetic rotation vector
    0x0F: 16,  # magnetic field uncalibrated
    0x14: 16,  # raw accelerometer
    0x15: 16,  # raw gyroscope
    0x16: 16,  # raw magnetometer
    0x28: 14,  # ARVR-stabilised rotation vector
    0x29: 12,  # ARVR-stabilised game rotation vector
    BASE_TIMESTAMP: 5,
    TIMESTAMP_REBASE: 5,
}
_ROTATION_REPORTS = {REPORT_ROTATION_VECTOR, REPORT_GAME_ROTATION_VECTOR, 0x09, 0x28, 0x29}
_HAS_ACCURACY = {REPORT_ROTATION_VECTOR, 0x09, 0x28}
_QUAT = struct.Struct("<hhhh")
_VEC3 = struct.Struct("<hhh")
_FEATURE = struct.Struct(
    "<BBBHIII"
)  # id, feature report id, flags, sensitivity, interval, batch, specific


# --------------------------------------------------------------------------------------------
# Encoders (host commands and the emulator's output)


def escape_bytes(payload: bytes | bytearray) -> bytes:
    """Escape 0x7E/0x7D as 0x7D, byte ^ 0x20."""
    out = bytearray()
    for b in payload:
        if b == FLAG or b == ESCAPE:
            out.append(ESCAPE)
            out.append(b ^ ESCAPE_XOR)
        else:
            out.append(b)
    return bytes(out)


def encode_uart_frame(payload: bytes | bytearray, protocol_id: int = PROTOCOL_SHTP) -> bytes:
    """``0x7E, protocol_id, escape(payload), 0x7E``."""
    return bytes([FLAG, protocol_id]) + escape_bytes(payload) + bytes([FLAG])


def build_shtp_packet(channel: int, sequence: int, cargo: bytes | bytearray) -> bytes:
    """SHTP packet: length (LE, header included), channel, sequence, cargo."""
    length = len(cargo) + 4
    if length > 0x7FFF:
        raise ImuFrameError(f"SHTP cargo too long: {len(cargo)} bytes")
    return struct.pack("<HBB", length, channel & 0xFF, sequence & 0xFF) + bytes(cargo)


def set_feature_command(
    report_id: int,
    report_interval_us: int,
    *,
    batch_interval_us: int = 0,
    feature_flags: int = 0,
    change_sensitivity: int = 0,
    sensor_specific: int = 0,
) -> bytes:
    """The 17-byte Set Feature command (0xFD) cargo for channel 2."""
    if not 0 < report_interval_us <= 0xFFFFFFFF:
        raise ImuArgumentError(f"report_interval_us must be in 1..2^32-1, got {report_interval_us}")
    return _FEATURE.pack(
        SET_FEATURE_COMMAND,
        report_id,
        feature_flags,
        change_sensitivity,
        report_interval_us,
        batch_interval_us,
        sensor_specific,
    )


def get_feature_response(
    report_id: int,
    report_interval_us: int,
    *,
    batch_interval_us: int = 0,
    feature_flags: int = 0,
    change_sensitivity: int = 0,
    sensor_specific: int = 0,
) -> bytes:
    """The 17-byte Get Feature Response (0xFC) cargo (what the sensor sends on channel 2)."""
    return _FEATURE.pack(
        GET_FEATURE_RESPONSE,
        report_id,
        feature_flags,
        change_sensitivity,
        report_interval_us,
        batch_interval_us,
        sensor_specific,
    )


def _q14(v: float) -> int:
    return max(-32768, min(32767, round(v * (1 << 14))))


def rotation_report(
    report_id: int,
    sequence: int,
    q_wxyz: tuple[float, float, float, float],
    *,
    accuracy_status: int = 3,
    delay_100us: int = 0,
    accuracy_rad: float = 0.0,
) -> bytes:
    """A rotation-vector (0x05, 14 bytes) or game-rotation-vector (0x08, 12 bytes) record.

    ``q_wxyz`` is scalar-first; it is written in SH-2 order (i, j, k, real).
    """
    w, x, y, z = q_wxyz
    status = _status_byte(accuracy_status, delay_100us)
    rec = bytes([report_id, sequence & 0xFF, status, delay_100us & 0xFF]) + _QUAT.pack(
        _q14(x), _q14(y), _q14(z), _q14(w)
    )
    if report_id in _HAS_ACCURACY:
        rec += struct.pack("<h", max(-32768, min(32767, round(accuracy_rad * (1 << 12)))))
    return rec


def _q8(v: float) -> int:
    return max(-32768, min(32767, round(v * (1 << 8))))


def _status_byte(accuracy_status: int, delay_100us: int) -> int:
    return (accuracy_status & 0x03) | ((delay_100us >> 8) & 0x3F) << 2


def accelerometer_report(
    sequence: int,
    accel_mps2: tuple[float, float, float],
    *,
    accuracy_status: int = 3,
    delay_100us: int = 0,
) -> bytes:
    """An accelerometer record (0x01, 10 bytes): ``accel_mps2`` in sensor axes, m/s², Q8."""
    x, y, z = accel_mps2
    return bytes(
        [REPORT_ACCELEROMETER, sequence & 0xFF, _status_byte(accuracy_status, delay_100us),
         delay_100us & 0xFF]
    ) + _VEC3.pack(_q8(x), _q8(y), _q8(z))


def decode_accelerometer_report(
    rec: bytes | bytearray | memoryview,
) -> tuple[int, int, int, tuple[float, float, float]]:
    """Decode one accelerometer record: (sequence, accuracy status, delay 100 µs,
    (x, y, z) m/s²). Raises :class:`ImuFrameError` if too short."""
    if len(rec) < 10 or rec[0] != REPORT_ACCELEROMETER:
        raise ImuFrameError(f"not a 10-byte SH-2 accelerometer record: {bytes(rec[:10]).hex()}")
    status = rec[2]
    delay = ((status & 0xFC) << 6) | rec[3]
    x, y, z = _VEC3.unpack_from(rec, 4)
    return rec[1], status & 0x03, delay, (x * Q8, y * Q8, z * Q8)


def base_timestamp_record(delta_100us: int = 0) -> bytes:
    """Base-timestamp reference record (0xFB, 5 bytes)."""
    return struct.pack("<BI", BASE_TIMESTAMP, delta_100us & 0xFFFFFFFF)


# --------------------------------------------------------------------------------------------
# UART framing decoder


class UartFrameDecoder:
    """Splits a UART-SHTP byte stream into (protocol id, unescaped payload) frames.

    Resynchronises on the next 0x7E after any error. Counters: ``frames``, ``framing_errors``
    (escape before a flag, bad escaped value, oversize frame, frame without protocol id),
    ``bytes_discarded`` (bytes outside frames, e.g. noise before the first flag).
    """

    def __init__(self, max_frame_len: int = 2 * MAX_SHTP_PACKET) -> None:
        self.max_frame_len = max_frame_len
        self._in_frame = False
        self._escape = False
        self._frame = bytearray()
        self.frames = 0
        self.framing_errors = 0
        self.bytes_discarded = 0

    def feed(self, data: bytes | bytearray | memoryview) -> list[tuple[int, bytes]]:
        out: list[tuple[int, bytes]] = []
        frame = self._frame
        for b in bytes(data):
            if b == FLAG:
                if self._in_frame and self._escape:
                    self.framing_errors += 1  # escape immediately before a flag
                elif self._in_frame and frame:
                    out.append((frame[0], bytes(frame[1:])))
                    self.frames += 1
                # A flag ends the current frame and may start the next (0x7E 0x7E = idle).
                self._in_frame = True
                self._escape = False
                frame.clear()
                continue
            if not self._in_frame:
                self.bytes_discarded += 1
                continue
            if self._escape:
                self._escape = False
                v = b ^ ESCAPE_XOR
                if v not in (FLAG, ESCAPE):
                    self.framing_errors += 1
                    self._abort()
                    continue
                frame.append(v)
            elif b == ESCAPE:
                self._escape = True
            else:
                frame.append(b)
            if len(frame) > self.max_frame_len:
                self.framing_errors += 1
                self._abort()
        return out

    def _abort(self) -> None:
        self._in_frame = False
        self._escape = False
        self._frame.clear()


# --------------------------------------------------------------------------------------------
# SH-2 parser


@dataclass(frozen=True, slots=True)
class FeatureResponse:
    """A Get Feature Response (0xFC): the sensor's view of a report's configuration."""

    t_host_s: float
    report_id: int
    feature_flags: int
    change_sensitivity: int
    report_interval_us: int
    batch_interval_us: int
    sensor_specific: int


@dataclass(slots=True)
class ShtpEvents:
    """Non-sample things the sensor said (read and clear them in the source)."""

    feature_responses: list[FeatureResponse] = field(default_factory=list)
    resets: int = 0  # reset-complete messages on channel 1 (boot or host reset)
    advertisements: int = 0  # SHTP advertisement on channel 0
    initialize_responses: int = 0  # unsolicited SH-2 initialize (0xF1, command 0x84)
    product_ids: list[bytes] = field(default_factory=list)


def decode_rotation_report(
    rec: bytes | bytearray | memoryview,
) -> tuple[int, int, int, int, tuple[float, float, float, float], float | None]:
    """Decode one rotation record: (report id, sequence, accuracy status, delay 100 µs,
    q (w, x, y, z), accuracy rad or None). Raises :class:`ImuFrameError` if too short."""
    rid = rec[0]
    need = 14 if rid in _HAS_ACCURACY else 12
    if len(rec) < need:
        raise ImuFrameError(f"SH-2 report 0x{rid:02X} needs {need} bytes, got {len(rec)}")
    status = rec[2]
    delay = ((status & 0xFC) << 6) | rec[3]
    i, j, k, real = _QUAT.unpack_from(rec, 4)
    acc = struct.unpack_from("<h", rec, 12)[0] * Q12 if rid in _HAS_ACCURACY else None
    return rid, rec[1], status & 0x03, delay, (real * Q14, i * Q14, j * Q14, k * Q14), acc


class ShtpParser:
    """Incremental UART-SHTP parser: ``feed(bytes) -> list[ImuSample]`` (rotation reports).

    Counters: ``frames_ok`` SHTP packets accepted; ``framing_errors`` (UART framing);
    ``length_errors`` (header length disagrees with the frame, or a truncated record);
    ``unknown_reports`` records we cannot size (rest of that cargo skipped);
    ``dropped_reports`` lost reports according to each report id's sequence number;
    ``bad_timestamps`` reports whose latency exceeds ``MAX_LATENCY_S`` (latency set to None);
    ``bad_norm_reports`` rotation records whose quaternion norm is not ≈ 1 (corrupt, dropped);
    ``packet_sequence_gaps`` lost packets according to each channel's SHTP sequence number;
    ``bsq_frames`` buffer-status frames (protocol 0x00), ignored; ``accel_reports``
    accelerometer records read, ``accel_paired`` rotation samples that carry one (see the
    module docstring: within ``accel_max_age_s`` of the sample).
    Non-sample messages (feature responses, resets, advertisements) go to :attr:`events`.
    """

    source_name = "bno08x-shtp"

    def __init__(self, *, source_name: str | None = None,
                 accel_max_age_s: float = ACCEL_MAX_AGE_S) -> None:
        if source_name is not None:
            self.source_name = source_name
        self.accel_max_age_s = accel_max_age_s
        #: the newest accelerometer reading: (sensor time on the host clock, m/s²)
        self._accel: tuple[float, tuple[float, float, float]] | None = None
        self.accel_reports = 0
        self.accel_paired = 0
        self._uart = UartFrameDecoder()
        self._channel_seq: dict[int, int] = {}
        self._report_seq: dict[int, int] = {}
        self.events = ShtpEvents()
        self.frames_ok = 0
        self.length_errors = 0
        self.unknown_reports = 0
        self.dropped_reports = 0
        self.packet_sequence_gaps = 0
        self.bsq_frames = 0
        self.reports_ok = 0
        self.bad_norm_reports = 0
        self.bad_timestamps = 0

    @property
    def framing_errors(self) -> int:
        return self._uart.framing_errors

    @property
    def bytes_discarded(self) -> int:
        return self._uart.bytes_discarded

    def counters(self) -> dict[str, int]:
        return {
            "frames_ok": self.frames_ok,
            "reports_ok": self.reports_ok,
            "framing_errors": self.framing_errors,
            "length_errors": self.length_errors,
            "unknown_reports": self.unknown_reports,
            "dropped_reports": self.dropped_reports,
            "bad_norm_reports": self.bad_norm_reports,
            "bad_timestamps": self.bad_timestamps,
            "packet_sequence_gaps": self.packet_sequence_gaps,
            "bytes_discarded": self.bytes_discarded,
            "accel_reports": self.accel_reports,
            "accel_paired": self.accel_paired,
        }

    def reset_sequence(self) -> None:
        """Forget sequence numbers (after a reconnect or a sensor reset)."""
        self._channel_seq.clear()
        self._report_seq.clear()
        self._accel = None
        self._uart = UartFrameDecoder()

    def feed(
        self, data: bytes | bytearray | memoryview, t_host_s: float | None = None
    ) -> list[ImuSample]:
        if t_host_s is None:
            t_host_s = time.monotonic()
        out: list[ImuSample] = []
        for protocol, payload in self._uart.feed(data):
            if protocol == PROTOCOL_BSQ:
                self.bsq_frames += 1
                continue
            if protocol != PROTOCOL_SHTP or len(payload) < 4:
                self._uart.framing_errors += 1
                continue
            length = (payload[0] | (payload[1] << 8)) & 0x7FFF
            if length != len(payload):
                self.length_errors += 1
                continue
            channel, seq = payload[2], payload[3]
            last = self._channel_seq.get(channel)
            if last is not None:
                gap = (seq - last) & 0xFF
                if gap != 1:
                    self.packet_sequence_gaps += (gap - 1) & 0xFF
            self._channel_seq[channel] = seq
            self.frames_ok += 1
            cargo = memoryview(payload)[4:]
            if channel in (CHANNEL_REPORTS, CHANNEL_WAKE_REPORTS):
                self._sensor_cargo(cargo, t_host_s, out)
            elif channel == CHANNEL_CONTROL:
                self._control_cargo(cargo, t_host_s)
            elif channel == CHANNEL_EXECUTABLE:
                if len(cargo) >= 1 and cargo[0] == EXECUTABLE_RESET_COMPLETE:
                    self.events.resets += 1
                    self._report_seq.clear()
                    self._accel = None
            elif channel == CHANNEL_COMMAND:
                if len(cargo) >= 1 and cargo[0] == 0x00:
                    self.events.advertisements += 1
        return out

    def _control_cargo(self, cargo: memoryview, t_host_s: float) -> None:
        if not cargo:
            return
        rid = cargo[0]
        if rid == GET_FEATURE_RESPONSE:
            if len(cargo) < _FEATURE.size:
                self.length_errors += 1
                return
            _, fid, flags, sens, interval, batch, specific = _FEATURE.unpack_from(cargo, 0)
            self.events.feature_responses.append(
                FeatureResponse(t_host_s, fid, flags, sens, interval, batch, specific)
            )
        elif rid == COMMAND_RESPONSE:
            if len(cargo) >= 3 and cargo[2] == (SH2_CMD_INITIALIZE | SH2_INIT_UNSOLICITED):
                self.events.initialize_responses += 1
        elif rid == PRODUCT_ID_RESPONSE:
            self.events.product_ids.append(bytes(cargo))

    def _records(self, cargo: memoryview) -> list[tuple[int, memoryview, int]]:
        """The cargo's sensor records as (report id, record, base-timestamp delta in 100 µs
        before it); an unknown or truncated record ends the list (counted)."""
        out: list[tuple[int, memoryview, int]] = []
        pos, n = 0, len(cargo)
        base_delta = 0
        while pos < n:
            rid = cargo[pos]
            size = REPORT_LENGTHS.get(rid)
            if size is None:
                self.unknown_reports += 1
                break
            if pos + size > n:
                self.length_errors += 1
                break
            rec = cargo[pos : pos + size]
            pos += size
            if rid == BASE_TIMESTAMP:
                base_delta = struct.unpack_from("<I", rec, 1)[0]
            elif rid == REPORT_ACCELEROMETER or rid in _ROTATION_REPORTS:
                out.append((rid, rec, base_delta))
        return out

    def _sequence(self, rid: int, seq: int) -> int:
        """Reports of ``rid`` lost before this one (counted in ``dropped_reports``)."""
        dropped = 0
        last = self._report_seq.get(rid)
        if last is not None:
            dropped = ((seq - last) & 0xFF) - 1
            if dropped < 0:
                dropped = 0  # a repeated sequence number: not a loss
            self.dropped_reports += dropped
        self._report_seq[rid] = seq
        return dropped

    def _sensor_cargo(self, cargo: memoryview, t_host_s: float, out: list[ImuSample]) -> None:
        records = self._records(cargo)
        # the accelerometer first: a rotation record pairs with the reading of its own cargo
        for rid, rec, base_delta in records:
            if rid != REPORT_ACCELEROMETER:
                continue
            seq, _status, delay, accel = decode_accelerometer_report(rec)
            self._sequence(rid, seq)
            self.accel_reports += 1
            latency = (base_delta + delay) * TIME_UNIT_S
            t_sample = t_host_s - (latency if latency <= MAX_LATENCY_S else 0.0)
            if self._accel is None or t_sample >= self._accel[0]:
                self._accel = (t_sample, accel)
        for rid, rec, base_delta in records:
            if rid == REPORT_ACCELEROMETER:
                continue
            rid, seq, status, delay, q, acc = decode_rotation_report(rec)
            dropped = self._sequence(rid, seq)
            norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
            if abs(norm - 1.0) > NORM_TOLERANCE:
                # UART-SHTP has no checksum: a unit quaternion far from norm 1 is a corrupt
                # record (a flipped high byte); a flipped low byte (< 0.016) can pass.
                self.bad_norm_reports += 1
                continue
            self.reports_ok += 1
            latency_s: float | None = (base_delta + delay) * TIME_UNIT_S
            if latency_s > MAX_LATENCY_S:  # type: ignore[operator]
                self.bad_timestamps += 1
                latency_s = None
            accel_imu = self._paired_accel(t_host_s - (latency_s or 0.0))
            out.append(
                ImuSample(
                    t_host_s=t_host_s,
                    q_imuworld_imu_wxyz=(q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm),
                    source=self.source_name,
                    sequence=seq,
                    dropped_before=dropped,
                    accuracy_status=status,
                    accuracy_rad=acc,
                    latency_s=latency_s,
                    report_id=rid,
                    accel_imu_mps2=accel_imu,
                    t_read_s=t_host_s,
                )
            )

    def _paired_accel(self, t_sample_s: float) -> tuple[float, float, float] | None:
        """The accelerometer reading for a rotation sample taken at ``t_sample_s`` (host
        clock), or None if the newest one is further than ``accel_max_age_s`` from it."""
        if self._accel is None or abs(t_sample_s - self._accel[0]) > self.accel_max_age_s:
            return None
        self.accel_paired += 1
        return self._accel[1]


def shtp_message(channel: int, sequence: int, cargo: bytes | bytearray) -> bytes:
    """A complete UART frame carrying one SHTP packet (convenience for host and emulator)."""
    return encode_uart_frame(build_shtp_packet(channel, sequence, cargo))


def set_feature_packet(channel_sequence: int, report_id: int, report_interval_us: int) -> bytes:
    """UART bytes of a Set Feature command on channel 2 (what the host sends to enable a report)."""
    return shtp_message(
        CHANNEL_CONTROL, channel_sequence, set_feature_command(report_id, report_interval_us)
    )


def parse_host_command(cargo: bytes | bytearray) -> tuple[int, int] | None:
    """(feature report id, report interval µs) of a Set Feature cargo, or None if not one."""
    if len(cargo) < _FEATURE.size or cargo[0] != SET_FEATURE_COMMAND:
        return None
    _, fid, _flags, _sens, interval, _batch, _spec = _FEATURE.unpack_from(cargo, 0)
    return fid, interval
