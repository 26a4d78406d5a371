"""The mocked autopilot's state per link (transport, parser, our sender, its streams), the
mission upload in progress, and a message it received (for the tests' :meth:`wait_for`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from payload_app.mission_plans import MissionItem
from payload_app.sim.links import PacketLink


@dataclass
class AutopilotLink:
    name: str
    role: str  # "gcs" or "companion"
    transport: PacketLink
    parser: Any
    sender: Any  # our own packets on this link (its own sequence numbers, as ArduPilot's)
    channel: int  # ArduPilot's MAVLink channel: 0 the first GCS link (SERIAL0), 1 the companion
    cut: bool = False
    heard: bool = False
    streams: dict[int, list[float]] = field(default_factory=dict)  # msgid -> [interval, due]


@dataclass
class MissionUpload:
    link: str
    src: tuple[int, int]
    count: int
    items: list[MissionItem]
    next_seq: int
    last_request_s: float
    retries: int = 0


@dataclass(frozen=True, slots=True)
class Received:
    """A message the autopilot received: when (monotonic s), on which link, the message."""

    time_s: float
    link: str
    msg: Any
