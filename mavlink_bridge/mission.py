"""Mission download client (MAVLink mission protocol, mission type MISSION):
MISSION_REQUEST_LIST → MISSION_COUNT → MISSION_REQUEST_INT(seq)… → MISSION_ITEM_INT → MISSION_ACK,
with a timeout and retries on every step. Pure protocol state; messages go out through
``send`` and time is passed in."""

from __future__ import annotations

from collections.abc import Callable
from enum import Enum
from types import ModuleType
from typing import Any

from pymavlink.dialects.v20 import all as _all

from mavlink_bridge import dialect
from mavlink_bridge.api import Mission, MissionItem

_mav = dialect.load()
MAV_MISSION_TYPE_MISSION: int = _mav.MAV_MISSION_TYPE_MISSION
MAV_MISSION_ACCEPTED: int = _mav.MAV_MISSION_ACCEPTED
#: Frames whose x/y are latitude/longitude (GLOBAL, GLOBAL_RELATIVE_ALT, their _INT forms,
#: GLOBAL_TERRAIN_ALT and its _INT form): · 1e7 in MISSION_ITEM_INT, degrees in MISSION_ITEM.
GLOBAL_FRAMES = frozenset({
    _mav.MAV_FRAME_GLOBAL, _mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, _mav.MAV_FRAME_GLOBAL_INT,
    _mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, _mav.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    _mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})
MAV_CMD_NAV_LAST: int = _mav.MAV_CMD_NAV_LAST
# ArduPilot's NAV commands (ardupilotmega.xml, in ``all``, which mavutil has loaded anyway)
MAV_CMD_NAV_SCRIPT_TIME: int = _all.MAV_CMD_NAV_SCRIPT_TIME
MAV_CMD_NAV_ATTITUDE_TIME: int = _all.MAV_CMD_NAV_ATTITUDE_TIME

def is_nav_command(command: int) -> bool:
    """NAV commands (the only ones MISSION_CURRENT shows)."""
    return command <= MAV_CMD_NAV_LAST or command in (MAV_CMD_NAV_SCRIPT_TIME,
                                                       MAV_CMD_NAV_ATTITUDE_TIME)


class DownloadState(Enum):
    IDLE = "idle"
    WAIT_COUNT = "wait_count"
    WAIT_ITEM = "wait_item"


def item_from_message(msg: Any) -> MissionItem:
    """MISSION_ITEM_INT as is; a legacy float MISSION_ITEM converted to its INT encoding."""
    x, y = msg.x, msg.y
    if msg.get_type() == "MISSION_ITEM":
        scale = 1e7 if msg.frame in GLOBAL_FRAMES else 1e4
        x, y = round(x * scale), round(y * scale)
    return MissionItem(
        seq=msg.seq, frame=msg.frame, command=msg.command, current=msg.current,
        autocontinue=msg.autocontinue, param1=msg.param1, param2=msg.param2,
        param3=msg.param3, param4=msg.param4, x=int(x), y=int(y), z=float(msg.z),
    )


class MissionDownloader:
    def __init__(
        self,
        m: ModuleType,
        send: Callable[[Any], None],
        *,
        timeout_s: float = 1.5,
        retries: int = 5,
        retry_after_failure_s: float = 10.0,
    ) -> None:
        self._m = m
        self._send = send
        self.timeout_s = timeout_s
        self.retries = retries
        self.retry_after_failure_s = retry_after_failure_s
        self.state = DownloadState.IDLE
        self._target: tuple[int, int] = (1, 1)
        self._count = 0
        self._items: list[MissionItem] = []
        self._deadline = 0.0
        self._tries = 0
        self._restart_pending = False
        self._retry_at: float | None = None
        self._mission_id = 0
        self.completed = 0
        self.failures = 0
        self.last_error = ""

    @property
    def busy(self) -> bool:
        return self.state is not DownloadState.IDLE

    def start(self, target: tuple[int, int], now_s: float) -> None:
        """(Re)start a download from the autopilot at ``target``."""
        self._target = target
        if self.busy:
            self._restart_pending = True
            return
        self._restart_pending = False
        self._retry_at = None
        self._items = []
        self._tries = 0
        self.state = DownloadState.WAIT_COUNT
        self._send_request_list(now_s)

    def _send_request_list(self, now_s: float) -> None:
        self._send(self._m.MAVLink_mission_request_list_message(
            self._target[0], self._target[1], MAV_MISSION_TYPE_MISSION))
        self._deadline = now_s + self.timeout_s

    def _send_request_item(self, now_s: float) -> None:
        self._send(self._m.MAVLink_mission_request_int_message(
            self._target[0], self._target[1], len(self._items), MAV_MISSION_TYPE_MISSION))
        self._deadline = now_s + self.timeout_s

    def _from_target(self, msg: Any) -> bool:
        return (msg.get_srcSystem(), msg.get_srcComponent()) == self._target and getattr(
            msg, "mission_type", 0) == MAV_MISSION_TYPE_MISSION

    def on_count(self, msg: Any, now_s: float) -> Mission | None:
        if self.state is not DownloadState.WAIT_COUNT or not self._from_target(msg):
            return None
        self._count = int(msg.count)
        self._mission_id = int(getattr(msg, "opaque_id", 0) or 0)
        self._tries = 0
        if self._count == 0:
            return self._complete()
        self.state = DownloadState.WAIT_ITEM
        self._send_request_item(now_s)
        return None

    def on_item(self, msg: Any, now_s: float) -> Mission | None:
        if self.state is not DownloadState.WAIT_ITEM or not self._from_target(msg):
            return None
        if msg.seq != len(self._items):
            return None  # a stale duplicate; the timeout re-requests what we need
        self._items.append(item_from_message(msg))
        self._tries = 0
        if len(self._items) == self._count:
            return self._complete()
        self._send_request_item(now_s)
        return None

    def _complete(self) -> Mission | None:
        self._send(self._m.MAVLink_mission_ack_message(
            self._target[0], self._target[1], MAV_MISSION_ACCEPTED, MAV_MISSION_TYPE_MISSION))
        mission = Mission(tuple(self._items), self._mission_id)
        self.state = DownloadState.IDLE
        self.completed += 1
        if self._restart_pending:
            self._restart_pending = False
            self._retry_at = 0.0  # restart on the next tick
            return None  # superseded: the mission changed while downloading
        return mission

    def tick(self, now_s: float) -> None:
        """Retries and timeouts."""
        if self.state is DownloadState.IDLE:
            if self._retry_at is not None and now_s >= self._retry_at:
                self.start(self._target, now_s)
            return
        if now_s < self._deadline:
            return
        self._tries += 1
        if self._tries > self.retries:
            self.failures += 1
            self.last_error = (
                f"mission download from {self._target[0]}:{self._target[1]} timed out "
                f"({self.state.value}, {len(self._items)}/{self._count} items)"
            )
            self.state = DownloadState.IDLE
            self._retry_at = now_s + self.retry_after_failure_s
            return
        if self.state is DownloadState.WAIT_COUNT:
            self._send_request_list(now_s)
        else:
            self._send_request_item(now_s)

    def cancel(self) -> None:
        self.state = DownloadState.IDLE
        self._retry_at = None
        self._restart_pending = False
