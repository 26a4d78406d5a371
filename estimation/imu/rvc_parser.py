"""BNO08x UART-RVC byte-stream parser (bytes in, :class:`ImuSample` out; never opens ports).

Frame (19 bytes, BNO08x datasheet 1000-3927 §1.2.5.2; 115200 8N1, 100 Hz)::

    0      1      2      3-4   5-6    7-8   9-10  11-12 13-14 15  16  17   18
    0xAA   0xAA   index  yaw   pitch  roll  ax    ay    az    MI  MR  rsvd csum

yaw/pitch/roll int16 LE in 0.01° (applied Z-Y'-X''), accelerations int16 LE in mg, MI/MR
(motion intent/request, BNO086 only, else reserved 0), checksum = sum of bytes 2..17 mod 256.
At reset the sensor prints an ASCII banner before the first frame; it is skipped (and kept in
:attr:`RvcParser.banner_text` for the log).

A candidate frame (``AA AA`` at its start) is accepted when its checksum matches, the last
reserved byte is zero (MI/MR too unless ``allow_motion_bytes``), and the angles are in range
(|yaw|, |roll| ≤ 180°, |pitch| ≤ 90°). A rejected candidate advances the scan by one byte, so a
valid frame that starts inside garbage or a truncated frame is still found.
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass, replace

from estimation.imu.errors import ImuFrameError
from estimation.imu.sample import ImuSample

FRAME_LEN = 19
HEADER = b"\xaa\xaa"
#: the BNO08x sends UART-RVC frames at a fixed 100 Hz (datasheet, UART-RVC mode)
RVC_FRAME_PERIOD_S = 0.01
#: how fast the frame clock's offset may rise (s/s): a sensor up to 0.5 % slow is followed
CLOCK_RISE = 0.005
MG_TO_MPS2 = 9.80665e-3
CENTIDEG_TO_RAD = math.pi / 18000.0
_BODY = struct.Struct("<Bhhhhhh")  # index, yaw, pitch, roll, ax, ay, az (offset 2)
_MAX_BANNER_CHARS = 512


@dataclass(frozen=True, slots=True)
class RvcFrame:
    """The decoded fields of one RVC frame, in the sensor's units (0.01°, mg) and SI."""

    index: int
    yaw_deg: float
    pitch_deg: float
    roll_deg: float
    accel_mg: tuple[int, int, int]
    motion_intent: int
    motion_request: int

    @property
    def accel_mps2(self) -> tuple[float, float, float]:
        ax, ay, az = self.accel_mg
        return (ax * MG_TO_MPS2, ay * MG_TO_MPS2, az * MG_TO_MPS2)


def rvc_checksum(frame: bytes | bytearray | memoryview) -> int:
    """The checksum byte of a frame: sum of bytes 2..17 mod 256."""
    return sum(frame[2:18]) & 0xFF


def decode_rvc_frame(frame: bytes | bytearray | memoryview) -> RvcFrame:
    """Decode exactly one 19-byte frame; raises :class:`ImuFrameError` saying what is wrong."""
    if len(frame) != FRAME_LEN:
        raise ImuFrameError(f"RVC frame must be {FRAME_LEN} bytes, got {len(frame)}")
    if frame[0] != 0xAA or frame[1] != 0xAA:
        raise ImuFrameError(f"RVC frame must start with AA AA, got {bytes(frame[:2]).hex(' ')}")
    expected = rvc_checksum(frame)
    if frame[18] != expected:
        raise ImuFrameError(f"RVC checksum mismatch: byte 0x{frame[18]:02X}, sum 0x{expected:02X}")
    index, yaw, pitch, roll, ax, ay, az = _BODY.unpack_from(frame, 2)
    return RvcFrame(
        index=index,
        yaw_deg=yaw * 0.01,
        pitch_deg=pitch * 0.01,
        roll_deg=roll * 0.01,
        accel_mg=(ax, ay, az),
        motion_intent=frame[15],
        motion_request=frame[16],
    )


def encode_rvc_frame(
    index: int,
    yaw_deg: float,
    pitch_deg: float,
    roll_deg: float,
    accel_mg: tuple[int, int, int] = (0, 0, 1000),
) -> bytes:
    """Build a frame (the emulator's encoder; the inverse of :func:`decode_rvc_frame`)."""
    fields = (
        index & 0xFF,
        _clamp_i16(round(yaw_deg * 100.0)),
        _clamp_i16(round(pitch_deg * 100.0)),
        _clamp_i16(round(roll_deg * 100.0)),
        *(_clamp_i16(int(a)) for a in accel_mg),
    )
    body = _BODY.pack(*fields) + b"\x00\x00\x00"
    return HEADER + body + bytes([sum(body) & 0xFF])


