"""Mission following: mapping mission items to our commands and triggering them on time."""

from __future__ import annotations

import math

import pytest

from mavlink_bridge.commands import (
    CMD_ARM_CONTROL,
    CMD_ARM_MODE,
    CMD_ARM_PERCH,
    CMD_ARM_SET_CONFIGURATION,
    CMD_ARM_SET_TIP_POSITION,
    CMD_ARM_TARE,
)
from payload_app.mission_follow import (
    NAV_SCRIPT_TIME_ACTIONS,
    MissionEntry,
    MissionFollower,
    PayloadCommand,
    due_commands,
    nav_script_time_code,
    payload_command_for_item,
)

WP, TAKEOFF, SCRIPT_TIME, GRIPPER, SCRIPT_MSG, SET_SERVO, ACTUATOR = 16, 22, 42702, 211, 217, \
    183, 187
ACTIVE, NOT_STARTED = 3, 2


def item(seq: int, cmd: int, *p: float) -> MissionEntry:
    p4 = (*p, 0.0, 0.0, 0.0, 0.0)[:4]
    return MissionEntry(seq, cmd, *p4)


def cmd_for(it: MissionEntry) -> PayloadCommand | None:
    return payload_command_for_item(it, theta_max_deg=90.0, release_time_s=4.0)


def test_send_script_message_carries_one_of_our_commands_and_its_params() -> None:
    c = cmd_for(item(3, SCRIPT_MSG, CMD_ARM_SET_CONFIGURATION, 30.0, 90.0, 2.0))
    assert c is not None and c.command == CMD_ARM_SET_CONFIGURATION
    assert c.params[:3] == (30.0, 90.0, 2.0) and c.seq == 3


def test_send_script_message_for_someone_else_is_ignored() -> None:
    assert cmd_for(item(3, SCRIPT_MSG, 12345, 1.0)) is None


def test_nav_script_time_perches_and_releases_before_the_timeout_ends() -> None:
    c = cmd_for(item(2, SCRIPT_TIME, 36, 20.0, 0.4, 50.0))  # 36: ARM_PERCH's low byte
    assert c is not None and c.command == CMD_ARM_PERCH
    assert c.params[:3] == (1.0, 0.4, 50.0)
    assert c.hold_s == pytest.approx(16.0)


def test_nav_script_time_action_codes_are_the_low_bytes_of_our_command_ids() -> None:
    # ArduPilot stores NAV_SCRIPT_TIME's command as uint8: the code must be < 256, and a GCS
    # that still sends the full id (CMD_ARM_PERCH) gets the same action after ArduPilot's
    # storage
    assert NAV_SCRIPT_TIME_ACTIONS == {c & 0xFF: c for c in (CMD_ARM_SET_CONFIGURATION,
                                                             CMD_ARM_PERCH, CMD_ARM_TARE,
                                                             CMD_ARM_MODE)}
    assert all(code < 256 for code in NAV_SCRIPT_TIME_ACTIONS)
    assert nav_script_time_code(CMD_ARM_PERCH) == 36
    assert nav_script_time_code(CMD_ARM_SET_CONFIGURATION) == 34


def test_nav_script_time_set_configuration_tare_and_mode() -> None:
    c = cmd_for(item(2, SCRIPT_TIME, 34, 10.0, 30.0, 45.0))
    assert c is not None and c.command == CMD_ARM_SET_CONFIGURATION
    assert c.params[:2] == (30.0, 45.0) and math.isnan(c.params[2])
    c = cmd_for(item(2, SCRIPT_TIME, 37, 5.0))
    assert c is not None and c.command == CMD_ARM_TARE
    c = cmd_for(item(2, SCRIPT_TIME, 38, 5.0, 2.0))
    assert c is not None and c.command == CMD_ARM_MODE and c.params[0] == 2.0


