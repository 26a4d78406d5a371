"""The mocked autopilot's PX4 personality: what PX4 SITL (SIH) was seen to do towards a
companion, where it differs from the ArduPilot the mock is built on (README, "Missions:
payload items", PX4 part).

Covered here: HEARTBEAT autopilot MAV_AUTOPILOT_PX4; ATTITUDE_QUATERNION (50 Hz), HIGHRES_IMU
(50 Hz, PX4's Onboard-mode default in ``mavlink_main.cpp``) and MISSION_CURRENT (1 Hz) streamed
on the companion link unasked; SET_MESSAGE_INTERVAL for
MISSION_CURRENT ACKed FAILED (the stream goes on); MISSION_CURRENT ``total`` 65535 while no
mission is stored. Not yet: PX4's mission storage (no home item at seq 0), MISSION_CURRENT on DO
items, DO items run when reached and re-sent as COMMAND_LONG to (1, 0).
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from payload_app.mock_autopilot import MockAutopilot, _c_uint32

ONBOARD_DEFAULT_STREAMS_S = {
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 1 / 50,
    mav.MAVLINK_MSG_ID_HIGHRES_IMU: 1 / 50,
    mav.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
}


class MockPx4Autopilot(MockAutopilot):
    """:class:`MockAutopilot` as PX4 on its Onboard (companion) link."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        companion = self._links["companion"]
        for msgid, interval in ONBOARD_DEFAULT_STREAMS_S.items():
            companion.streams[msgid] = [interval, 0.0]

    def _heartbeat_msg(self) -> Any:
        hb = super()._heartbeat_msg()
        hb.autopilot = mav.MAV_AUTOPILOT_PX4
        return hb

    def _make_stream_msg(self, msgid: int, t: float) -> Any:
        msg = super()._make_stream_msg(msgid, t)
        if msgid == mav.MAVLINK_MSG_ID_MISSION_CURRENT and len(self.mission) <= 1:
            msg.total = 0xFFFF  # PX4: no mission stored
        return msg

    def _handle_command(self, link: Any, src: tuple[int, int], m: Any) -> None:
        if m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL and \
                _c_uint32(m.param1) == mav.MAVLINK_MSG_ID_MISSION_CURRENT:
            self._ack(link, src, m.command, mav.MAV_RESULT_FAILED)  # as PX4; it streams anyway
            return
        super()._handle_command(link, src, m)
