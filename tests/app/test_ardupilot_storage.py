"""ArduPilot's mission storage as the mock applies it (the values come from ArduCopter SITL
downloads; sitl_tests/test_mission_storage_sitl.py checks the whole table against SITL)."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.commands import CMD_ARM_MODE, CMD_ARM_PERCH, CMD_ARM_SET_CONFIGURATION
from payload_app.ardupilot_storage import store, to_float16, truncate_int
from payload_app.mission_plans import (
    MissionItem,
    PlanError,
    check_plan,
    parse_qgc_plan,
    parse_waypoints,
)


@pytest.mark.parametrize(("value", "stored"), [
    (0.3, 0.300048828125), (30.07, 30.0625), (65519, 65504.0), (65520, math.inf),
    (1e-6, 1.0132789611816406e-06), (2049, 2050.0), (-2049, -2050.0), (180, 180.0)])
def test_float16_as_ardupilot_keeps_it(value: float, stored: float) -> None:
    assert to_float16(value) == stored


@pytest.mark.parametrize(("value", "bits", "out"), [
    (CMD_ARM_PERCH, 8, 36), (CMD_ARM_SET_CONFIGURATION, 8, 34), (300, 8, 44), (-1, 8, 255),
    (3.7, 16, 3), (math.nan, 8, 0), (1e12, 16, 0)])
def test_float_to_unsigned_truncates_then_keeps_the_low_bits(value: float, bits: int,
                                                             out: int) -> None:
    assert truncate_int(value, bits) == out


def test_nav_script_time_keeps_uint8_command_and_timeout_float16_args_int16_xy() -> None:
    got = store(MissionItem(mav.MAV_CMD_NAV_SCRIPT_TIME, CMD_ARM_PERCH, 300, 0.3, 30.07,
                            x=70000, y=-5, z=5.0))
    assert got == MissionItem(mav.MAV_CMD_NAV_SCRIPT_TIME, 36, 44, 0.300048828125, 30.0625,
                              x=4464, y=-5, z=0.0, frame=mav.MAV_FRAME_GLOBAL)


def test_send_script_message_keeps_our_command_ids() -> None:
    got = store(MissionItem(mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, CMD_ARM_MODE, 2, 0.25, -1))
    assert not isinstance(got, int)
    assert (got.param1, got.param2, got.param3) == (CMD_ARM_MODE, 2, 0.25)


@pytest.mark.parametrize(("item", "result"), [
    (MissionItem(CMD_ARM_SET_CONFIGURATION, 30), mav.MAV_MISSION_UNSUPPORTED),
    (MissionItem(mav.MAV_CMD_NAV_SCRIPT_TIME, 36, math.nan), mav.MAV_MISSION_INVALID_PARAM2),
    (MissionItem(mav.MAV_CMD_DO_GRIPPER, 1, math.inf), mav.MAV_MISSION_INVALID_PARAM2),
    (MissionItem(mav.MAV_CMD_NAV_WAYPOINT, z=90000.0), mav.MAV_MISSION_INVALID_PARAM7),
    (MissionItem(mav.MAV_CMD_NAV_WAYPOINT, frame=mav.MAV_FRAME_LOCAL_NED),
     mav.MAV_MISSION_UNSUPPORTED_FRAME)])
def test_refused_items(item: MissionItem, result: int) -> None:
    assert store(item) == result


def test_a_waypoint_keeps_only_its_whole_second_delay_and_nan_yaw_is_accepted() -> None:
    got = store(MissionItem(mav.MAV_CMD_NAV_WAYPOINT, 3.7, 2, 3, math.nan, x=1, y=2, z=10.0))
    assert got == MissionItem(mav.MAV_CMD_NAV_WAYPOINT, 3, 0, 0, 0, x=1, y=2, z=10.0,
                              frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT)


def test_check_plan_names_what_would_not_survive() -> None:
    items = [MissionItem(mav.MAV_CMD_NAV_WAYPOINT),
             MissionItem(mav.MAV_CMD_NAV_SCRIPT_TIME, 36, 300, 0.3),
             MissionItem(mav.MAV_CMD_NAV_SCRIPT_TIME, 34, 10, 70000.0),
             MissionItem(CMD_ARM_PERCH, 1)]
    problems = check_plan(items)
    assert len(problems) == 4, problems
    assert "item 1" in problems[0] and "255" in problems[0]
    assert "item 2" in problems[2] and "item 3" in problems[3]


def test_plan_parsers_refuse_what_they_cannot_read() -> None:
    with pytest.raises(PlanError, match="fileType"):
        parse_qgc_plan('{"fileType": "Fence"}')
    with pytest.raises(PlanError, match="SimpleItem"):
        parse_qgc_plan('{"fileType": "Plan", "mission": {"items": [{"type": "ComplexItem"}]}}')
    with pytest.raises(PlanError, match="QGC WPL 110"):
        parse_waypoints("hello")
    with pytest.raises(PlanError, match="12 tab-separated"):
        parse_waypoints("QGC WPL 110\n0\t1\t0\t16")


def test_waypoints_lat_lon_become_int_e7_and_mission_frame_params_stay() -> None:
    text = ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t-35.363261\t149.16523\t584\t1\n"
            "1\t0\t2\t42702\t36\t20\t0.3\t30\t5\t6\t0\t1\n")
    home, perch = parse_waypoints(text)
    assert (home.x, home.y) == (-353632610, 1491652300)
    assert (perch.param1, perch.x, perch.y, perch.frame) == (36, 5, 6, mav.MAV_FRAME_MISSION)
