"""Telemetry: message encoders (pure), per-stream rate scheduling, STATUSTEXT chunking and rate
limiting. Nothing here does I/O; the bridge sends what these return."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from types import ModuleType
from typing import Any

from continuum_payload.errors import PayloadOperationError
from mavlink_bridge import dialect
from mavlink_bridge.api import TelemetryState


class StatusTextError(PayloadOperationError, ValueError):
    """A STATUSTEXT that cannot be chunked as asked (a long text without a chunk id)."""


_mav = dialect.load()
MSG_ID_HEARTBEAT: int = _mav.MAVLINK_MSG_ID_HEARTBEAT
MSG_ID_DEBUG_VECT: int = _mav.MAVLINK_MSG_ID_DEBUG_VECT
MSG_ID_NAMED_VALUE_FLOAT: int = _mav.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT
MSG_ID_ARM_STATUS: int = _mav.MAVLINK_MSG_ID_ARM_STATUS

#: Names of our standard-message telemetry (DEBUG_VECT and NAMED_VALUE_FLOAT, ≤ 10 chars).
FORCE_VECT_NAME = "ARM_FORCE"  # DEBUG_VECT x, y, z: tip force, arm base frame, N
NVF_THETA = "ARM_THETA"  # deg, measured
NVF_DELTA = "ARM_DELTA"  # deg, measured
NVF_FMAG = "ARM_FMAG"  # N
NVF_CONTACT = "ARM_CONT"  # 0/1
NVF_PERCH_STATE = "ARM_STATE"  # perch state number (payload_app.perch.PerchState)

STATUSTEXT_LEN = 50
MIN_INTERVAL_US = 5_000  # 200 Hz
MAX_INTERVAL_US = 60_000_000  # 1 per minute


class Stream(Enum):
    """Telemetry streams; the value is (message id, TEL_* parameter)."""

    FORCE = (MSG_ID_DEBUG_VECT, "TEL_FORCE_HZ")  # DEBUG_VECT ARM_FORCE
    ANGLES = (MSG_ID_NAMED_VALUE_FLOAT, "TEL_ANGLE_HZ")  # ARM_THETA, ARM_DELTA, ARM_FMAG
    STATE = (MSG_ID_NAMED_VALUE_FLOAT, "TEL_STATE_HZ")  # ARM_CONT, ARM_STATE
    STATUS = (MSG_ID_ARM_STATUS, "TEL_STATUS_HZ")  # ARM_STATUS (dialect)

    @property
    def message_id(self) -> int:
        return self.value[0]

    @property
    def param_name(self) -> str:
        return self.value[1]


def streams_for_message(message_id: int) -> list[Stream]:
    return [s for s in Stream if s.message_id == message_id]


# --- encoders -------------------------------------------------------------------------------
def _f(value: float) -> float:
    return float(value) if math.isfinite(value) else float("nan")


def encode_stream(
    m: ModuleType, stream: Stream, state: TelemetryState, time_boot_ms: int, time_usec: int
) -> list[Any]:
    """The messages of one stream for one telemetry snapshot."""
    if stream is Stream.FORCE:
        return [encode_force(m, state, time_usec)]
    if stream is Stream.ANGLES:
        return [
            m.MAVLink_named_value_float_message(time_boot_ms, _name(NVF_THETA),
                                               _f(state.theta_deg)),
            m.MAVLink_named_value_float_message(time_boot_ms, _name(NVF_DELTA),
                                               _f(state.delta_deg)),
            m.MAVLink_named_value_float_message(time_boot_ms, _name(NVF_FMAG), _f(state.fmag_n)),
        ]
    if stream is Stream.STATE:
        return [
            m.MAVLink_named_value_float_message(
                time_boot_ms, _name(NVF_CONTACT), 1.0 if state.contact else 0.0
            ),
            m.MAVLink_named_value_float_message(
                time_boot_ms, _name(NVF_PERCH_STATE), float(state.perch_state)
            ),
        ]
    fx, fy, fz = (_f(v) for v in state.force_base_n)
    return [
        m.MAVLink_arm_status_message(
            _estimate_time_usec(state, time_usec),
            [fx, fy, fz],
            _f(state.theta_deg),
            _f(state.delta_deg),
            _f(state.fmag_n),
            1 if state.contact else 0,
            max(0, min(255, int(state.perch_state))),
            int(state.health),
        )
    ]


def encode_force(m: ModuleType, state: TelemetryState, time_usec: int) -> Any:
    fx, fy, fz = (_f(v) for v in state.force_base_n)
    return m.MAVLink_debug_vect_message(_name(FORCE_VECT_NAME),
                                        _estimate_time_usec(state, time_usec), fx, fy, fz)


def _name(name: str) -> bytes:
    return name.encode("ascii")


def _estimate_time_usec(state: TelemetryState, now_usec: int) -> int:
    """The estimate's own time (its IMU sample's), else ``now_usec``."""
    t = state.sample_time_s
    if t is None or not math.isfinite(t) or t < 0.0:
        return now_usec
    return int(t * 1e6)


def encode_heartbeat(m: ModuleType, system_status: int) -> Any:
    return m.MAVLink_heartbeat_message(
        m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, system_status, 3
    )


# --- scheduling -----------------------------------------------------------------------------
@dataclass(slots=True)
class _StreamState:
    default_interval_s: float | None  # from the TEL_* parameter; None = off
    interval_s: float | None  # current (SET_MESSAGE_INTERVAL may override)
    next_due_s: float = 0.0


def rate_to_interval(rate_hz: float) -> float | None:
    return None if rate_hz <= 0.0 else 1.0 / rate_hz


class StreamScheduler:
    """Which streams are due. Intervals come from the TEL_* parameters and can be overridden at
    run time by MAV_CMD_SET_MESSAGE_INTERVAL (not persisted; a TEL_* set resets it)."""

    def __init__(self, rates_hz: dict[Stream, float]) -> None:
        self._streams: dict[Stream, _StreamState] = {}
        for stream in Stream:
            interval = rate_to_interval(rates_hz.get(stream, 0.0))
            self._streams[stream] = _StreamState(interval, interval)

    def set_rate_hz(self, stream: Stream, rate_hz: float) -> None:
        st = self._streams[stream]
        st.default_interval_s = st.interval_s = rate_to_interval(rate_hz)

    def set_message_interval(self, message_id: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: −1 off, 0 default, > 0 µs. False if the
        message is not one of ours."""
        streams = streams_for_message(message_id)
        if not streams:
            return False
        for stream in streams:
            st = self._streams[stream]
            if interval_us < 0:
                st.interval_s = None
            elif interval_us == 0:
                st.interval_s = st.default_interval_s
            else:
                st.interval_s = interval_us / 1e6
            st.next_due_s = 0.0
        return True

    def interval_us(self, message_id: int) -> int:
        """MESSAGE_INTERVAL.interval_us: −1 off, else µs (the fastest of the message's
        streams)."""
        intervals = [
            self._streams[s].interval_s for s in streams_for_message(message_id)
        ]
        active = [i for i in intervals if i is not None]
        return -1 if not active else round(min(active) * 1e6)

    def rate_hz(self, stream: Stream) -> float:
        interval = self._streams[stream].interval_s
        return 0.0 if interval is None else 1.0 / interval

    def due(self, now_s: float) -> list[Stream]:
        """Streams to send now; advances their schedule (no bursts after a stall)."""
        out: list[Stream] = []
        for stream, st in self._streams.items():
            if st.interval_s is None:
                continue
            if now_s >= st.next_due_s:
                out.append(stream)
                st.next_due_s = max(st.next_due_s + st.interval_s, now_s)
                if st.next_due_s <= now_s:
                    st.next_due_s = now_s + st.interval_s
        return out

    def next_deadline(self) -> float:
        pending = [st.next_due_s for st in self._streams.values() if st.interval_s is not None]
        return min(pending) if pending else math.inf


