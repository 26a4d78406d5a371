"""How the mocked ArduPilot routes what it receives and answers what is for it: route
learning, forwarding (heartbeats to every link, addressed messages to where the target was
heard, unknown messages dropped), and the local handling of commands, stream requests, mode
changes, signing and the mission protocol's messages (the protocol's state and execution are
:class:`~payload_app.sim.autopilot_mission.MissionMixin`'s).

A mixin of :class:`~payload_app.sim.mock_autopilot.MockAutopilot`, which holds the state
(links, routes, mode, mission) and the lock every method here runs under (its thread).
"""

from __future__ import annotations

import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from payload_app.sim.autopilot_link import AutopilotLink, MissionUpload, Received
from payload_app.sim.autopilot_messages import COPTER_MODES, c_int32, c_uint32
from payload_app.sim.autopilot_signing import SIGNING_REFUSED_ARMED


class RoutingMixin:
    """Receiving, routing and answering (module docstring)."""

    def _handle(self, link: AutopilotLink, m: Any) -> None:
        kinds, left = self._losses.get(link.name, (frozenset(), 0))
        if left > 0 and m.get_type() in kinds:
            self._losses[link.name] = (kinds, left - 1)
            self.lost.append(Received(time.monotonic(), link.name, m))
            return
        if self.DROPS_UNKNOWN_MESSAGES and isinstance(m, mav.MAVLink_unknown):
            return
        src = (m.get_srcSystem(), m.get_srcComponent())
        now = time.monotonic()
        link.heard = True
        if src != (self.system_id, self.component_id):
            self._routes[src] = link.name
        self.received.append(Received(now, link.name, m))
        self._received_total += 1
        self._cond.notify_all()
        mtype = m.get_type()
        if mtype in ("RADIO", "RADIO_STATUS"):
            return
        target_sys = getattr(m, "target_system", 0) if "target_system" in m.fieldnames else 0
        target_comp = (getattr(m, "target_component", 0)
                       if "target_component" in m.fieldnames else 0)
        local = False
        if mtype == "HEARTBEAT":
            self._forward(link, m, exclude_unheard=False)
            return
        if target_sys == 0:
            self._forward(link, m, exclude_unheard=True)
            local = True
        elif target_sys == self.system_id:
            if target_comp == self.component_id:
                local = True
            elif target_comp == 0:
                self._forward(link, m, exclude_unheard=True, only_system=target_sys)
                local = True
            else:
                dest = self._routes.get((target_sys, target_comp))
                if dest is None:
                    local = True  # never heard that component: the autopilot handles it
                elif dest != link.name:
                    self._forward_to(self._links[dest], m)
        else:
            for (sysid, _comp), name in list(self._routes.items()):
                if sysid == target_sys and name != link.name:
                    self._forward_to(self._links[name], m)
                    break
        if local:
            self._handle_local(link, src, m)

    def _forward(self, origin: AutopilotLink, m: Any, *, exclude_unheard: bool,
                 only_system: int | None = None) -> None:
        for link in self._links.values():
            if link is origin:
                continue
            if exclude_unheard and not link.heard:
                continue
            if only_system is not None and not any(
                    s == only_system and n == link.name for (s, _c), n in self._routes.items()):
                continue
            self._forward_to(link, m)

    def _forward_to(self, link: AutopilotLink, m: Any) -> None:
        if not link.cut:
            link.transport.send(bytes(m.get_msgbuf()))

    def _ack(self, link: AutopilotLink, src: tuple[int, int], command: int, result: int) -> None:
        self._send_link(link, mav.MAVLink_command_ack_message(command, result, 0, 0, *src))

    def _handle_local(self, link: AutopilotLink, src: tuple[int, int], m: Any) -> None:
        mtype = m.get_type()
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self._handle_command(link, src, m)
        elif mtype == "REQUEST_DATA_STREAM":
            rate = m.req_message_rate if m.start_stop else 0
            groups = {
                mav.MAV_DATA_STREAM_ALL: self.streamable,
                mav.MAV_DATA_STREAM_EXTENDED_STATUS: {mav.MAVLINK_MSG_ID_SYS_STATUS,
                                                      mav.MAVLINK_MSG_ID_MISSION_CURRENT},
                mav.MAV_DATA_STREAM_POSITION: {mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                               mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED},
                mav.MAV_DATA_STREAM_EXTRA1: {mav.MAVLINK_MSG_ID_ATTITUDE},
                mav.MAV_DATA_STREAM_RAW_SENSORS: {mav.MAVLINK_MSG_ID_RAW_IMU},
            }
            for msgid in groups.get(m.req_stream_id, set()):
                self._set_stream(link, msgid, 1.0 / rate if rate > 0 else -1.0)
        elif mtype == "MISSION_REQUEST_LIST":
            if m.mission_type == mav.MAV_MISSION_TYPE_MISSION:
                self._send_link(link, mav.MAVLink_mission_count_message(
                    src[0], src[1], len(self.mission), m.mission_type))
            else:
                self._send_link(link, mav.MAVLink_mission_count_message(
                    src[0], src[1], 0, m.mission_type))
        elif mtype in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if self._upload is not None and self._upload.src == src:
                return  # requests are ours to send during an upload
            if 0 <= m.seq < len(self.mission):
                self._send_link(link, self._item_msg(src, m.seq, mtype == "MISSION_REQUEST"))
            else:
                self._send_link(link, mav.MAVLink_mission_ack_message(
                    src[0], src[1], mav.MAV_MISSION_INVALID_SEQUENCE, 0))
        elif mtype == "MISSION_COUNT":
            if m.mission_type != mav.MAV_MISSION_TYPE_MISSION:
                self._send_link(link, mav.MAVLink_mission_ack_message(
                    src[0], src[1], mav.MAV_MISSION_UNSUPPORTED, m.mission_type))
                return
            if m.count == 0:
                self.load_mission([])
                self._send_link(link, mav.MAVLink_mission_ack_message(
                    src[0], src[1], mav.MAV_MISSION_ACCEPTED, 0))
                return
            # ArduPilot truncates its mission to the new count at once and then writes the
            # items as they arrive: a refused item leaves the old one at that seq
            del self.mission[max(self.FIRST_ITEM, m.count):]
            self._upload = MissionUpload(link.name, src, m.count, [], 0, time.monotonic())
            self._request_next(link)
        elif mtype in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._upload_item(link, src, m)
        elif mtype == "MISSION_CLEAR_ALL":
            self.load_mission([])
            self._send_link(link, mav.MAVLink_mission_ack_message(
                src[0], src[1], mav.MAV_MISSION_ACCEPTED, 0))
        elif mtype == "MISSION_SET_CURRENT":
            if not self.FIRST_ITEM <= m.seq < len(self.mission):
                return
            if self._mission_running:
                self._jump_to(m.seq, self.now())
            else:
                # ArduPilot only moves where the mission will start: it stays NOT_STARTED
                # (MISSION_CURRENT shows the item, a DO item then the NAV item after it)
                self._current = m.seq
                self._set_current_pending = True
        elif mtype == "SET_MODE":
            if int(m.custom_mode) in COPTER_MODES:
                self._set_mode(int(m.custom_mode))
        elif mtype == "SETUP_SIGNING" and self.TAKES_SIGNING_KEY:
            # it got here, so it passed this link's check (autopilot_signing's docstring)
            if self._armed:
                self._send_statustext(SIGNING_REFUSED_ARMED, mav.MAV_SEVERITY_WARNING)
            else:
                self.signing.setup(bytes(m.secret_key), int(m.initial_timestamp))

    def _handle_command(self, link: AutopilotLink, src: tuple[int, int], m: Any) -> None:
        """Answer a command as ArduCopter does, whatever its params hold (NaN, inf, huge):
        every attempt gets exactly one COMMAND_ACK and nothing here raises."""
        cmd = m.command
        ok, bad = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            msgid = c_uint32(m.param1)
            if msgid == mav.MAVLINK_MSG_ID_HEARTBEAT:
                self._ack(link, src, cmd, ok)  # heartbeats go out at 1 Hz regardless
                return
            if msgid not in self.streamable:
                self._ack(link, src, cmd, bad)  # ArduPilot: DENIED for an unknown id
                return
            interval_us = c_int32(m.param2)
            # 0 = default rate: none for our streams, like SITL's 0 SRx_ rates; < 0 = off
            interval = interval_us / 1e6 if interval_us > 0 else -1.0
            self._set_stream(link, msgid, interval)
            self._ack(link, src, cmd, ok)
        elif cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            msgid = c_uint32(m.param1)
            msg = (self._heartbeat_msg() if msgid == mav.MAVLINK_MSG_ID_HEARTBEAT
                   else self._make_stream_msg(msgid, self.now()) if msgid in self.streamable
                   else None)
            if msg is None:
                self._ack(link, src, cmd, mav.MAV_RESULT_FAILED)  # ArduPilot: FAILED
                return
            self._ack(link, src, cmd, ok)
            self._send_link(link, msg)
        elif cmd == mav.MAV_CMD_MISSION_START:
            if not self._has_mission():
                self._ack(link, src, cmd, bad)
                return
            self._ack(link, src, cmd, ok)
            self._start_mission_locked()
        elif cmd == mav.MAV_CMD_DO_SET_MODE:
            # ArduPilot's _set_mode_common: only custom modes (else DENIED, NaN included);
            # a mode it does not have is FAILED
            if not c_uint32(m.param1) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                self._ack(link, src, cmd, bad)
                return
            mode = c_uint32(m.param2)
            if mode not in COPTER_MODES:
                self._ack(link, src, cmd, mav.MAV_RESULT_FAILED)
                return
            self._ack(link, src, cmd, ok)
            self._set_mode(mode)
        elif cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if m.param1 not in (0.0, 1.0):
                self._ack(link, src, cmd, mav.MAV_RESULT_UNSUPPORTED)  # ArduPilot: so for NaN
                return
            was_armed, self._armed = self._armed, m.param1 == 1.0
            self._ack(link, src, cmd, ok)
            if self._armed and not was_armed and self._in_auto() \
                    and self._has_mission():  # armed in AUTO (AUTO_OPTIONS 7): it starts
                self._start_mission_locked()
        else:
            self._ack(link, src, cmd, mav.MAV_RESULT_UNSUPPORTED)

    def _set_mode(self, mode: int) -> None:
        previous = self._mode
        self._mode = mode
        if mode == self.AUTO_MODE and previous != self.AUTO_MODE and self._has_mission() \
                and self._armed:  # disarmed, ArduCopter's mission stays NOT_STARTED in AUTO
            self._start_mission_locked()
        elif mode != self.AUTO_MODE:
            self._mission_running = False

    def _set_stream(self, link: AutopilotLink, msgid: int, interval_s: float) -> None:
        if interval_s <= 0:
            link.streams.pop(msgid, None)
        else:
            link.streams[msgid] = [interval_s, self.now()]
