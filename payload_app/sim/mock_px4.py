"""The mocked autopilot's PX4 personality: what PX4 SITL (SIH) was seen to do towards a
companion, where it differs from the ArduPilot the mock is built on (README, "Missions:
payload items", PX4 part; recorded against PX4 SITL, upstream main of 2026-03).

- HEARTBEAT autopilot MAV_AUTOPILOT_PX4, custom_mode ``main << 16 | sub << 24`` (AUTO.LOITER
  on the ground, AUTO.MISSION once asked; base_mode 29, +128 armed).
- ATTITUDE_QUATERNION (50 Hz) and MISSION_CURRENT (1 Hz) streamed on the companion link and
  on the GCS links unasked, and on the companion link HIGHRES_IMU (50 Hz, PX4's Onboard-mode
  default in ``mavlink_main.cpp``; checked on PX4 SITL); SET_MESSAGE_INTERVAL for
  MISSION_CURRENT ACKed FAILED (the stream goes on).
- Mission storage: no home item, seq 0 is the first item, and the items come back as sent.
  USER commands, NAV_SCRIPT_TIME, DO_SEND_SCRIPT_MESSAGE and DO_SET_SERVO are refused with
  MAV_MISSION_UNSUPPORTED (DO_WINCH, DO_GRIPPER, DO_SET_ACTUATOR are accepted).
- MISSION_CURRENT: ``total`` is the item count, 65535 while none is stored; ``mission_state``
  1 none → 2 not started → 3 active → 5 complete; ``mission_mode`` 1 in AUTO.MISSION, else 2.
- Flying: a DO item runs only once the NAV item before it is reached, and takes no time, so
  the 1 Hz MISSION_CURRENT never shows it (``0, 2, 4, 6`` for ``takeoff, actuator, wp, grab,
  wp, release, land``). MISSION_ITEM_REACHED goes out for every item, NAV and DO, and is
  repeated at 1 Hz for the last one reached. DO_GRIPPER and DO_SET_ACTUATOR are re-sent as
  COMMAND_LONG from (sys, 1) to **(sys, 0)** on every link, ``confirmation`` 0, then 1..3
  from 1 s on every 0.5 s, until someone ACKs; so is DO_TRIGGER_CONTROL at the landing. The
  mode stays AUTO.MISSION, disarmed, after the landing.
- STATUSTEXT goes to the GCS links only (PX4's Onboard link carries none), each text ending
  with a tab, as PX4's do: "Armed by external command", "Executing Mission", "Climb to 5.0
  meters above home", "Takeoff detected", "Landing detected", "Mission finished, landed",
  "Disarmed by landing".
- REQUEST_MESSAGE for MISSION_CURRENT is DENIED (the 1 Hz stream goes on).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.mission import is_nav_command
from payload_app.sim.autopilot_messages import c_uint32
from payload_app.sim.mock_autopilot import MissionItem, MockAutopilot

ONBOARD_DEFAULT_STREAMS_S = {
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 1 / 50,
    mav.MAVLINK_MSG_ID_HIGHRES_IMU: 1 / 50,
    mav.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
}
#: the Normal (GCS) link streams these too, unasked (and much else the app does not rely on)
NORMAL_DEFAULT_STREAMS_S = {k: v for k, v in ONBOARD_DEFAULT_STREAMS_S.items()
                            if k != mav.MAVLINK_MSG_ID_HIGHRES_IMU}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of PX4's (main mode, sub mode)."""
    return (main << 16) | (sub << 24)


PX4_MAIN_AUTO = 4
PX4_AUTO_LOITER = px4_custom_mode(PX4_MAIN_AUTO, 3)
PX4_AUTO_MISSION = px4_custom_mode(PX4_MAIN_AUTO, 4)
PX4_BASE_MODE = (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_AUTO_ENABLED
                 | mav.MAV_MODE_FLAG_GUIDED_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED)  # 29

#: mission items PX4 refused (MISSION_ACK MAV_MISSION_UNSUPPORTED) when uploaded alone
#: (all 15 user commands: WAYPOINT_USER_1 .. USER_5)
REFUSED_ITEMS = frozenset({*range(mav.MAV_CMD_WAYPOINT_USER_1, mav.MAV_CMD_USER_5 + 1),
                           mav.MAV_CMD_NAV_SCRIPT_TIME,
                           mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, mav.MAV_CMD_DO_SET_SERVO})
