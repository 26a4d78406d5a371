"""Mission transfers seen from a GCS, for the tests against ArduPilot SITL, PX4 SITL and the
mocked autopilots (same messages, so they can be compared item by item).

An upload is the product's own (:func:`payload_app.sitl.upload`, the demo's); a download is
here: the product's companion-side downloader (:mod:`mavlink_bridge.mission`) is the thing
under test, so the tests read the autopilot's mission back on their own."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from payload_app.mission_plans import MissionItem
from payload_app.sitl import AUTOPILOT, upload
from testsupport.peer import Peer

__all__ = ["download", "from_rows", "sent_by", "upload", "with_home"]


def sent_by(msg: Any, ids: tuple[int, int]) -> bool:
    """Whether ``msg`` came from ``ids`` (system, component)."""
    return (msg.get_srcSystem(), msg.get_srcComponent()) == ids


def with_home(items: Iterable[MissionItem]) -> list[MissionItem]:
    """``items`` after a home item (seq 0, a waypoint at 0, 0), as ArduPilot wants them."""
    return [MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT), *items]


def from_rows(rows: Iterable[Sequence[Any]]) -> list[MissionItem]:
    """Items from the PX4 tests' rows ``(command, frame, p1, p2, p3, p4, x, y, z)``."""
    return [MissionItem(command=int(cmd), frame=int(frame), param1=p1, param2=p2, param3=p3,
                        param4=p4, x=int(x), y=int(y), z=float(z))
            for cmd, frame, p1, p2, p3, p4, x, y, z in rows]


def download(g: Peer, *, target: tuple[int, int] = AUTOPILOT,
             timeout_s: float = 5.0) -> list[tuple[MissionItem, int]]:
    """The autopilot's mission as MISSION_ITEM_INT: (item, its ``current`` flag) per seq."""
    g.conn.mav.mission_request_list_send(*target, 0)
    count = g.wait(lambda m: m.get_type() == "MISSION_COUNT" and sent_by(m, target), timeout_s,
                   "MISSION_COUNT").count
    out = []
    for seq in range(count):
        for attempt in range(3):
            g.conn.mav.mission_request_int_send(*target, seq, 0)
            try:
                m = g.wait(lambda m, s=seq: m.get_type() == "MISSION_ITEM_INT"
                           and sent_by(m, target) and m.seq == s, timeout_s / 3,
                           f"MISSION_ITEM_INT {seq}")
                break
            except AssertionError:
                if attempt == 2:
                    raise
        out.append((MissionItem.from_message(m), int(m.current)))
    g.conn.mav.mission_ack_send(*target, mav.MAV_MISSION_ACCEPTED, 0)
    return out