def test_nav_script_time_keeps_accepting_full_width_command_ids() -> None:
    # an autopilot that stores the full width (e.g. MAVSDK's mission server) returns CMD_ARM_PERCH
    full, low = cmd_for(item(2, SCRIPT_TIME, CMD_ARM_PERCH, 20.0, 0.4)), cmd_for(
        item(2, SCRIPT_TIME, 36, 20.0, 0.4))
    assert full is not None and low is not None and full.same_action(low)
    assert cmd_for(item(2, SCRIPT_TIME, CMD_ARM_SET_CONFIGURATION, 5.0, 30.0, 0.0)).command == \
        CMD_ARM_SET_CONFIGURATION


@pytest.mark.parametrize("code", [0, 1, 35, 39, 255, CMD_ARM_SET_TIP_POSITION, CMD_ARM_CONTROL,
                                  36.5, math.nan])
def test_other_nav_script_time_codes_are_not_ours(code: float) -> None:
    # 35 (ARM_SET_TIP_POSITION) needs three coordinates: DO_SEND_SCRIPT_MESSAGE only
    assert cmd_for(item(2, SCRIPT_TIME, code, 10.0, 1.0, 1.0)) is None


def test_gripper_grab_and_release_map_to_perch_start_and_release() -> None:
    assert cmd_for(item(1, GRIPPER, 1, 1)).params[0] == 1.0
    assert cmd_for(item(1, GRIPPER, 1, 0)).params[0] == 2.0


def test_px4_set_actuator_scales_to_degrees_and_keeps_nan_unchanged() -> None:
    c = cmd_for(item(1, ACTUATOR, 0.5, math.nan))
    assert c is not None and c.command == CMD_ARM_SET_CONFIGURATION
    assert c.params[0] == pytest.approx(45.0) and math.isnan(c.params[1])


def test_other_items_are_not_for_the_payload() -> None:
    assert cmd_for(item(1, SET_SERVO, 9, 1500)) is None
    assert cmd_for(item(1, WP)) is None


MISSION = [
    item(0, WP),
    item(1, TAKEOFF, 0, 0, 0, 0),
    item(2, SCRIPT_MSG, CMD_ARM_TARE),
    item(3, SET_SERVO, 9, 1500),
    item(4, GRIPPER, 1, 1),
    item(5, WP),
    item(6, SCRIPT_TIME, 36, 10.0, 0.3),
    item(7, GRIPPER, 1, 0),
    item(8, WP),
]


def test_the_do_items_after_a_nav_item_are_due_when_it_starts_in_order() -> None:
    due = due_commands(MISSION, 1, theta_max_deg=90.0)
    assert [c.command for c in due] == [CMD_ARM_TARE, CMD_ARM_PERCH]
    assert [c.seq for c in due] == [2, 4]


def test_a_payload_nav_item_is_due_itself_then_its_do_items() -> None:
    due = due_commands(MISSION, 6, theta_max_deg=90.0)
    assert [c.seq for c in due] == [6, 7]


def follower() -> MissionFollower:
    f = MissionFollower(theta_max_deg=90.0, refresh_s=0.0)
    f.on_mission_current(0, len(MISSION), NOT_STARTED, 0.0)
    f.set_mission(MISSION, 0.5)
    return f


def test_nothing_is_due_before_the_mission_is_downloaded() -> None:
    f = MissionFollower(theta_max_deg=90.0)
    assert f.needs_download(0.0)
    assert f.on_mission_current(1, 9, ACTIVE, 0.0) == []


def test_items_fire_once_as_mission_current_moves() -> None:
    f = follower()
    assert [c.seq for c in f.on_mission_current(1, 9, ACTIVE, 1.0)] == [2, 4]
    assert f.on_mission_current(1, 9, ACTIVE, 1.1) == []
    assert f.on_mission_current(5, 9, ACTIVE, 5.0) == []
    assert [c.seq for c in f.on_mission_current(6, 9, ACTIVE, 8.0)] == [6, 7]


def test_do_items_fire_once_when_mission_current_also_steps_onto_them() -> None:
    f = follower()  # PX4 / MAVSDK mission_raw_server: every item becomes current in turn
    fired = [c.seq for seq in range(1, 9) for c in f.on_mission_current(seq, 9, ACTIVE, seq)]
    assert fired == [2, 4, 6, 7]


