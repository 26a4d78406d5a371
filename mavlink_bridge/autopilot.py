"""Inputs from the autopilot: stream requests (SET_MESSAGE_INTERVAL with ACK and retries),
HEARTBEAT → armed/mode, ATTITUDE_QUATERNION → attitude samples, HIGHRES_IMU/SCALED_IMU →
accelerometer samples, MISSION_CURRENT, and when to re-download the mission. Pure protocol
state; messages go out through ``send``.

The accelerometer (issue 12, the arm's self-load in a moving base): HIGHRES_IMU (105) is
requested at the attitude's rate. ArduPilot sends it on boards with more than 1 MB of flash
(and SITL; ``GCS_MAVLINK::send_highres_imu``: ``xacc..zacc`` = ``AP_InertialSensor::get_accel``,
m/s², body frame, ``time_usec`` since boot) and DENIES the request where it is compiled out;
PX4 streams it on its Onboard link by default (50 Hz). When the request is not ACCEPTED, the
fallback is SCALED_IMU (26; every ArduPilot: the same accelerometer in mG, int16,
``time_boot_ms``). Both are the specific force, gravity included."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from mavlink_bridge import dialect
from mavlink_bridge.api import AccelerometerSample, AttitudeSample, AutopilotState, MissionCurrent
from mavlink_bridge.commands import MAV_CMD_REQUEST_MESSAGE, MAV_CMD_SET_MESSAGE_INTERVAL
from mavlink_bridge.link import mavutil  # imported there without the dialect it does not need

_mav = dialect.load()
MSG_ID_ATTITUDE_QUATERNION: int = _mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
MSG_ID_MISSION_CURRENT: int = _mav.MAVLINK_MSG_ID_MISSION_CURRENT
MSG_ID_HIGHRES_IMU: int = _mav.MAVLINK_MSG_ID_HIGHRES_IMU
MSG_ID_SCALED_IMU: int = _mav.MAVLINK_MSG_ID_SCALED_IMU
#: MAVLink's mG: a thousandth of standard gravity (ArduPilot's GRAVITY_MSS), in m/s²
MG_TO_MPS2 = 9.80665e-3
MAV_RESULT_ACCEPTED: int = _mav.MAV_RESULT_ACCEPTED
MAV_RESULT_IN_PROGRESS: int = _mav.MAV_RESULT_IN_PROGRESS
MAV_MODE_FLAG_SAFETY_ARMED: int = _mav.MAV_MODE_FLAG_SAFETY_ARMED
#: The MISSION_CURRENT interval we ask the autopilot for: a new item is seen up to this late.
MISSION_CURRENT_INTERVAL_S = 1.0


def autopilot_state(msg: Any) -> AutopilotState:
    try:
        mode = str(mavutil.mode_string_v10(msg))
    except Exception:
        mode = f"Mode({msg.custom_mode})"
    return AutopilotState(
        armed=bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED), mode=mode,
        custom_mode=int(msg.custom_mode), base_mode=int(msg.base_mode),
        system_status=int(msg.system_status), autopilot=int(msg.autopilot),
        vehicle_type=int(msg.type),
    )


def attitude_sample(msg: Any, t_monotonic_s: float) -> AttitudeSample:
    return AttitudeSample(
        t_monotonic_s=t_monotonic_s,
        q_wxyz=(float(msg.q1), float(msg.q2), float(msg.q3), float(msg.q4)),
        rates_body_rad_s=(float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)),
        time_boot_ms=int(msg.time_boot_ms),
    )


def attitude_sample_from_euler(msg: Any, t_monotonic_s: float) -> AttitudeSample:
    """ATTITUDE (roll, pitch, yaw in rad; ZYX order; body FRD → local NED) as the same sample,
    its quaternion in (w, x, y, z) order. For autopilots that stream no ATTITUDE_QUATERNION
    (e.g. one built on MAVSDK's TelemetryServer)."""
    cr, sr = math.cos(msg.roll / 2), math.sin(msg.roll / 2)
    cp, sp = math.cos(msg.pitch / 2), math.sin(msg.pitch / 2)
    cy, sy = math.cos(msg.yaw / 2), math.sin(msg.yaw / 2)
    q_wxyz = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
              cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)
    return AttitudeSample(
        t_monotonic_s=t_monotonic_s, q_wxyz=q_wxyz,
        rates_body_rad_s=(float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)),
        time_boot_ms=int(msg.time_boot_ms),
    )


def accelerometer_sample(msg: Any, t_monotonic_s: float) -> AccelerometerSample | None:
    """HIGHRES_IMU (m/s², ``time_usec``) or SCALED_IMU (mG, ``time_boot_ms``) as the body-frame
    specific force in m/s²; None for a reading that is not finite."""
    if msg.get_type() == "HIGHRES_IMU":
        f = (float(msg.xacc), float(msg.yacc), float(msg.zacc))
        boot_s = int(msg.time_usec) * 1e-6
    else:
        f = (msg.xacc * MG_TO_MPS2, msg.yacc * MG_TO_MPS2, msg.zacc * MG_TO_MPS2)
        boot_s = int(msg.time_boot_ms) * 1e-3
    if not all(math.isfinite(v) for v in f):
        return None
    return AccelerometerSample(t_monotonic_s=t_monotonic_s, specific_force_body_mps2=f,
                               time_boot_s=boot_s, source=str(msg.get_type()))