#: mission commands PX4 re-sends as COMMAND_LONG to (sys, 0) as it runs them
RESENT_COMMANDS = frozenset({mav.MAV_CMD_DO_GRIPPER, mav.MAV_CMD_DO_SET_ACTUATOR})
RESEND_PERIOD_S = 0.5
#: PX4's first re-send comes later than the next ones (measured on PX4 SITL: ≈ 1.0 s)
FIRST_RESEND_S = 1.0
RESEND_RETRIES = 3
#: what PX4 re-sends the same way at the landing (camera triggering off)
LANDING_COMMANDS = (mav.MAV_CMD_DO_TRIGGER_CONTROL,)


def px4_text(text: str) -> str:
    """A STATUSTEXT as PX4 sends it: its texts end with a tab (PX4's marker for a message that
    also has an event; seen on PX4 SITL)."""
    return text + "\t"


#: PX4's texts on a flight, as PX4 SITL sent them to the GCS link (in this order)
TEXT_ARMED = px4_text("Armed by external command")
TEXT_EXECUTING = px4_text("Executing Mission")
TEXT_TAKEOFF_DETECTED = px4_text("Takeoff detected")
TEXT_LANDING_DETECTED = px4_text("Landing detected")
TEXT_MISSION_FINISHED = px4_text("Mission finished, landed")
TEXT_DISARMED = px4_text("Disarmed by landing")


def text_climb(altitude_m: float) -> str:
    """PX4's text as a take-off item starts."""
    return px4_text(f"Climb to {altitude_m:.1f} meters above home")
REACHED_REPEAT_S = 1.0


@dataclass
class _Resend:
    item: MissionItem
    confirmation: int
    due_s: float