def test_a_mission_already_running_when_we_join_does_not_fire_the_current_item() -> None:
    f = MissionFollower(theta_max_deg=90.0)
    f.on_mission_current(1, 9, ACTIVE, 0.0)
    f.set_mission(MISSION, 0.5)
    assert f.on_mission_current(1, 9, ACTIVE, 1.0) == []
    assert [c.seq for c in f.on_mission_current(6, 9, ACTIVE, 5.0)] == [6, 7]


def test_an_autopilot_that_reports_only_changes_still_gets_its_first_item_run() -> None:
    # MAVSDK's mission server: no MISSION_CURRENT until the mission moves
    f = MissionFollower(theta_max_deg=90.0, refresh_s=0.0)
    f.set_mission(MISSION, 0.5)
    assert [c.seq for c in f.on_mission_current(1, 9, ACTIVE, 10.0)] == [2, 4]
    assert [c.seq for c in f.on_mission_current(6, 9, ACTIVE, 14.0)] == [6, 7]
    # a stream that is merely slow to show up right after the download is a join
    g = MissionFollower(theta_max_deg=90.0, refresh_s=0.0)
    g.set_mission(MISSION, 0.5)
    assert g.on_mission_current(1, 9, ACTIVE, 1.2) == []


def test_a_refresh_of_the_same_mission_does_not_restart_the_quiet_time() -> None:
    # MAVSDK's mission server again, re-downloaded every 3 s: the first change came 0.3 s
    # after a refresh and was taken for "joined mid-item" (the flaky bare-MAVSDK e2e test)
    f = MissionFollower(theta_max_deg=90.0, refresh_s=3.0)
    f.set_mission(MISSION, 0.5)
    f.set_mission(list(MISSION), 3.5)
    f.set_mission(list(MISSION), 6.5)
    assert [c.seq for c in f.on_mission_current(1, 9, ACTIVE, 6.8)] == [2, 4]
    # a different mission is new: its quiet time starts again
    g = MissionFollower(theta_max_deg=90.0, refresh_s=3.0)
    g.set_mission(MISSION, 0.5)
    g.set_mission(MISSION[:5], 6.5)
    assert g.on_mission_current(1, 5, ACTIVE, 6.8) == []


def test_a_start_during_the_download_is_not_lost() -> None:
    f = MissionFollower(theta_max_deg=90.0)
    f.on_mission_current(0, 9, NOT_STARTED, 0.0)
    f.on_mission_current(1, 9, ACTIVE, 0.2)  # still downloading
    f.set_mission(MISSION, 0.5)
    assert [c.seq for c in f.on_mission_current(1, 9, ACTIVE, 0.6)] == [2, 4]


def test_a_changed_mission_count_asks_for_a_new_download_and_fires_its_items() -> None:
    f = follower()
    f.on_mission_current(1, 9, ACTIVE, 1.0)
    assert f.on_mission_current(1, 3, ACTIVE, 2.0) == []
    assert f.needs_download(2.0)
    new = [item(0, WP), item(1, WP), item(2, GRIPPER, 1, 1)]
    f.set_mission(new, 2.5)
    assert [c.seq for c in f.on_mission_current(1, 3, ACTIVE, 3.0)] == [2]


def test_the_mission_is_refreshed_periodically() -> None:
    f = MissionFollower(theta_max_deg=90.0, refresh_s=30.0)
    f.set_mission(MISSION, 0.0)
    assert not f.needs_download(29.0)
    assert f.needs_download(30.0)


def test_a_command_long_repeating_a_mission_action_is_a_duplicate() -> None:
    f = follower()
    (_tare, perch) = f.on_mission_current(1, 9, ACTIVE, 1.0)
    again = PayloadCommand(perch.command, perch.params, "COMMAND_LONG")
    assert f.is_duplicate(again, 1.5)
    assert not f.is_duplicate(again, 4.0)
