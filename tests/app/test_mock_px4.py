"""The mocked autopilot's PX4 personality stores and flies missions as PX4 SITL was seen to
(payload_app/sim/mock_px4.py; sitl_tests/test_px4_mock_comparison.py holds it against the real
PX4), over real UDP sockets."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.commands import CMD_ARM_SET_CONFIGURATION
from payload_app.mission_plans import MissionItem
from payload_app.sim.mock_px4 import (
    PX4_AUTO_LOITER,
    PX4_AUTO_MISSION,
    TEXT_ARMED,
    TEXT_DISARMED,
    TEXT_EXECUTING,
    TEXT_MISSION_FINISHED,
    MockPx4Autopilot,
)
from testsupport import missions
from testsupport.peer import Peer
from testsupport.wait import for_duration, wait_until

GCS = (255, 190)
COMP = (1, 191)
NAN = float("nan")
REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
#: (command, frame, p1..p4, x, y, z): the PX4 SITL test's mission
MISSION = [
    (mav.MAV_CMD_NAV_TAKEOFF, REL, 0, 0, 0, NAN, 473977423, 85455956, 5.0),
    (mav.MAV_CMD_DO_SET_ACTUATOR, 2, 0.3, 0.0, NAN, NAN, 0, 0, 0.0),
    (mav.MAV_CMD_NAV_WAYPOINT, REL, 0, 0, 0, NAN, 473978503, 85455956, 5.0),
    (mav.MAV_CMD_DO_GRIPPER, 2, 1, 1, 0, 0, 0, 0, 0.0),
    (mav.MAV_CMD_NAV_WAYPOINT, REL, 0, 0, 0, NAN, 473978503, 85457551, 5.0),
    (mav.MAV_CMD_DO_GRIPPER, 2, 1, 0, 0, 0, 0, 0, 0.0),
    (mav.MAV_CMD_NAV_LAND, REL, 0, 0, 0, NAN, 473978503, 85457551, 0.0),
]


@pytest.fixture
def ap() -> Iterator[MockPx4Autopilot]:
    with MockPx4Autopilot(gcs=("udpin:127.0.0.1:0",), nav_leg_s=1.2) as a:
        yield a


def _peer(url: str, ids: tuple[int, int], kind: int) -> Peer:
    p = Peer.open(url, *ids, dialect="ardupilotmega")
    p.mav.heartbeat_send(kind, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4)
    return p


def from_px4(m: Any) -> bool:
    return (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)


def gcs(ap: MockPx4Autopilot) -> Peer:
    return _peer(f"udpout:127.0.0.1:{ap.link_port('gcs')}", GCS, mav.MAV_TYPE_GCS)


def companion(ap: MockPx4Autopilot) -> Peer:
    return _peer(ap.companion_url, COMP, mav.MAV_TYPE_ONBOARD_CONTROLLER)


def upload(g: Peer, rows: list[tuple[Any, ...]]) -> int:
    return missions.upload(g, missions.from_rows(rows), timeout_s=10.0)


def download(c: Peer) -> list[MissionItem]:
    return [it for it, _current in missions.download(c)]


@pytest.mark.parametrize("command", [CMD_ARM_SET_CONFIGURATION, mav.MAV_CMD_NAV_SCRIPT_TIME,
                                     mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE,
                                     mav.MAV_CMD_DO_SET_SERVO])
def test_items_px4_refuses_are_refused_unsupported(ap: MockPx4Autopilot, command: int) -> None:
    assert upload(gcs(ap), [(command, 2, CMD_ARM_SET_CONFIGURATION, 12, 0.3, 30, 0, 0, 0.0)]) == \
        mav.MAV_MISSION_UNSUPPORTED


def test_a_mission_is_stored_without_a_home_item_and_comes_back_as_sent(
        ap: MockPx4Autopilot) -> None:
    c = companion(ap)
    first = c.next("MISSION_CURRENT", 3.0)
    assert first is not None and first.total == 0xFFFF  # none stored
    assert first.mission_state == mav.MISSION_STATE_NO_MISSION
    assert upload(gcs(ap), MISSION) == mav.MAV_MISSION_ACCEPTED
    items = download(c)
    assert [m.command for m in items] == [it[0] for it in MISSION]
    assert items[1].param1 == pytest.approx(0.3) and math.isnan(items[1].param3)
    assert (items[2].x, items[2].y) == (473978503, 85455956)
    mc = c.next("MISSION_CURRENT", 3.0, lambda m: m.total == len(MISSION))
    assert mc is not None and mc.mission_state == mav.MISSION_STATE_NOT_STARTED
    assert ap.statustexts == []  # PX4 says nothing of an upload (ArduPilot: "Flight plan …")


def test_a_flown_mission_runs_do_items_when_reached_and_resends_them_to_component_0(
        ap: MockPx4Autopilot) -> None:
    g, c = gcs(ap), companion(ap)
    assert upload(g, MISSION) == mav.MAV_MISSION_ACCEPTED
    hb = c.next("HEARTBEAT", 3.0, from_px4)
    assert hb.autopilot == mav.MAV_AUTOPILOT_PX4 and hb.custom_mode == PX4_AUTO_LOITER
    g.mav.command_long_send(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    g.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1 | 128, 4, 4, 0, 0, 0, 0)
    seen: list[Any] = []
    texts: list[str] = []  # the GCS link's, read as they come (its socket buffer is small)

    def gcs_texts() -> None:
        while (mg := g.conn.recv_match(blocking=False)) is not None:
            if mg.get_type() == "STATUSTEXT" and mg.get_srcComponent() == 1:
                texts.append(mg.text)

    def complete() -> bool:
        gcs_texts()
        m = c.conn.recv_match(blocking=True, timeout=0.2)
        if m is None or m.get_type() == "BAD_DATA":
            return False
        seen.append(m)
        return m.get_type() == "MISSION_CURRENT" and \
            m.mission_state == mav.MISSION_STATE_COMPLETE

    wait_until(complete, 30.0, "the mission to complete", poll_s=0.0)
    kinds = {m.get_type() for m in seen}
    assert "MISSION_CURRENT" in kinds
    currents = [m.seq for m in seen if m.get_type() == "MISSION_CURRENT"]
    assert set(currents) <= {0, 2, 4, 6}, currents  # a DO item is never current
    reached = [m.seq for m in seen if m.get_type() == "MISSION_ITEM_REACHED"]
    firsts = [s for i, s in enumerate(reached) if s not in reached[:i]]
    assert firsts == list(range(len(MISSION)))
    resent = [(m.command, m.param2, m.confirmation, (m.target_system, m.target_component))
              for m in seen if m.get_type() == "COMMAND_LONG"]
    actuator = [r for r in resent if r[0] == mav.MAV_CMD_DO_SET_ACTUATOR]
    assert [r[2] for r in actuator] == [0, 1, 2, 3] and {r[3] for r in actuator} == {(1, 0)}
    grab = [r[2] for r in resent if r[0] == mav.MAV_CMD_DO_GRIPPER and r[1] == 1]
    release = [r[2] for r in resent if r[0] == mav.MAV_CMD_DO_GRIPPER and r[1] == 0]
    assert grab == [0, 1, 2, 3] and release[:1] == [0]  # the release's retries outlast it
    beats = [m for m in seen if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1]
    assert any(b.custom_mode == PX4_AUTO_MISSION and b.base_mode & 128 for b in beats)
    # PX4's Onboard link carries no STATUSTEXT; the GCS link has PX4's texts (tab-ended)
    assert not [m.text for m in seen if m.get_type() == "STATUSTEXT"]
    for _ in for_duration(3.0):
        if TEXT_DISARMED in texts:
            break
        gcs_texts()
        time.sleep(0.05)
    assert TEXT_ARMED in texts and texts.index(TEXT_ARMED) < texts.index(TEXT_EXECUTING), texts
    assert TEXT_MISSION_FINISHED in texts and texts[-1] == TEXT_DISARMED, texts
    hb = c.next("HEARTBEAT", 3.0, from_px4)
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == PX4_AUTO_MISSION


def test_an_ack_stops_the_resends(ap: MockPx4Autopilot) -> None:
    g, c = gcs(ap), companion(ap)
    assert upload(g, [MISSION[0], MISSION[3], MISSION[2]]) == mav.MAV_MISSION_ACCEPTED
    g.mav.command_long_send(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    g.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1 | 128, 4, 4, 0, 0, 0, 0)
    first = c.next("COMMAND_LONG", 10.0, lambda m: m.command == mav.MAV_CMD_DO_GRIPPER)
    assert first is not None and first.confirmation == 0
    c.mav.command_ack_send(mav.MAV_CMD_DO_GRIPPER, mav.MAV_RESULT_ACCEPTED, 0, 0, 1, 1)
    again = c.next("COMMAND_LONG", 2.0, lambda m: m.command == mav.MAV_CMD_DO_GRIPPER)
    assert again is None
