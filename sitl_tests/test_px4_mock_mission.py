"""End to end, always run: the app follows a PX4 mission flown by the mocked autopilot's PX4
personality (payload_app/sim/mock_px4.py), with the same mission and the same checks as the real
PX4 SITL flight in test_px4_sitl.py (which needs PX4_SITL_RUN_SIH)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from payload_app.perch import PerchState
from payload_app.sim.mock_px4 import MockPx4Autopilot
from testsupport.harness import NAV_LEG_S, App, running_app
from testsupport.missions import from_rows, upload

NAN = float("nan")
REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
PX4 = (1, 1)
#: (command, frame, p1..p4, x, y, z) as test_px4_sitl.px4_payload_mission builds it
MISSION = [
    (mav.MAV_CMD_NAV_TAKEOFF, REL, 0, 0, 0, NAN, 473977423, 85455956, 5.0),  # 0
    (mav.MAV_CMD_DO_SET_ACTUATOR, 2, 0.3, 0.0, NAN, NAN, 0, 0, 0.0),  # 1: θ = 0.3 θ_max
    (mav.MAV_CMD_NAV_WAYPOINT, REL, 0, 0, 0, NAN, 473978503, 85455956, 5.0),  # 2
    (mav.MAV_CMD_DO_GRIPPER, 2, 1, 1, 0, 0, 0, 0, 0.0),  # 3: grab = perch start
    (mav.MAV_CMD_NAV_WAYPOINT, REL, 4, 0, 0, NAN, 473978503, 85457551, 5.0),  # 4: hold 4 s
    (mav.MAV_CMD_DO_GRIPPER, 2, 1, 0, 0, 0, 0, 0, 0.0),  # 5: release
    (mav.MAV_CMD_NAV_LAND, REL, 0, 0, 0, NAN, 473978503, 85457551, 0.0),  # 6
]


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[App]:
    ap = MockPx4Autopilot(companion="tcpin:127.0.0.1:0", gcs=("udpin:127.0.0.1:0",),
                          nav_leg_s=NAV_LEG_S)
    ap.start()
    try:
        with running_app(tmp_path_factory.mktemp("px4mock"), autopilot=ap) as a:
            yield a
    finally:
        ap.stop()


def _from_px4(m: Any) -> bool:
    return (m.get_srcSystem(), m.get_srcComponent()) == PX4


def test_a_px4_mission_flown_by_the_mock_makes_the_arm_act_as_on_px4(app: App) -> None:
    g = app.gcs
    first = g.mark()
    assert upload(g, from_rows(MISSION), target=PX4, timeout_s=10.0) == \
        mav.MAV_MISSION_ACCEPTED
    g.wait_text(f"Mission: {len(MISSION)} items downloaded", 15.0, since=first)
    g.conn.mav.command_long_send(*PX4, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    g.conn.mav.command_long_send(*PX4, mav.MAV_CMD_DO_SET_MODE, 0, 1 | 128, 4, 4, 0, 0, 0, 0)
    actuator = g.wait_text("Mission item 1: set configuration", 20.0, since=first)
    i_act = g.seen.index(actuator)
    g.wait_value("ARM_THETA", lambda v: abs(v - 27.0) < 3.0, 10.0)
    grab = g.wait_text("Mission item 3: perch", 20.0, since=i_act)
    i_grab = g.seen.index(grab)
    g.wait_value("ARM_STATE", lambda v: v != PerchState.IDLE, 10.0)
    release = g.wait_text("Mission item 5: perch", 20.0, since=i_grab)
    i_rel = g.seen.index(release)
    g.wait(lambda m: m.get_type() == "STATUSTEXT" and _from_px4(m)
           and "landed" in m.text.lower(), 20.0, "PX4: mission finished, landed")
    g.pump(1.5)  # one more MISSION_CURRENT after the release
    # each item ran when the mock reached it, as on PX4: the next MISSION_CURRENT (the GCS link
    # streams it too) is on that item or beyond
    for i_text, item_seq in ((i_act, 1), (i_grab, 3), (i_rel, 5)):
        after = next(m for m in g.seen[i_text:] if m.get_type() == "MISSION_CURRENT"
                     and _from_px4(m))
        assert after.seq >= item_seq, f"item {item_seq} ran while the mock was on {after.seq}"
    texts = [m.text for m in g.seen[first:] if m.get_type() == "STATUSTEXT" and g.from_app(m)]
    for n in (1, 3, 5):
        assert sum(t.startswith(f"Mission item {n}:") for t in texts) == 1, texts
    assert not any("Failsafe" in t for t in texts), texts
    assert app.proc.poll() is None