def default_byte_rate(m: ModuleType, rates_hz: dict[Stream, float], signed: bool = False) -> float:
    """Bytes per second of the streams at these rates plus the 1 Hz heartbeat (MAVLink 2
    framing; +13 bytes per packet when signed)."""
    mav = m.MAVLink(None, 1, 191)
    state = TelemetryState(force_base_n=(1.5, -2.25, 3.125), theta_deg=42.5, delta_deg=-91.0,
                           fmag_n=3.9, contact=True, perch_state=3)
    total = 0.0
    extra = 13 if signed else 0
    for stream in Stream:
        size = sum(len(msg.pack(mav)) + extra for msg in encode_stream(m, stream, state, 1, 1))
        total += size * rates_hz.get(stream, 0.0)
    total += len(encode_heartbeat(m, 4).pack(mav)) + extra
    return total


# --- STATUSTEXT -------------------------------------------------------------------------------
def chunk_statustext(text: str, chunk_id: int) -> list[tuple[bytes, int, int]]:
    """Split a text into STATUSTEXT chunks: [(text ≤ 50 bytes, id, chunk_seq)]. A text of at
    most 50 bytes is one chunk with id 0; longer texts share ``chunk_id`` (non-zero) and end
    with a chunk shorter than 50 bytes (an empty one if needed), as the spec asks."""
    data = text.encode("utf-8", errors="replace")
    if len(data) <= STATUSTEXT_LEN:
        return [(data, 0, 0)]
    if not 0 < chunk_id < 65536:
        raise StatusTextError("chunk_id must be 1..65535 for a chunked STATUSTEXT")
    chunks = [data[i : i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
    if len(chunks[-1]) == STATUSTEXT_LEN:
        chunks.append(b"")
    return [(c, chunk_id, seq) for seq, c in enumerate(chunks)]


class StatusTextQueue:
    """Token-bucket rate limit for STATUSTEXT: ``rate_per_s`` packets per second, bursts of
    ``burst``; at most ``max_queued`` packets wait, newer texts beyond that are dropped and
    counted (a text is queued whole or not at all)."""

    def __init__(
        self, rate_per_s: float = 2.0, burst: int = 4, max_queued: int = 24,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self._rate = rate_per_s
        self._burst = float(burst)
        self._tokens = float(burst)
        self._max_queued = max_queued
        self._queue: deque[tuple[int, bytes, int, int]] = deque()
        self._last_s: float | None = None
        self._next_id = 1
        self.dropped = 0

    def push(self, text: str, severity: int) -> bool:
        chunk_id = self._next_id
        chunks = chunk_statustext(text, chunk_id)
        if len(chunks) > 1:
            self._next_id = self._next_id % 65535 + 1
        if len(self._queue) + len(chunks) > self._max_queued:
            self.dropped += 1
            return False
        for data, cid, seq in chunks:
            self._queue.append((severity, data, cid, seq))
        return True

    def pop_due(self, now_s: float) -> list[tuple[int, bytes, int, int]]:
        """(severity, text, id, chunk_seq) packets allowed now."""
        if self._last_s is not None:
            self._tokens = min(self._burst, self._tokens + (now_s - self._last_s) * self._rate)
        self._last_s = now_s
        out = []
        while self._queue and self._tokens >= 1.0:
            self._tokens -= 1.0
            out.append(self._queue.popleft())
        return out

    def __len__(self) -> int:
        return len(self._queue)
