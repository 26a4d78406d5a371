"""What a flight's logs become for ``continuum-payload report``: :class:`FlightLog`, its
:class:`Track` time series on the report clock, the texts, commands and per-source traffic,
and a :class:`FileNote` per file read. A new figure the report shows gets its field here;
how it is filled in goes to :mod:`payload_app.flight_log` (or, from the tlog, to
:mod:`payload_app.flight_log_tlog`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from continuum_payload.errors import PayloadInitError
from estimation.replay import EstimateTable
from mavlink_bridge import dialect

DEFAULT_COMPONENT_ID = 191
MAV_COMP_ID_AUTOPILOT1: int = dialect.load().MAV_COMP_ID_AUTOPILOT1
MAV_STATE_EMERGENCY: int = dialect.load().MAV_STATE_EMERGENCY


class FlightLogError(PayloadInitError, ValueError):
    """The inputs hold nothing a report can be made of; the message names the file."""


@dataclass(frozen=True, slots=True)
class Track:
    """A time series on the report clock: ``t_s`` (N,), ``v`` (N,) or (N, k)."""

    t_s: NDArray[np.float64]
    v: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True, slots=True)
class TextMark:
    t_s: float
    source: tuple[int, int]  # (system id, component id)
    severity: int
    text: str


@dataclass(frozen=True, slots=True)
class CommandMark:
    t_s: float
    source: tuple[int, int]
    command: int
    params: tuple[float, ...]


@dataclass(slots=True)
class FileNote:
    path: Path
    kind: str  # "run record" | "sample log" | "tlog" | "estimates"
    records: int = 0
    stopped: str = ""  # "" = read to its end; else where and why it stopped
    skipped: str = ""  # the file gave nothing usable (why)
    t_end_s: float | None = None  # its last record, on the report clock


@dataclass(slots=True)
class SourceStats:
    """MAVLink traffic of one (system, component) in the tlog."""

    messages: int = 0
    bytes: int = 0
    lost: int = 0  # sequence gaps
    heartbeats: int = 0
    first_t_s: float = math.nan
    last_t_s: float = math.nan
    max_heartbeat_gap_s: float = 0.0
    _last_seq: int | None = None
    _last_hb_s: float | None = None


@dataclass(slots=True)
class FlightLog:
    files: list[FileNote] = field(default_factory=list)
    run: dict[str, Any] | None = None
    component: tuple[int, int] | None = None  # ours, as seen in the tlog
    unix_minus_mono_s: float | None = None  # report clock → Unix time
    clock_note: str = ""
    force: Track | None = None  # (N, 3) N, base frame, the on-line estimate
    fmag: Track | None = None
    sigma: Track | None = None  # (N, 3) N, 1σ of the on-line estimate
    replayed: EstimateTable | None = None  # an `estimate` CSV, on the report clock
    contact: Track | None = None
    perch_state: Track | None = None
    theta_ref_deg: Track | None = None
    delta_ref_deg: Track | None = None
    theta_deg: Track | None = None
    delta_deg: Track | None = None
    true_force: Track | None = None  # SIM_FTRU (the demo's plant)
    attitude_deg: Track | None = None  # (N, 3) roll, pitch, yaw
    attitude_source: str = ""
    health: Track | None = None  # our HEARTBEAT system_status
    mission_current: Track | None = None
    mission_items: dict[int, int] = field(default_factory=dict)  # seq → MAV_CMD
    texts: list[TextMark] = field(default_factory=list)
    commands: list[CommandMark] = field(default_factory=list)
    acks: list[tuple[float, int, int]] = field(default_factory=list)  # t, command, result
    params: dict[str, float] = field(default_factory=dict)
    sources: dict[tuple[int, int], SourceStats] = field(default_factory=dict)
    bad_data: int = 0

    def run_value(self, *keys: str) -> Any:
        """A value of the run record (``run_value("config", "mavlink", "component_id")``), or
        None where the record lacks it or has something else than an object on the way."""
        value: Any = self.run
        for key in keys:
            if not isinstance(value, dict):
                return None
            value = value.get(key)
        return value

    def span_s(self) -> tuple[float, float]:
        """(first, last) time of anything on the report clock."""
        ts: list[float] = []
        for tr in (self.force, self.fmag, self.theta_deg, self.attitude_deg, self.health,
                   self.perch_state, self.mission_current):
            if tr is not None and len(tr):
                ts += [float(tr.t_s[0]), float(tr.t_s[-1])]
        ts += [m.t_s for m in self.texts]
        if self.replayed is not None and len(self.replayed.t_s):
            ts += [float(self.replayed.t_s[0]), float(self.replayed.t_s[-1])]
        if not ts:
            return (0.0, 0.0)
        return (min(ts), max(ts))
