"""What ArduPilot keeps of an uploaded mission item: its storage widths, field by field.

ArduPilot (AP_Mission) does not keep a MISSION_ITEM_INT as it came: each item is packed into
15 bytes with a per-command layout, and a download rebuilds the message from that. A mocked
autopilot that returned what it was sent hid the one fact that matters to a payload: which of
its fields survive. :func:`store` gives, for one uploaded item, either the item a download
returns or the MISSION_ACK result ArduPilot rejects it with. Written from the field widths (the
Mission_Command content structures and the MISSION_ITEM_INT ↔ command conversions of
ArduCopter 4.7) and checked against a real ArduCopter SITL by
``sitl_tests/test_mission_storage_sitl.py``; only the commands a payload mission uses are
modelled, every other one is refused as UNSUPPORTED (as ArduPilot refuses the ones it does not
know, e.g. MAV_CMD_USER_1..5).

Conversions, as ArduPilot's C++ does them on the SITL (x86-64) build:

- float → uint8/uint16/int16: truncated toward zero through int32, then the low bits kept
  (31012 → uint8 36; 300 → uint8 44; -1 → uint8 255; NaN or beyond int32 → 0);
- float16 (arg1/arg2 of NAV_SCRIPT_TIME): 11 significant bits, halfway cases away from zero,
  above 65519 → infinity (:func:`to_float16`);
- locations: lat/lon int32 as sent, altitude in whole centimetres (float32 arithmetic,
  truncated), frame reduced to GLOBAL / GLOBAL_RELATIVE_ALT / GLOBAL_TERRAIN_ALT.
"""

from __future__ import annotations

import math
import struct
from dataclasses import replace

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from payload_app.mission_item import MissionItem

__all__ = ["store", "to_float16", "truncate_int"]

#: ArduPilot's LOCATION_ALT_MAX_M: |z| at or above this is refused (INVALID_PARAM7).
LOCATION_ALT_MAX_M = 83000.0

#: Commands that keep a location (lat, lon, alt) in their packed form.
_LOCATION_COMMANDS = frozenset({
    mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_LOITER_UNLIM, mav.MAV_CMD_NAV_LOITER_TURNS,
    mav.MAV_CMD_NAV_LOITER_TIME, mav.MAV_CMD_NAV_LAND, mav.MAV_CMD_NAV_TAKEOFF,
    mav.MAV_CMD_NAV_SPLINE_WAYPOINT,
})

#: Commands whose param4 may be NaN on upload (every other NaN or inf param is refused).
_NAN_PARAM4_OK = frozenset({mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_LAND,
                            mav.MAV_CMD_NAV_TAKEOFF})

_ABSOLUTE_FRAMES = frozenset({mav.MAV_FRAME_MISSION, mav.MAV_FRAME_GLOBAL,
                              mav.MAV_FRAME_GLOBAL_INT})
