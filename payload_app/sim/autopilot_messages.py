"""What the mocked ArduPilot sends about the vehicle, and its constants: the messages of the
vehicle state (attitude, position, the accelerometer as ArduPilot encodes it, SYS_STATUS, home),
the streams it can send, ArduCopter's modes, the names its STATUSTEXTs give mission items, and
the C conversions ArduPilot applies to a command's float params.

Change how the mock encodes a vehicle message here; when it sends one in
:mod:`payload_app.sim.mock_autopilot` (its streams) and :mod:`payload_app.sim.autopilot_routing`
(REQUEST_MESSAGE).
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from estimation.base_accel import specific_force_from_accel_ned
from estimation.frames import quat_wxyz_to_matrix
from estimation.selfload import GRAVITY_M_S2
from payload_app.mission_plans import MissionItem
from payload_app.sim.vehicle_motion import VehicleState

COPTER_MODE_AUTO = 3
COPTER_MODE_GUIDED = 4
COPTER_MODE_LOITER = 5


STREAMABLE = {
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mav.MAVLINK_MSG_ID_ATTITUDE,
    mav.MAVLINK_MSG_ID_MISSION_CURRENT,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mav.MAVLINK_MSG_ID_SYS_STATUS,
    mav.MAVLINK_MSG_ID_HOME_POSITION,
    mav.MAVLINK_MSG_ID_HIGHRES_IMU,
    mav.MAVLINK_MSG_ID_SCALED_IMU,
    mav.MAVLINK_MSG_ID_RAW_IMU,
}

#: HIGHRES_IMU.fields_updated: x/y/z acceleration and x/y/z gyro (the mock has no compass or
#: barometer; ArduPilot adds their bits, 0x1c0 and 0x1e00, where it has them)
HIGHRES_IMU_ACCEL_GYRO_FIELDS = 0x3F

_ITEM_NAMES = {
    mav.MAV_CMD_NAV_WAYPOINT: "WP",
    mav.MAV_CMD_NAV_TAKEOFF: "Takeoff",
    mav.MAV_CMD_NAV_LAND: "Land",
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: "RTL",
    mav.MAV_CMD_NAV_LOITER_TIME: "LoitTime",
    mav.MAV_CMD_NAV_DELAY: "Delay",
    mav.MAV_CMD_NAV_SCRIPT_TIME: "NavScriptTime",
    mav.MAV_CMD_DO_SET_SERVO: "SetServo",
    mav.MAV_CMD_DO_SET_RELAY: "SetRelay",
    mav.MAV_CMD_DO_GRIPPER: "Gripper",
    mav.MAV_CMD_DO_WINCH: "Winch",
    mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE: "SendScriptMessage",
    mav.MAV_CMD_DO_CHANGE_SPEED: "ChangeSpeed",
    mav.MAV_CMD_DO_JUMP: "Jump",
}

HOME_LAT_E7 = -353632610  # ArduPilot SITL's default home (CMAC, Canberra)
HOME_LON_E7 = 1491652300
HOME_ALT_MM = 584000


# ArduCopter's flight mode numbers (custom_mode), from the dialect; others are refused.
COPTER_MODES = frozenset(k for k, e in mav.enums["COPTER_MODE"].items()
                         if not e.name.endswith("ENUM_END"))


def c_uint32(v: float) -> int:
    """A float command param as ArduPilot's ``(uint32_t)param`` yields it on x86 SITL: NaN
    and inf come out as 0 (observed on SITL: SET_MESSAGE_INTERVAL and REQUEST_MESSAGE with
    param1 NaN are ACCEPTED, for HEARTBEAT); a value out of range is an id nobody knows (-1)."""
    if not math.isfinite(v):
        return 0
    return int(v) if 0 <= v < 2.0**32 else -1


def c_int32(v: float) -> int:
    """``(int32_t)param`` on x86: NaN, inf and out-of-range values give INT32_MIN."""
    if not math.isfinite(v) or not -2.0**31 <= v < 2.0**31:
        return -(2**31)
    return int(v)


def imu_message(msgid: int, s: VehicleState) -> Any:
    """HIGHRES_IMU, SCALED_IMU or RAW_IMU of the vehicle state ``s``, as ArduPilot encodes
    them (``GCS_MAVLINK::send_highres_imu``/``send_scaled_imu``/``send_raw_imu``)."""
    f = specific_force_from_accel_ned(quat_wxyz_to_matrix(s.q_ned_body_wxyz), s.accel_ned_mps2)
    g = s.rates_body_rad_s
    t_us = int(s.time_s * 1e6)
    if msgid == mav.MAVLINK_MSG_ID_HIGHRES_IMU:
        return mav.MAVLink_highres_imu_message(
            t_us, *(float(v) for v in f), *(float(v) for v in g), 0.0, 0.0, 0.0, 0.0, 0.0,
            0.0, 0.0, HIGHRES_IMU_ACCEL_GYRO_FIELDS, 0)
    acc_mg = [int16(v * 1000.0 / GRAVITY_M_S2) for v in f]
    gyro_mrad = [int16(v * 1000.0) for v in g]
    if msgid == mav.MAVLINK_MSG_ID_SCALED_IMU:
        return mav.MAVLink_scaled_imu_message(int(s.time_s * 1000) & 0xFFFFFFFF, *acc_mg,
                                              *gyro_mrad, 0, 0, 0, 0)
    return mav.MAVLink_raw_imu_message(t_us, *acc_mg, *gyro_mrad, 0, 0, 0, 0, 0)


def int16(v: float) -> int:
    """C's float → int16_t: truncation towards zero (saturated here instead of wrapping)."""
    return max(-32768, min(32767, int(v)))


def item_name(command: int) -> str:
    return _ITEM_NAMES.get(command, f"Cmd{command}")


def home_item() -> MissionItem:
    return MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT, x=HOME_LAT_E7, y=HOME_LON_E7,
                       z=HOME_ALT_MM / 1000.0, frame=mav.MAV_FRAME_GLOBAL)
