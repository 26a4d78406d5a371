"""Mission following on PX4: DO items are due when the mission reaches them.

The MISSION_CURRENT sequence below is the one PX4 SITL (SIH) sent for this mission in
AUTO.MISSION (sitl_tests/test_px4_sitl.py): it steps onto the first DO item after a waypoint,
but jumps over DO items run in the same cycle as the next one.
"""

from __future__ import annotations

from payload_app.mission_follow import (
    CMD_ARM_PERCH,
    CMD_ARM_SET_CONFIGURATION,
    MissionEntry,
    MissionFollower,
)

TAKEOFF, WP, LAND, GRIPPER, ACTUATOR = 22, 16, 21, 211, 187
NOT_STARTED, ACTIVE, COMPLETE = 2, 3, 5
MISSION = [
    MissionEntry(0, TAKEOFF),
    MissionEntry(1, WP),
    MissionEntry(2, GRIPPER, 1.0, 1.0),  # grab
    MissionEntry(3, ACTUATOR, 0.5, 0.25, float("nan"), float("nan")),
    MissionEntry(4, WP),
    MissionEntry(5, GRIPPER, 1.0, 0.0),  # release
    MissionEntry(6, LAND),
]


def px4_follower() -> MissionFollower:
    f = MissionFollower(theta_max_deg=90.0, refresh_s=0.0, do_items_when_reached=True)
    f.on_mission_current(0, 7, NOT_STARTED, 0.0)
    f.set_mission(MISSION, 0.5)
    return f


def test_do_items_are_due_when_reached_not_when_the_waypoint_before_them_starts() -> None:
    f = px4_follower()
    assert f.on_mission_current(0, 7, ACTIVE, 1.0) == []  # takeoff
    assert f.on_mission_current(1, 7, ACTIVE, 12.0) == []  # flying to waypoint 1: not yet
    due = f.on_mission_current(2, 7, ACTIVE, 18.0)  # waypoint 1 reached: on the grab item
    assert [(c.seq, c.command) for c in due] == [(2, CMD_ARM_PERCH)]
    due = f.on_mission_current(4, 7, ACTIVE, 18.6)  # 3 ran in the same cycle: never current
    assert [(c.seq, c.command) for c in due] == [(3, CMD_ARM_SET_CONFIGURATION)]
    assert f.on_mission_current(4, 7, ACTIVE, 19.6) == []
    due = f.on_mission_current(6, 7, ACTIVE, 26.0)  # 4 → 6: the release at 5 is due now
    assert [(c.seq, c.params[0]) for c in due] == [(5, 2.0)]
    assert f.on_mission_current(6, 7, COMPLETE, 40.0) == []


def test_joining_a_running_px4_mission_does_not_run_the_current_item() -> None:
    f = MissionFollower(theta_max_deg=90.0, refresh_s=0.0, do_items_when_reached=True)
    f.on_mission_current(2, 7, ACTIVE, 0.0)
    f.set_mission(MISSION, 0.5)
    assert f.on_mission_current(2, 7, ACTIVE, 1.0) == []
    assert [c.seq for c in f.on_mission_current(4, 7, ACTIVE, 2.0)] == [3]


def test_a_px4_mission_started_again_runs_its_items_again() -> None:
    f = px4_follower()
    fired = [c.seq for s in (0, 1, 2, 4, 6) for c in f.on_mission_current(s, 7, ACTIVE, s)]
    assert fired == [2, 3, 5]
    f.on_mission_current(0, 7, NOT_STARTED, 50.0)
    fired = [c.seq for s in (0, 1, 2, 4, 6) for c in f.on_mission_current(s, 7, ACTIVE, 60 + s)]
    assert fired == [2, 3, 5]