_RELATIVE_FRAMES = frozenset({mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                              mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
_TERRAIN_FRAMES = frozenset({mav.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                             mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})


def truncate_int(value: float, bits: int, *, signed: bool = False) -> int:
    """A C float → (u)int``bits`` assignment on x86-64: toward zero through int32, low bits."""
    if not math.isfinite(value) or not -2.0**31 <= value < 2.0**31:
        as_int32 = -(2**31)
    else:
        as_int32 = int(value)
    low = as_int32 & ((1 << bits) - 1)
    if signed and low >= 1 << (bits - 1):
        low -= 1 << bits
    return low


def _f32(value: float) -> float:
    return float(np.float32(value))


def to_float16(value: float) -> float:
    """The value ArduPilot's 16-bit float field gives back (stored, then read).

    ArduPilot's converter is not numpy's: it first drops the float32 bits below half a float16
    step, then rounds halfway cases away from zero (numpy rounds them to even); anything from
    65520 up saturates to infinity; NaN stays NaN. Emulated on the float32 bit pattern: clear
    the 12 low mantissa bits, rescale the exponent (float32 arithmetic, so values in float16's
    subnormal range are rounded there as the FPU does), add half a step, keep the top bits.
    """
    bits = struct.unpack("<I", struct.pack("<f", value))[0]
    sign, magnitude = bits & 0x8000_0000, bits & 0x7FFF_FFFF
    if magnitude >= 0x7F80_0000:  # inf or NaN
        half = 0x7FFF if magnitude > 0x7F80_0000 else 0x7C00
    else:
        kept = struct.unpack("<f", struct.pack("<I", magnitude & 0xFFFF_F000))[0]
        rescaled = float(np.float32(kept * 2.0**-112))  # exponent bias 127 → 15
        r_bits = struct.unpack("<I", struct.pack("<f", rescaled))[0] + 0x1000
        half = min(r_bits, 0x0F80_0000) >> 13  # 31 << 23: infinity
    half |= sign >> 16
    return float(np.frombuffer(struct.pack("<H", half), dtype="<f2")[0])


def _item(command: int, **fields: float) -> MissionItem:
    """A downloaded item that keeps no location: frame GLOBAL (0), x = y = z = 0 unless set."""
    return MissionItem(command, frame=mav.MAV_FRAME_GLOBAL, **fields)  # type: ignore[arg-type]


def _check_params(cmd: int, p: tuple[float, float, float, float]) -> int | None:
    for i, v in enumerate(p):
        nan_ok = i == 3 and cmd in _NAN_PARAM4_OK
        if math.isinf(v) or (math.isnan(v) and not nan_ok):
            return int(mav.MAV_MISSION_INVALID_PARAM1) + i
    return None


def _u16(v: float) -> float:
    return float(truncate_int(v, 16))


def _u8(v: float) -> float:
    return float(truncate_int(v, 8))


def _i8(v: float) -> float:
    return float(truncate_int(v, 8, signed=True))


def _i16(v: float) -> float:
    return float(truncate_int(v, 16, signed=True))


def store(item: MissionItem) -> MissionItem | int:
    """What an ArduCopter download returns for ``item`` uploaded as MISSION_ITEM_INT, or the
    MAV_MISSION_RESULT it is refused with (an int).

    ``item.x``/``item.y`` are MISSION_ITEM_INT's (lat/lon · 1e7 for location commands).
    ArduCopter's packing only (ArduPlane packs NAV_WAYPOINT differently).
    """
    c = item.command
    p = (item.param1, item.param2, item.param3, item.param4)
    bad = _check_params(c, p)
    if bad is not None:
        return bad
    out: MissionItem
    if c == mav.MAV_CMD_NAV_WAYPOINT or c == mav.MAV_CMD_NAV_SPLINE_WAYPOINT \
            or c == mav.MAV_CMD_NAV_TAKEOFF:
        out = _item(c, param1=_u16(p[0]))  # delay s / min pitch: uint16; the rest is dropped
    elif c == mav.MAV_CMD_NAV_LOITER_TIME:
        out = _item(c, param1=_u16(p[0]), param3=-1.0 if p[2] < 0 else 1.0,
                     param4=1.0 if p[3] > 0 else 0.0)
    elif c == mav.MAV_CMD_NAV_LOITER_UNLIM:
        r = _u16(abs(p[2]))
        out = _item(c, param3=-r if p[2] < 0 else r)
    elif c == mav.MAV_CMD_NAV_LOITER_TURNS:
        turns, radius = _u16(p[0]) % 256, _u16(abs(p[2])) % 256
        out = _item(c, param1=turns, param3=-radius if p[2] < 0 else radius,
                     param4=1.0 if p[3] > 0 else 0.0)
    elif c == mav.MAV_CMD_NAV_LAND:
        out = _item(c, param1=_u16(p[0]), param4=-1.0 if p[3] < 0 else 1.0)
    elif c == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        out = _item(c)
    elif c == mav.MAV_CMD_NAV_DELAY:
        # seconds as a float, then the time of day as three int8
        out = _item(c, param1=_f32(p[0]), param2=_i8(p[1]), param3=_i8(p[2]),
                     param4=_i8(p[3]))
    elif c == mav.MAV_CMD_CONDITION_DELAY:
        out = _item(c, param1=_f32(p[0]))
    elif c == mav.MAV_CMD_DO_CHANGE_SPEED:
        # speed type uint8, speed and throttle float (-1 = unchanged comes back -1, SITL)
        out = _item(c, param1=_u8(p[0]), param2=_f32(p[1]), param3=_f32(p[2]))
    elif c == mav.MAV_CMD_DO_JUMP:
        out = _item(c, param1=_u16(p[0]), param2=_i16(p[1]))
    elif c == mav.MAV_CMD_DO_SET_RELAY:
        out = _item(c, param1=_u8(p[0]), param2=_u8(p[1]))
    elif c == mav.MAV_CMD_DO_SET_SERVO:
        out = _item(c, param1=_u8(p[0]), param2=_u16(p[1]))
    elif c == mav.MAV_CMD_DO_GRIPPER:
        out = _item(c, param1=_u8(p[0]), param2=_u8(p[1]))
    elif c == mav.MAV_CMD_DO_WINCH:
        out = _item(c, param1=_u8(p[0]), param2=_u8(p[1]), param3=_f32(p[2]),
                     param4=_f32(p[3]))
    elif c == mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE:
        out = _item(c, param1=_u16(p[0]), param2=_f32(p[1]), param3=_f32(p[2]),
                     param4=_f32(p[3]))
    elif c == mav.MAV_CMD_NAV_SCRIPT_TIME:
        out = _item(c, param1=_u8(p[0]), param2=_u8(p[1]),
                     param3=to_float16(p[2]), param4=to_float16(p[3]),
                     x=truncate_int(item.x, 16, signed=True),
                     y=truncate_int(item.y, 16, signed=True))
    else:
        return int(mav.MAV_MISSION_UNSUPPORTED)
    if c not in _LOCATION_COMMANDS:
        return out
    return _with_location(out, item)


def _with_location(out: MissionItem, item: MissionItem) -> MissionItem | int:
    if abs(item.x) > 90 * 10**7:
        return int(mav.MAV_MISSION_INVALID_PARAM5_X)
    if abs(item.y) > 180 * 10**7:
        return int(mav.MAV_MISSION_INVALID_PARAM6_Y)
    if math.isnan(item.z) or abs(item.z) >= LOCATION_ALT_MAX_M:
        return int(mav.MAV_MISSION_INVALID_PARAM7)
    if item.frame in _ABSOLUTE_FRAMES:
        frame = mav.MAV_FRAME_GLOBAL
    elif item.frame in _RELATIVE_FRAMES:
        frame = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT
    elif item.frame in _TERRAIN_FRAMES:
        frame = mav.MAV_FRAME_GLOBAL_TERRAIN_ALT
    else:
        return int(mav.MAV_MISSION_UNSUPPORTED_FRAME)
    alt_cm = truncate_int(float(np.float32(item.z) * np.float32(100.0)), 24, signed=True)
    z = float(np.float32(alt_cm) * np.float32(0.01))
    return replace(out, x=int(item.x), y=int(item.y), z=z, frame=frame)