def _clamp_i16(v: int) -> int:
    return max(-32768, min(32767, v))


def ypr_centideg_to_quat_wxyz(
    yaw_cdeg: int, pitch_cdeg: int, roll_cdeg: int
) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of RotZ(yaw)·RotY(pitch)·RotX(roll) from 0.01° integers."""
    h = 0.5 * CENTIDEG_TO_RAD
    cy, sy = math.cos(yaw_cdeg * h), math.sin(yaw_cdeg * h)
    cp, sp = math.cos(pitch_cdeg * h), math.sin(pitch_cdeg * h)
    cr, sr = math.cos(roll_cdeg * h), math.sin(roll_cdeg * h)
    return (
        cy * cp * cr + sy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
    )


def _frame_problem(buf: bytearray, start: int, strict: bool) -> str | None:
    """Why the 19 bytes at ``start`` (header already found) are not a frame: ``"checksum"``,
    ``"framing"`` (reserved bytes or angles out of range), or ``None`` when they are one."""
    if sum(buf[start + 2 : start + 18]) & 0xFF != buf[start + 18]:
        return "checksum"
    _index, yaw, pitch, roll, _ax, _ay, _az = _BODY.unpack_from(buf, start + 2)
    if (
        buf[start + 17] != 0
        or (strict and (buf[start + 15] != 0 or buf[start + 16] != 0))
        or not (-18000 <= yaw <= 18000 and -9000 <= pitch <= 9000 and -18000 <= roll <= 18000)
    ):
        return "framing"
    return None


class RvcParser:
    """Incremental UART-RVC parser: ``feed(bytes) -> list[ImuSample]``.

    Counters (plain ints, read them any time):

    - ``frames_ok`` valid frames decoded;
    - ``checksum_errors`` candidates (``AA AA`` + 17 bytes) whose checksum did not match;
    - ``framing_errors`` candidates with a correct checksum but impossible content (non-zero
      reserved byte, angle out of range);
    - ``dropped_frames`` frames missing according to the index (mod 256);
    - ``duplicate_frames`` frames repeating the previous index;
    - ``bytes_discarded`` bytes skipped while searching for a frame (banner, garbage);
    - ``banner_text`` printable ASCII skipped before the first valid frame.
    """

    source_name = "bno08x-rvc"

    def __init__(self, *, allow_motion_bytes: bool = False, source_name: str | None = None,
                 frame_period_s: float = RVC_FRAME_PERIOD_S) -> None:
        self.allow_motion_bytes = allow_motion_bytes
        self.frame_period_s = float(frame_period_s)
        if source_name is not None:
            self.source_name = source_name
        self._buf = bytearray()
        self._last_index: int | None = None
        # the frame clock (see feed): frames counted since it started, its offset, last update
        self._frame_n = 0
        self._clock_offset_s: float | None = None
        self._clock_seen_s = 0.0
        self._clock_index = 0
        self.frames_ok = 0
        self.checksum_errors = 0
        self.framing_errors = 0
        self.dropped_frames = 0
        self.duplicate_frames = 0
        self.bytes_discarded = 0
        self.banner_text = ""

    def reset_sequence(self) -> None:
        """Forget the last index (after a reconnect, a gap is not a drop) and the frame clock."""
        self._last_index = None
        self._clock_offset_s = None
        self._buf.clear()

    @property
    def pending_bytes(self) -> int:
        """Bytes held back waiting for the rest of a possible frame."""
        return len(self._buf)

    def counters(self) -> dict[str, int]:
        return {
            "frames_ok": self.frames_ok,
            "checksum_errors": self.checksum_errors,
            "framing_errors": self.framing_errors,
            "dropped_frames": self.dropped_frames,
            "duplicate_frames": self.duplicate_frames,
            "bytes_discarded": self.bytes_discarded,
        }

    def _discard(self, data: bytes | bytearray) -> None:
        self.bytes_discarded += len(data)
        if self.frames_ok == 0 and len(self.banner_text) < _MAX_BANNER_CHARS:
            text = "".join(chr(b) for b in data if 32 <= b < 127 or b in (10, 13))
            self.banner_text = (self.banner_text + text)[:_MAX_BANNER_CHARS]

    def feed(
        self, data: bytes | bytearray | memoryview, t_host_s: float | None = None
    ) -> list[ImuSample]:
        """Consume bytes; return the samples completed by them (stamped ``t_host_s``, default
        ``time.monotonic()`` now: call this as soon as the bytes are read).

        Each sample is stamped with when the sensor *sent* it, on the host's clock: the
        sensor sends at a fixed rate (``frame_period_s``), so frame ``n`` left at
        ``n·period + c``, and ``c`` is the earliest any frame arrived relative to that grid
        (the lowest-latency envelope of ``t_host_s − n·period``; it may rise by
        ``CLOCK_RISE`` of the elapsed time, for a sensor up to 0.5 % slower than its nominal
        rate; a slower one is stamped later, never later than it arrived). A reader that is
        late (a loaded machine, a full UART buffer) no longer makes a stale orientation look
        current: at top speed a frame 30 ms old is 7° off the servos read now. An index gap
        over 0.5 s or 1 s without frames restarts the clock (a sensor reset, a reconnect)."""
        if t_host_s is None:
            t_host_s = time.monotonic()
        buf = self._buf
        buf += data
        out: list[ImuSample] = []
        pos = 0
        n = len(buf)
        unpack = _BODY.unpack_from
        strict = not self.allow_motion_bytes
        while True:
            start = buf.find(HEADER, pos)
            if start < 0:
                # Keep a trailing 0xAA: it may be the first header byte of the next chunk.
                keep_from = n - 1 if n > pos and buf[n - 1] == 0xAA else n
                if keep_from > pos:
                    self._discard(buf[pos:keep_from])
                pos = keep_from
                break
            if start > pos:
                self._discard(buf[pos:start])
            if start + FRAME_LEN > n:
                pos = start
                break
            end = start + FRAME_LEN
            problem = _frame_problem(buf, start, strict)
            inner = buf.find(HEADER, start + 1, start + FRAME_LEN + 1) if problem is None else -1
            if inner > 0:
                # A header inside an accepted candidate: it may be a cut frame whose tail is the
                # next frame's start (its checksum then passes 1 time in 256). A whole valid
                # frame at the inner header wins; until its bytes are in, wait for them.
                if inner + FRAME_LEN > n:
                    pos = start
                    break
                if _frame_problem(buf, inner, strict) is None:
                    problem = "framing"
            if problem is not None:
                if problem == "checksum":
                    self.checksum_errors += 1
                else:
                    self.framing_errors += 1
                self._discard(buf[start : start + 1])
                pos = start + 1
                continue
            index, yaw, pitch, roll, ax, ay, az = unpack(buf, start + 2)
            dropped = 0
            last = self._last_index
            if last is not None:
                gap = (index - last) & 0xFF
                if gap == 0:
                    self.duplicate_frames += 1
                else:
                    dropped = gap - 1
                    self.dropped_frames += dropped
            self._last_index = index
            self.frames_ok += 1
            out.append(
                ImuSample(
                    t_host_s=t_host_s,
                    q_imuworld_imu_wxyz=ypr_centideg_to_quat_wxyz(yaw, pitch, roll),
                    source=self.source_name,
                    sequence=index,
                    dropped_before=dropped,
                    accel_imu_mps2=(ax * MG_TO_MPS2, ay * MG_TO_MPS2, az * MG_TO_MPS2),
                    t_read_s=t_host_s,
                )
            )
            pos = end
        if pos:
            del buf[:pos]
        if out:
            out = self._clock_stamps(out, t_host_s)
        return out

    def _clock_stamps(self, samples: list[ImuSample], t_host_s: float) -> list[ImuSample]:
        """Stamp ``samples`` (arrived by ``t_host_s``, newest last) on the frame clock."""
        period = self.frame_period_s
        restart = self._clock_offset_s is None or t_host_s - self._clock_seen_s > 1.0
        n = 0 if restart else self._frame_n
        prev = None if restart else self._clock_index
        counts: list[int | None] = []
        for x in samples:
            if prev is not None:
                gap = (x.sequence - prev) & 0xFF
                if gap == 0 or gap * period > 0.5:  # a reset: frames before it keep arrival
                    counts = [None] * len(counts)
                    n, restart = 0, True
                else:
                    n += gap
            counts.append(n)
            prev = x.sequence
        lowest = t_host_s - n * period
        offset = lowest
        if not restart and self._clock_offset_s is not None:
            offset = min(self._clock_offset_s + CLOCK_RISE * (t_host_s - self._clock_seen_s),
                         lowest)
        self._clock_offset_s, self._clock_seen_s = offset, t_host_s
        self._frame_n, self._clock_index = n, samples[-1].sequence
        return [replace(x, t_host_s=t_host_s if c is None else min(t_host_s, offset + c * period))
                for x, c in zip(samples, counts, strict=True)]
