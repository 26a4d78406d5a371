"""The mocked ArduPilot's mission: its storage (home as item 0, items as ArduPilot stores
them), the mission protocol's upload and download, and the execution on a timeline (NAV items
take ``nav_leg_s`` plus their own time, MISSION_CURRENT shows NAV items only, STATUSTEXT
"Mission: N Name" per item as it starts, MISSION_ITEM_REACHED per NAV item).

A mixin of :class:`~payload_app.sim.mock_autopilot.MockAutopilot`, which holds the state and
the lock; the PX4 double (:mod:`payload_app.sim.mock_px4`) overrides the storage and the
execution where PX4 differs.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from continuum_payload.errors import PayloadOperationError
from mavlink_bridge.mission import is_nav_command
from payload_app.ardupilot_storage import store
from payload_app.mission_plans import MissionItem
from payload_app.sim.autopilot_link import AutopilotLink
from payload_app.sim.autopilot_messages import COPTER_MODE_LOITER, home_item, item_name


class MissionRefusedError(PayloadOperationError, ValueError):
    """A mission loaded directly that the autopilot's storage refuses an item of."""


class MissionMixin:
    """The mission's storage, protocol and execution (module docstring)."""

    # ------------------------------------------------------------------ the autopilot's storage
    def _empty_mission(self) -> list[MissionItem]:
        """What the vehicle holds with no mission: ArduPilot its home item."""
        return [home_item()]

    def _store(self, item: MissionItem) -> MissionItem | int:
        """An uploaded item as the autopilot stores it, or the MAV_MISSION_RESULT refusing it
        (ArduPilot: :func:`~payload_app.ardupilot_storage.store`)."""
        return store(item)

    def _in_auto(self) -> bool:
        return self._mode == self.AUTO_MODE

    def _has_mission(self) -> bool:
        return len(self.mission) > self.FIRST_ITEM

    def _mission_total(self) -> int:
        """MISSION_CURRENT.total: ArduPilot's excludes home (item 0)."""
        return len(self.mission) - self.FIRST_ITEM

    def load_mission(self, items: Iterable[MissionItem]) -> None:
        """Replace the mission directly (as if a GCS uploaded it: each item goes through the
        autopilot's storage, :meth:`_store`; ArduPilot's home item 0 is added). An item the
        autopilot would refuse raises :class:`MissionRefusedError`."""
        stored: list[MissionItem] = []
        for i, it in enumerate(items, start=self.FIRST_ITEM):
            st = self._store(it)
            if isinstance(st, int):
                raise MissionRefusedError(f"mission item {i} (command {it.command}) refused by "
                                 f"the autopilot's storage: MAV_MISSION_RESULT {st}")
            stored.append(st)
        with self._lock:
            self.mission = [*self._empty_mission(), *stored]
            self._mission_running = False
            self._mission_complete = False
            self._current = 0

    def start_mission(self) -> None:
        """Arm, switch to AUTO and start the mission at item 1."""
        with self._lock:
            self._armed = True
            self._start_mission_locked()

    @property
    def current_seq(self) -> int:
        with self._lock:
            return self._current

    @property
    def mission_complete(self) -> bool:
        """The mission ran to its last item ("Mission complete" was said)."""
        with self._lock:
            return self._mission_complete

    # ------------------------------------------------------------------ mission protocol
    def _item_msg(self, dst: tuple[int, int], seq: int, legacy: bool) -> Any:
        it = self.mission[seq]
        cls = mav.MAVLink_mission_item_message if legacy else mav.MAVLink_mission_item_int_message
        x: float = it.x / 1e7 if legacy else it.x
        y: float = it.y / 1e7 if legacy else it.y
        # ArduPilot marks no item "current" in a download (seen disarmed, NOT_STARTED)
        current = int(seq == self._current and self._mission_running)
        return cls(dst[0], dst[1], seq, it.frame, it.command, current,
                   it.autocontinue, it.param1, it.param2, it.param3, it.param4, x, y, it.z,
                   mav.MAV_MISSION_TYPE_MISSION)

    def _request_next(self, link: AutopilotLink) -> None:
        up = self._upload
        assert up is not None
        up.last_request_s = time.monotonic()
        self._send_link(link, mav.MAVLink_mission_request_int_message(
            up.src[0], up.src[1], up.next_seq, mav.MAV_MISSION_TYPE_MISSION))

    def _upload_item(self, link: AutopilotLink, src: tuple[int, int], m: Any) -> None:
        up = self._upload
        if up is None or up.src != src:
            self._send_link(link, mav.MAVLink_mission_ack_message(
                src[0], src[1], mav.MAV_MISSION_DENIED, 0))
            return
        if m.seq != up.next_seq:
            return  # a duplicate; the timer re-requests the one we need
        if m.get_type() == "MISSION_ITEM":  # float lat/lon: ArduPilot's range check
            for value, error in ((m.x, mav.MAV_MISSION_INVALID_PARAM5_X),
                                 (m.y, mav.MAV_MISSION_INVALID_PARAM6_Y)):
                if not (math.isfinite(value) and abs(value * 1e7) < 2.0**31):
                    self._upload = None
                    self._send_link(link, mav.MAVLink_mission_ack_message(
                        src[0], src[1], error, 0))
                    return
        stored = self._store(MissionItem.from_message(m))
        if isinstance(stored, int):  # refused, as ArduPilot refuses it (e.g. USER commands)
            self._upload = None
            self._send_link(link, mav.MAVLink_mission_ack_message(src[0], src[1], stored, 0))
            return
        if m.seq >= self.FIRST_ITEM:  # item 0 is home: ArduPilot keeps its own
            if m.seq < len(self.mission):
                self.mission[m.seq] = stored
            else:
                self.mission.append(stored)
        up.next_seq += 1
        up.retries = 0
        if up.next_seq < up.count:
            self._request_next(link)
            return
        self._upload = None
        self._mission_running = False
        self._mission_complete = False
        self._current = 0
        self._send_link(link, mav.MAVLink_mission_ack_message(
            src[0], src[1], mav.MAV_MISSION_ACCEPTED, 0))
        if self.UPLOAD_TEXT is not None:
            self._send_statustext(self.UPLOAD_TEXT)

    def _upload_tick(self, _t: float) -> None:
        up = self._upload
        if up is None or time.monotonic() - up.last_request_s < 1.5:
            return
        up.retries += 1
        if up.retries > 5:
            self._upload = None
            return
        self._request_next(self._links[up.link])

    # ------------------------------------------------------------------ mission execution
    def _start_mission_locked(self) -> None:
        if not self._has_mission():
            return
        self._mode = self.AUTO_MODE
        self._mission_running = True
        self._mission_complete = False
        first = next((i for i in range(self.FIRST_ITEM, len(self.mission))
                      if is_nav_command(self.mission[i].command)), None)
        if first is None:
            self._run_do_items(self.FIRST_ITEM)
            self._finish_mission()
            return
        self._run_do_items(self.FIRST_ITEM, until=first)
        self._begin_item(first, self.now())

    def _nav_duration_s(self, it: MissionItem) -> float:
        if it.command == mav.MAV_CMD_NAV_DELAY:
            return max(0.0, it.param1)
        if it.command == mav.MAV_CMD_NAV_SCRIPT_TIME:
            return max(0.0, it.param2)
        if it.command == mav.MAV_CMD_NAV_LOITER_TIME:
            return self.nav_leg_s + max(0.0, it.param1)
        if it.command == mav.MAV_CMD_NAV_WAYPOINT:
            return self.nav_leg_s + max(0.0, it.param1)
        return self.nav_leg_s

    def _jump_to(self, seq: int, t: float) -> None:
        """A running mission set to ``seq``: a DO item runs with the DO items after it, then
        the next NAV item starts."""
        if is_nav_command(self.mission[seq].command):
            self._begin_item(seq, t)
            return
        nxt = next((i for i in range(seq, len(self.mission))
                    if is_nav_command(self.mission[i].command)), None)
        self._run_do_items(seq, until=nxt)
        if nxt is None:
            self._finish_mission()
        else:
            self._begin_item(nxt, t)

    def _begin_item(self, seq: int, t: float) -> None:
        self._mission_running = True
        self._current = seq
        it = self.mission[seq]
        self._send_statustext(f"Mission: {seq} {item_name(it.command)}")
        self._nav_end_s = t + self._nav_duration_s(it)
        if it.command != mav.MAV_CMD_NAV_DELAY:  # ArduCopter: after a delay, as it ends
            self._run_do_items(seq + 1)

    def _run_do_items(self, start: int, until: int | None = None) -> None:
        end = len(self.mission) if until is None else until
        for j in range(start, end):
            if is_nav_command(self.mission[j].command):
                break
            self._send_statustext(f"Mission: {j} {item_name(self.mission[j].command)}")

    def _mission_tick(self, t: float) -> None:
        if not self._mission_running or not self._in_auto():
            return
        if t < self._nav_end_s:
            return
        self._broadcast(mav.MAVLink_mission_item_reached_message(self._current))
        if self.mission[self._current].command == mav.MAV_CMD_NAV_DELAY:
            self._run_do_items(self._current + 1)
        nxt = next((i for i in range(self._current + 1, len(self.mission))
                    if is_nav_command(self.mission[i].command)), None)
        if nxt is None:
            self._finish_mission()
        else:
            self._begin_item(nxt, t)

    def _finish_mission(self) -> None:
        self._mission_running = False
        self._mission_complete = True
        landed = self.FIRST_ITEM <= self._current < len(self.mission) and \
            self.mission[self._current].command == mav.MAV_CMD_NAV_LAND
        if landed:
            self._armed = False  # ArduCopter disarms by itself once landed
        else:
            self._mode = COPTER_MODE_LOITER
        self._send_statustext("Mission complete")
