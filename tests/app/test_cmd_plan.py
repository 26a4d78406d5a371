"""`continuum-payload plan`: a perching mission for a bar, written as .plan and .waypoints in
the encoding the autopilot keeps; what it holds, and what it refuses."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.commands import CMD_ARM_MODE, CMD_ARM_PERCH
from payload_app.cli import main
from payload_app.mission_plans import load_plan, payload_actions, perching_mission

BAR = ("--bar-lat", "47.3977", "--bar-lon", "8.5456", "--bar-alt-m", "6")


def write(tmp_path: Path, autopilot: str, *extra: str) -> list[Path]:
    out = tmp_path / autopilot
    assert main(["plan", *BAR, "--heading-deg", "90", "--autopilot", autopilot,
                 "--out", str(out), *extra]) == 0
    return [out.with_name(out.name + ".plan"), out.with_name(out.name + ".waypoints")]


def distance_m(a: tuple[int, int], b: tuple[int, int]) -> tuple[float, float]:
    """(north, east) metres from a to b, both lat/lon · 1e7."""
    r = 6378137.0
    north = math.radians((b[0] - a[0]) * 1e-7) * r
    east = math.radians((b[1] - a[1]) * 1e-7) * r * math.cos(math.radians(a[0] * 1e-7))
    return north, east


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_both_files_hold_the_built_mission_and_check_plan_finds_nothing(
        tmp_path: Path, autopilot: str) -> None:
    built = perching_mission(bar_lat_deg=47.3977, bar_lon_deg=8.5456, bar_alt_m=6.0,
                             heading_deg=90.0, perch_time_s=20.0, threshold_n=0.3,
                             autopilot=autopilot)
    for path in write(tmp_path, autopilot):
        assert load_plan(path) == built
        assert main(["check-plan", str(path)]) == 0


def test_an_ardupilot_plan_perches_with_its_threshold_for_its_time_then_stows(
        tmp_path: Path) -> None:
    plan, _ = write(tmp_path, "ardupilot", "--perch-time-s", "30", "--threshold-n", "0.4",
                    "--approach-theta-deg", "35")
    items = load_plan(plan)
    start, perch, stow = payload_actions(items, theta_max_deg=90.0)
    # the perch starts in the hover at the approach point, before the final leg ...
    assert items[(start.seq or 0) - 2].command == mav.MAV_CMD_NAV_DELAY
    assert start.command == CMD_ARM_PERCH and start.params[:3] == (1.0, 0.4, 35.0)
    assert start.hold_s is None
    # ... and the perch item at the perch point holds it there for its time
    assert perch.command == CMD_ARM_PERCH and perch.params[:3] == (1.0, 0.4, 35.0)
    assert perch.hold_s == 30.0
    assert stow.command == CMD_ARM_MODE and stow.params[0] == 2.0
    assert items[(stow.seq or 0) - 1].command == mav.MAV_CMD_NAV_LAND


def test_an_ardupilot_plan_flies_the_final_leg_slowly_with_the_arm_deployed(
        tmp_path: Path) -> None:
    items = load_plan(write(tmp_path, "ardupilot", "--approach-speed-m-s", "0.15",
                            "--deploy-hover-s", "6")[0])
    kinds = [it.command for it in items[1:]]
    assert kinds == [mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_DELAY,
                     mav.MAV_CMD_DO_CHANGE_SPEED, mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE,
                     mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_SCRIPT_TIME,
                     mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_LAND,
                     mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE]
    delay, speed = items[3], items[4]
    assert delay.param1 == 6.0
    assert (speed.param1, speed.param2) == (1.0, 0.15)  # ground speed for the legs after it


def test_a_px4_plan_grabs_on_the_way_in_and_releases_before_it_leaves(tmp_path: Path) -> None:
    plan, _ = write(tmp_path, "px4", "--perch-time-s", "12.5")
    items = load_plan(plan)
    grab, release = payload_actions(items, theta_max_deg=90.0)
    assert (grab.params[0], release.params[0]) == (1.0, 2.0)
    hold, after = items[(release.seq or 0) - 1], items[(release.seq or 0) + 1]
    assert hold.param1 == 12.5 and (after.x, after.y) == (hold.x, hold.y) and after.param1 > 0


def test_the_vehicle_comes_in_along_the_heading_and_backs_off_the_same_way(
        tmp_path: Path) -> None:
    items = load_plan(write(tmp_path, "ardupilot", "--standoff-m", "8")[0])
    bar = (473_977_000, 85_456_000)
    approach, perch, back = (it for it in items if it.command == 16 and it.frame == 3)
    assert (perch.x, perch.y) == bar and perch.z == pytest.approx(6.3)
    assert distance_m(bar, (approach.x, approach.y)) == pytest.approx((0.0, -8.0), abs=0.02)
    assert (back.x, back.y, back.z) == (approach.x, approach.y, approach.z)  # not over the bar
    land = items[-2]
    assert land.command == 21 and (land.x, land.y) == (approach.x, approach.y)


def test_the_px4_plan_still_leaves_past_the_bar(tmp_path: Path) -> None:
    items = load_plan(write(tmp_path, "px4", "--standoff-m", "8")[0])
    depart = [it for it in items if it.command == 16][-1]
    assert distance_m((473_977_000, 85_456_000), (depart.x, depart.y)) == pytest.approx(
        (0.0, 8.0), abs=0.02)


@pytest.mark.parametrize("perch_time", ["300", "12.5"])
def test_an_ardupilot_perch_time_it_cannot_store_is_refused(
        tmp_path: Path, perch_time: str, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["plan", *BAR, "--heading-deg", "0", "--perch-time-s", perch_time,
                 "--out", str(tmp_path / "x")])
    assert code == 2
    assert "whole seconds 1..255" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("args", [("--perch-time-s", "0"), ("--perch-time-s", "nan"),
                                  ("--bar-lat", "91"), ("--standoff-m", "0.5")])
def test_values_no_mission_can_hold_are_refused_naming_the_value(
        tmp_path: Path, args: tuple[str, str], capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["plan", *BAR, "--heading-deg", "0", "--out", str(tmp_path / "x"), *args]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert any(word in err for word in ("perch time", "latitude", "standoff")), err


def test_a_px4_plan_faces_the_approach_heading_on_every_leg(tmp_path: Path) -> None:
    items = load_plan(write(tmp_path, "px4")[0])
    legs = [it for it in items[1:] if it.command in (16, 21, 22)]
    assert {it.param4 for it in legs} == {90.0}
    assert (legs[0].x, legs[0].y) == (items[0].x, items[0].y)  # take-off at the planned home