class MockPx4Autopilot(MockAutopilot):
    """:class:`MockAutopilot` as PX4 on its Onboard (companion) link."""

    FIRST_ITEM = 0
    AUTO_MODE = PX4_AUTO_MISSION
    #: not measured on PX4 SITL yet: the mock goes on forwarding them
    DROPS_UNKNOWN_MESSAGES = False
    #: not measured on PX4 SITL either: SETUP_SIGNING is ignored
    TAKES_SIGNING_KEY = False
    #: PX4 says nothing after an upload (the PX4 personality sent ArduPilot's text)
    UPLOAD_TEXT = None

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._mode = PX4_AUTO_LOITER
        self._resends: list[_Resend] = []
        self._last_reached: int | None = None
        self._reached_due_s = 0.0
        for link in self._links.values():
            defaults = (ONBOARD_DEFAULT_STREAMS_S if link.role == "companion"
                        else NORMAL_DEFAULT_STREAMS_S)
            for msgid, interval in defaults.items():
                link.streams[msgid] = [interval, 0.0]

    # ------------------------------------------------------------------ storage
    def _empty_mission(self) -> list[MissionItem]:
        return []

    def _store(self, item: MissionItem) -> MissionItem | int:
        if item.command in REFUSED_ITEMS:
            return mav.MAV_MISSION_UNSUPPORTED
        return item

    def _mission_total(self) -> int:
        return len(self.mission) if self.mission else 0xFFFF  # PX4: none stored

    # ------------------------------------------------------------------ what it sends
    def _heartbeat_msg(self) -> Any:
        hb = super()._heartbeat_msg()
        hb.autopilot = mav.MAV_AUTOPILOT_PX4
        hb.base_mode = PX4_BASE_MODE | (mav.MAV_MODE_FLAG_SAFETY_ARMED if self._armed else 0)
        return hb

    def _make_stream_msg(self, msgid: int, t: float) -> Any:
        msg = super()._make_stream_msg(msgid, t)
        if msgid == mav.MAVLINK_MSG_ID_MISSION_CURRENT:
            msg.mission_mode = 1 if self._in_auto() else 2
        return msg

    # ------------------------------------------------------------------ what it is asked
    def _handle_local(self, link: Any, src: tuple[int, int], m: Any) -> None:
        if m.get_type() == "COMMAND_ACK":
            self._resends = [r for r in self._resends if r.item.command != m.command]
            return
        super()._handle_local(link, src, m)

    def _handle_command(self, link: Any, src: tuple[int, int], m: Any) -> None:
        if m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL and \
                c_uint32(m.param1) == mav.MAVLINK_MSG_ID_MISSION_CURRENT:
            self._ack(link, src, m.command, mav.MAV_RESULT_FAILED)  # as PX4; it streams anyway
            return
        if m.command == mav.MAV_CMD_REQUEST_MESSAGE and \
                c_uint32(m.param1) == mav.MAVLINK_MSG_ID_MISSION_CURRENT:
            self._ack(link, src, m.command, mav.MAV_RESULT_DENIED)  # as PX4
            return
        if m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            was_armed = self._armed
            super()._handle_command(link, src, m)
            if self._armed and not was_armed:
                self._send_statustext(TEXT_ARMED)
            return
        if m.command == mav.MAV_CMD_DO_SET_MODE:
            # PX4: p1 base mode with the custom flag, p2 main mode, p3 sub mode
            if not c_uint32(m.param1) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                self._ack(link, src, m.command, mav.MAV_RESULT_DENIED)
                return
            self._ack(link, src, m.command, mav.MAV_RESULT_ACCEPTED)
            self._set_mode(px4_custom_mode(c_uint32(m.param2) & 0xFF,
                                           c_uint32(m.param3) & 0xFF))
            return
        super()._handle_command(link, src, m)

    # ------------------------------------------------------------------ flying the mission
    def _start_mission_locked(self) -> None:
        if not self._has_mission():
            return
        start = 0 if self._mission_complete or self._current >= len(self.mission) \
            else self._current
        self._mode = self.AUTO_MODE
        self._mission_complete = False
        self._send_statustext(TEXT_EXECUTING)
        self._begin_item(start, self.now())

    def _begin_item(self, seq: int, t: float) -> None:
        """Make ``seq`` current; DO items run at once, in order, up to the next NAV item."""
        while seq < len(self.mission) and not is_nav_command(self.mission[seq].command):
            self._run_do(seq, t)
            seq += 1
        if seq >= len(self.mission):
            self._finish_mission()
            return
        self._mission_running = True
        self._current = seq
        self._nav_end_s = t + self._nav_duration_s(self.mission[seq])
        if self.mission[seq].command == mav.MAV_CMD_NAV_TAKEOFF:
            self._send_statustext(text_climb(self.mission[seq].z))

    def _jump_to(self, seq: int, t: float) -> None:
        self._begin_item(seq, t)

    def _run_do(self, seq: int, t: float) -> None:
        self._reached(seq, t)
        it = self.mission[seq]
        if it.command in RESENT_COMMANDS:
            self._resend(it, t)

    def _resend(self, it: MissionItem, t: float) -> None:
        """Send ``it`` as COMMAND_LONG now and again until ACKed (confirmation 1..3)."""
        self._send_command_long(it, 0)
        self._resends.append(_Resend(it, 1, t + FIRST_RESEND_S))

    def _reached(self, seq: int, t: float) -> None:
        self._broadcast(mav.MAVLink_mission_item_reached_message(seq))
        self._last_reached = seq
        self._reached_due_s = t + REACHED_REPEAT_S

    def _send_statustext(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        self.statustexts.append(text)
        msg = mav.MAVLink_statustext_message(severity, text.encode()[:50])
        for link in self._links.values():
            if link.role != "companion":  # PX4's Onboard link carries no STATUSTEXT
                self._send_link(link, msg)

    def _send_command_long(self, it: MissionItem, confirmation: int) -> None:
        self._broadcast(mav.MAVLink_command_long_message(
            self.system_id, 0, it.command, confirmation, it.param1, it.param2, it.param3,
            it.param4, float(it.x), float(it.y), it.z))

    def _mission_tick(self, t: float) -> None:
        for r in list(self._resends):
            if t >= r.due_s:
                self._send_command_long(r.item, r.confirmation)
                r.confirmation += 1
                r.due_s = t + RESEND_PERIOD_S
                if r.confirmation > RESEND_RETRIES:
                    self._resends.remove(r)
        if self._last_reached is not None and t >= self._reached_due_s:
            self._broadcast(mav.MAVLink_mission_item_reached_message(self._last_reached))
            self._reached_due_s = t + REACHED_REPEAT_S
        if not self._mission_running or not self._in_auto() or t < self._nav_end_s:
            return
        seq = self._current
        if self.mission[seq].command == mav.MAV_CMD_NAV_TAKEOFF:
            self._send_statustext(TEXT_TAKEOFF_DETECTED)
        if self.mission[seq].command == mav.MAV_CMD_NAV_LAND:
            self._send_statustext(TEXT_LANDING_DETECTED)
            for command in LANDING_COMMANDS:  # camera triggering off (p1 0)
                self._resend(MissionItem(command=command, param1=0.0), t)
        self._reached(seq, t)
        self._begin_item(seq + 1, t)

    def _finish_mission(self) -> None:
        self._mission_running = False
        self._mission_complete = True
        if self.mission and self.mission[self._current].command == mav.MAV_CMD_NAV_LAND:
            self._send_statustext(TEXT_MISSION_FINISHED)
            self._armed = False
            self._send_statustext(TEXT_DISARMED)
        # PX4 stays in AUTO.MISSION; with no landing it loiters at the last item