#: MISSION_CURRENT.total when the vehicle holds no mission (PX4 sends it until an upload)
TOTAL_NO_MISSION = 0xFFFF


def mission_current(msg: Any) -> MissionCurrent:
    """``total`` UINT16_MAX (no mission) becomes 0 (unknown): read raw, PX4's 65535 differed
    from every downloaded length and made the bridge download the empty mission every second;
    the change to a real count after an upload still starts a download."""
    total = int(getattr(msg, "total", 0) or 0)
    return MissionCurrent(
        seq=int(msg.seq), total=0 if total == TOTAL_NO_MISSION else total,
        mission_state=int(getattr(msg, "mission_state", 0) or 0),
        mission_id=int(getattr(msg, "mission_id", 0) or 0),
    )


@dataclass(slots=True)
class _Request:
    command: int
    params: tuple[float, ...]
    confirmation: int = 0
    deadline_s: float = 0.0


class StreamRequester:
    """Sends one COMMAND_LONG at a time to the autopilot and waits for its ACK (retries with
    ``confirmation`` incremented)."""

    def __init__(self, m: ModuleType, send: Callable[[Any], None], *, timeout_s: float = 1.0,
                 retries: int = 3) -> None:
        self._m = m
        self._send = send
        self.timeout_s = timeout_s
        self.retries = retries
        self._queue: deque[_Request] = deque()
        self._current: _Request | None = None
        self._target = (1, 1)
        self.acked: list[tuple[int, int]] = []  # (command, result) answered by the autopilot
        self.gave_up: list[int] = []

    def request_streams(self, target: tuple[int, int], attitude_rate_hz: float,
                        now_s: float, *, acceleration: bool = False) -> None:
        """ATTITUDE_QUATERNION at ``attitude_rate_hz``, MISSION_CURRENT at 1 Hz, and one
        MISSION_CURRENT right away; with ``acceleration``, then HIGHRES_IMU at the attitude's
        rate (SCALED_IMU if that is refused)."""
        self._target = target
        self._queue.clear()
        self._current = None
        interval_us = 1e6 / attitude_rate_hz
        self._queue.extend([
            _Request(MAV_CMD_SET_MESSAGE_INTERVAL, (MSG_ID_ATTITUDE_QUATERNION, interval_us)),
            _Request(MAV_CMD_SET_MESSAGE_INTERVAL,
                     (MSG_ID_MISSION_CURRENT, MISSION_CURRENT_INTERVAL_S * 1e6)),
            _Request(MAV_CMD_REQUEST_MESSAGE, (MSG_ID_MISSION_CURRENT,)),
        ])
        if acceleration:
            self._queue.append(_Request(MAV_CMD_SET_MESSAGE_INTERVAL,
                                        (MSG_ID_HIGHRES_IMU, interval_us)))
        self._next(now_s)

    def _fall_back(self, req: _Request, accepted: bool) -> None:
        """HIGHRES_IMU refused (or never answered): ask for SCALED_IMU at the same rate."""
        if (not accepted and req.command == MAV_CMD_SET_MESSAGE_INTERVAL
                and req.params[0] == MSG_ID_HIGHRES_IMU):
            self._queue.appendleft(_Request(MAV_CMD_SET_MESSAGE_INTERVAL,
                                            (MSG_ID_SCALED_IMU, req.params[1])))

    def _next(self, now_s: float) -> None:
        self._current = self._queue.popleft() if self._queue else None
        if self._current is not None:
            self._transmit(now_s)

    def _transmit(self, now_s: float) -> None:
        req = self._current
        assert req is not None
        p = [*req.params, *[0.0] * (7 - len(req.params))]
        self._send(self._m.MAVLink_command_long_message(
            self._target[0], self._target[1], req.command, req.confirmation, *p))
        req.deadline_s = now_s + self.timeout_s

    def on_ack(self, msg: Any, now_s: float) -> bool:
        """True if this COMMAND_ACK answered our request."""
        req = self._current
        if req is None or msg.command != req.command or (
            msg.get_srcSystem(), msg.get_srcComponent()) != self._target:
            return False
        if msg.result == MAV_RESULT_IN_PROGRESS:  # keep waiting
            req.deadline_s = now_s + self.timeout_s
            return True
        self.acked.append((req.command, int(msg.result)))
        self._fall_back(req, int(msg.result) == MAV_RESULT_ACCEPTED)
        self._next(now_s)
        return True

    def tick(self, now_s: float) -> None:
        req = self._current
        if req is None or now_s < req.deadline_s:
            return
        if req.confirmation >= self.retries:
            self.gave_up.append(req.command)
            self._fall_back(req, False)
            self._next(now_s)
            return
        req.confirmation += 1
        self._transmit(now_s)
