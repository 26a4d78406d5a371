"""Who is on the link: the autopilot and GCSs, from their heartbeats, and link-lost detection.

Pure state; time is passed in. A link is "restored" (up) on the first heartbeat and after
every loss; "lost" after ``timeout_s`` without a heartbeat (never before the first one).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from mavlink_bridge import dialect
from mavlink_bridge.api import PeerKind

_mav = dialect.load()
MAV_TYPE_GCS: int = _mav.MAV_TYPE_GCS
MAX_SENDERS = 256
MAV_AUTOPILOT_INVALID: int = _mav.MAV_AUTOPILOT_INVALID
#: MAV_TYPEs that are not a vehicle: a heartbeat of one is never the autopilot's.
NON_VEHICLE_TYPES = frozenset(getattr(_mav, f"MAV_TYPE_{name}") for name in (
    "GCS", "ONBOARD_CONTROLLER", "GIMBAL", "ADSB", "CAMERA", "CHARGING_STATION", "FLARM",
    "SERVO", "ODID", "DECAROTOR", "BATTERY", "PARACHUTE", "LOG", "OSD", "IMU", "GPS", "WINCH",
    "GENERIC_MULTIROTOR", "ILLUMINATOR", "SPACECRAFT_ORBITER", "GROUND_QUADRUPED"))


@dataclass(slots=True)
class Peer:
    system_id: int
    component_id: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int
    last_heartbeat_s: float


def is_autopilot_heartbeat(msg: Any) -> bool:
    return msg.autopilot != MAV_AUTOPILOT_INVALID and msg.type not in NON_VEHICLE_TYPES


class PeerTracker:
    def __init__(self, timeout_s: float = 3.0, autopilot_system_id: int | None = None) -> None:
        self.timeout_s = timeout_s
        self.autopilot_system_id = autopilot_system_id
        self.autopilot: Peer | None = None
        self.gcs: dict[tuple[int, int], Peer] = {}
        self._up: dict[PeerKind, bool] = {PeerKind.AUTOPILOT: False, PeerKind.GCS: False}
        self.last_heartbeat: dict[tuple[int, int], float] = {}
        #: any message, by sender (bounded: a hostile link cannot grow it without end)
        self.last_heard: dict[tuple[int, int], float] = {}

    def heard(self, sender: tuple[int, int], now_s: float) -> None:
        """Record that ``sender`` (system id, component id) sent something at ``now_s``."""
        if sender not in self.last_heard and len(self.last_heard) >= MAX_SENDERS:
            del self.last_heard[min(self.last_heard, key=self.last_heard.__getitem__)]
        self.last_heard[sender] = now_s

    def silent(self, sender: tuple[int, int], now_s: float) -> bool:
        """True when nothing came from ``sender`` for more than the link timeout."""
        heard = self.last_heard.get(sender)
        return heard is None or now_s - heard > self.timeout_s

    def is_up(self, kind: PeerKind) -> bool:
        return self._up[kind]

    def on_heartbeat(self, msg: Any, now_s: float) -> list[tuple[str, PeerKind]]:
        """Record a HEARTBEAT; returns [("restored", kind)] when a link comes up."""
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        self.last_heartbeat[key] = now_s
        peer = Peer(key[0], key[1], msg.type, msg.autopilot, msg.base_mode, msg.custom_mode,
                    msg.system_status, now_s)
        kind: PeerKind | None = None
        if msg.type == MAV_TYPE_GCS:
            self.gcs[key] = peer
            kind = PeerKind.GCS
        elif is_autopilot_heartbeat(msg):
            ours = self.autopilot
            wanted = self.autopilot_system_id
            if (ours is None and (wanted is None or wanted == key[0])) or (
                ours is not None and (ours.system_id, ours.component_id) == key
            ):
                self.autopilot = peer
                kind = PeerKind.AUTOPILOT
        if kind is not None and not self._up[kind]:
            self._up[kind] = True
            return [("restored", kind)]
        return []

    def check(self, now_s: float) -> list[tuple[str, PeerKind]]:
        """[("lost", kind)] for links whose heartbeats stopped."""
        events: list[tuple[str, PeerKind]] = []
        if self._up[PeerKind.AUTOPILOT] and self.autopilot is not None and (
            now_s - self.autopilot.last_heartbeat_s > self.timeout_s
        ):
            self._up[PeerKind.AUTOPILOT] = False
            events.append(("lost", PeerKind.AUTOPILOT))
        if self._up[PeerKind.GCS]:
            newest = max((p.last_heartbeat_s for p in self.gcs.values()), default=-1e18)
            if now_s - newest > self.timeout_s:
                self._up[PeerKind.GCS] = False
                events.append(("lost", PeerKind.GCS))
        return events
