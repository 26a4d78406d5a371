"""The same mission uploads against the mocked autopilot and against ArduCopter SITL, compared
item by item as a GCS downloads them back: a mock that stores differently from ArduPilot
(as it did when it returned what it was sent) fails here, not in flight.

Also: the example plans in ``configs/missions/`` are read (``payload_app.mission_plans``),
uploaded, downloaded back, and the app's mapping reads the same payload actions from the
download as from the file. The mock half always runs; the SITL half needs
``ARDUPILOT_SITL_BIN`` (it skips with the reason otherwise).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.commands import (
    CMD_ARM_MODE,
    CMD_ARM_PERCH,
    CMD_ARM_SET_CONFIGURATION,
    CMD_ARM_SET_TIP_POSITION,
)
from payload_app.mission_plans import (
    MissionItem,
    check_plan,
    load_plan,
    payload_actions,
    same_actions,
)
from payload_app.sim.mock_autopilot import MockAutopilot
from sitl_tests import ardupilot as ap
from testsupport.peer import Peer

REPO = Path(__file__).resolve().parents[1]
PLANS = sorted((REPO / "configs" / "missions").glob("perch.*"))
LAT, LON = round(ap.HOME[0] * 1e7), round(ap.HOME[1] * 1e7)
REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
NAN = math.nan


def _item(cmd: int, p1: float = 0, p2: float = 0, p3: float = 0, p4: float = 0, *,
          x: int = 0, y: int = 0, z: float = 0.0, frame: int = mav.MAV_FRAME_MISSION
          ) -> MissionItem:
    return MissionItem(cmd, p1, p2, p3, p4, x=x, y=y, z=z, frame=frame)


def _wp(cmd: int, p1: float = 0, p2: float = 0, p3: float = 0, p4: float = 0,
        z: float = 10.0) -> MissionItem:
    return _item(cmd, p1, p2, p3, p4, x=LAT, y=LON, z=z, frame=REL)


HOME_ITEM = _item(mav.MAV_CMD_NAV_WAYPOINT, frame=mav.MAV_FRAME_GLOBAL)

#: Every field width a payload mission runs into, with values that do not survive.
WIDTHS = [
    HOME_ITEM,
    _wp(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, z=10.37),
    _wp(mav.MAV_CMD_NAV_WAYPOINT, 3.7, 2, 3, NAN),
    _item(mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, CMD_ARM_SET_CONFIGURATION, 25.123, -7.5, 1.5,
          x=5, y=6, z=7.0),
    _item(mav.MAV_CMD_DO_GRIPPER, 1, 1, 5, 6),
    _item(mav.MAV_CMD_DO_SET_SERVO, 9, 1500.7, 3, 4),
    _item(mav.MAV_CMD_NAV_SCRIPT_TIME, CMD_ARM_PERCH, 300, 0.3, 30.07, x=70000, y=-5, z=5.0),
    _item(mav.MAV_CMD_NAV_SCRIPT_TIME, -1, 2049, 65520, 1e-6, x=1, y=2),
    _item(mav.MAV_CMD_NAV_SCRIPT_TIME, 36, 20, 2049, 2051, x=-40000),
    _item(mav.MAV_CMD_NAV_SCRIPT_TIME, 34, 255.9, 0.1, 179.9),
    _wp(mav.MAV_CMD_NAV_LOITER_TIME, 12.6, 1, -1, 1),
    _item(mav.MAV_CMD_DO_SET_RELAY, 0, 1, 2, 3),
    _item(mav.MAV_CMD_DO_CHANGE_SPEED, 1, 0.2, -1, 7),  # the perching plan's final leg
    _wp(mav.MAV_CMD_NAV_LAND, 2, 3, 4, 0, z=0.0),
]

#: Uploads ArduPilot refuses, each with its MISSION_ACK result.
REFUSED = [
    # our ids are MAV_CMD_USER_1 and _5: not mission items ArduPilot stores
    [HOME_ITEM, _wp(mav.MAV_CMD_NAV_WAYPOINT), _item(CMD_ARM_SET_CONFIGURATION, 30)],
    [HOME_ITEM, _item(CMD_ARM_MODE, 2)],
    [HOME_ITEM, _item(mav.MAV_CMD_NAV_SCRIPT_TIME, 36, NAN, 0.3)],
    [HOME_ITEM, _item(mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, CMD_ARM_SET_CONFIGURATION, math.inf)],
    [HOME_ITEM, _item(mav.MAV_CMD_DO_GRIPPER, NAN, 1)],
    [HOME_ITEM, _item(mav.MAV_CMD_NAV_WAYPOINT, x=LAT, y=LON, z=10.0,
                      frame=mav.MAV_FRAME_LOCAL_NED)],
    [HOME_ITEM, _item(mav.MAV_CMD_NAV_WAYPOINT, x=LAT, y=LON, z=90000.0, frame=REL)],
]


class AutopilotSide:
    """An autopilot seen from a GCS: the mocked one or SITL."""

    def __init__(self, name: str, gcs: Peer) -> None:
        self.name = name
        self.gcs = gcs
        self.log: list[object] = []  # everything recorded, in order, for the comparison

    def run_script(self) -> list[object]:
        g = self.gcs
        out: list[object] = []
        for plan in PLANS:
            ack = ap.upload(g, load_plan(plan))
            got = ap.download(g)
            out.append((plan.name, ack, _fields(got), [it for it, _c in got]))
        out.append(("widths", ap.upload(g, WIDTHS), _fields(ap.download(g))))
        for i, items in enumerate(REFUSED):
            out.append((f"refused {i}", ap.upload(g, items)))
        # a refused upload leaves what ArduPilot had written so far (it truncates first)
        ap.upload(g, WIDTHS)
        partial = [HOME_ITEM, _wp(mav.MAV_CMD_NAV_WAYPOINT, 9), _item(CMD_ARM_SET_TIP_POSITION)]
        out.append(("partial", ap.upload(g, partial), _fields(ap.download(g))))
        # MISSION_SET_CURRENT while disarmed: where it points and the mission's state
        ap.upload(g, WIDTHS)
        g.conn.mav.command_long_send(*ap.AUTOPILOT, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                     mav.MAVLINK_MSG_ID_MISSION_CURRENT, 200_000, 0, 0, 0, 0, 0)
        for seq in (2, 3):  # a NAV item, then a DO item
            g.conn.mav.mission_set_current_send(*ap.AUTOPILOT, seq)
            g.pump(1.5)
            cur = g.wait(lambda m: m.get_type() == "MISSION_CURRENT", 3.0, "MISSION_CURRENT")
            out.append((f"set current {seq}", cur.seq, cur.total, cur.mission_state,
                        [c for _it, c in ap.download(g)]))
        return out


def _fields(items: list[tuple[MissionItem, int]]) -> list[tuple[object, ...]]:
    """What is compared of a download: every field, home (seq 0) only by command (its
    position is the autopilot's own: zero in SITL until GPS, a fixed one in the mock)."""
    out: list[tuple[object, ...]] = []
    for seq, (it, _current) in enumerate(items):
        if seq == 0:
            out.append((it.command,))
            continue
        params = tuple("nan" if math.isnan(v) else v for v in
                       (it.param1, it.param2, it.param3, it.param4))
        out.append((it.command, it.frame, *params, it.x, it.y, it.z, it.autocontinue))
    return out


@pytest.fixture(scope="module")
def mock_peer() -> Iterator[AutopilotSide]:
    with MockAutopilot(companion="udpin:127.0.0.1:0", gcs=("tcpin:127.0.0.1:0",)) as mock:
        from pymavlink import mavutil

        conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{mock.link_port('gcs')}",
                                          source_system=255, source_component=190,
                                          dialect="ardupilotmega")
        g = Peer(conn)
        g.wait(lambda m: m.get_type() == "HEARTBEAT", 5.0, "the mock's HEARTBEAT")
        yield AutopilotSide("mock", g)
        conn.close()


@pytest.fixture(scope="module")
def sitl_peer(tmp_path_factory: pytest.TempPathFactory) -> Iterator[AutopilotSide]:
    binary = ap.sitl_bin_or_skip()
    sitl = ap.start_sitl(binary, tmp_path_factory.mktemp("sitl-storage"))
    try:
        g = ap.connect_gcs(sitl)
        g.wait(lambda m: m.get_type() == "HEARTBEAT" and (m.get_srcSystem(),
               m.get_srcComponent()) == ap.AUTOPILOT, 60.0, "the autopilot's HEARTBEAT")
        yield AutopilotSide("sitl", g)
        g.conn.close()
    finally:
        sitl.stop()


@pytest.fixture(scope="module")
def mock_script(mock_peer: AutopilotSide) -> list[object]:
    return mock_peer.run_script()


@pytest.fixture(scope="module")
def sitl_script(sitl_peer: AutopilotSide) -> list[object]:
    return sitl_peer.run_script()


@pytest.mark.parametrize("plan", PLANS, ids=lambda p: p.name)
def test_the_example_plans_are_readable_and_survive_ardupilot_storage(plan: Path) -> None:
    items = load_plan(plan)
    assert check_plan(items) == []
    actions = payload_actions(items, theta_max_deg=90.0)
    # the perch start in the deploy hover, the perch item at the bar, the stow at the landing
    assert [(a.seq, a.command) for a in actions] == [
        (5, CMD_ARM_PERCH), (7, CMD_ARM_PERCH), (10, CMD_ARM_MODE)]


def test_the_example_plans_are_what_the_planner_writes(tmp_path: Path) -> None:
    """The README's `continuum-payload plan` line gives these files byte for byte (they held
    an older at-the-point perch until they were written by the planner)."""
    from payload_app.cli import main

    assert main(["plan", "--bar-lat", "-35.363171", "--bar-lon", "149.16523", "--bar-alt-m",
                 "4.7", "--heading-deg", "0", "--home-alt-amsl-m", "584", "--out",
                 str(tmp_path / "perch")]) == 0
    for plan in PLANS:
        assert (tmp_path / plan.name).read_text() == plan.read_text(), plan.name


def test_both_example_plans_hold_the_same_mission() -> None:
    a, b = (load_plan(p) for p in PLANS)
    assert [(i.command, i.frame) for i in a[1:]] == [(i.command, i.frame) for i in b[1:]]
    assert same_actions(payload_actions(a, theta_max_deg=90.0),
                        payload_actions(b, theta_max_deg=90.0))


@pytest.mark.parametrize("peer", ["mock", "sitl"])
@pytest.mark.parametrize("plan", PLANS, ids=lambda p: p.name)
def test_the_app_reads_the_same_actions_from_a_downloaded_plan(
        plan: Path, peer: str, request: pytest.FixtureRequest) -> None:
    script = request.getfixturevalue(f"{peer}_script")
    entry = next(e for e in script if isinstance(e, tuple) and e[0] == plan.name)
    assert entry[1] == mav.MAV_MISSION_ACCEPTED
    downloaded = entry[3]
    assert same_actions(payload_actions(load_plan(plan), theta_max_deg=90.0),
                        payload_actions(downloaded, theta_max_deg=90.0))


def test_the_mock_stores_missions_as_ardupilot_sitl_does(
        mock_script: list[object], sitl_script: list[object]) -> None:
    assert len(mock_script) == len(sitl_script)
    for m, s in zip(mock_script, sitl_script, strict=True):
        assert isinstance(m, tuple) and isinstance(s, tuple) and m[0] == s[0]
        if len(m) > 2 and isinstance(m[2], list) and m[2] and isinstance(m[2][0], tuple):
            m, s = m[:3], s[:3]
            assert m[1] == s[1], f"{m[0]}: MISSION_ACK mock {m[1]} vs SITL {s[1]}"
            assert len(m[2]) == len(s[2]), f"{m[0]}: item count"
            for seq, (a, b) in enumerate(zip(m[2], s[2], strict=True)):
                assert a == b, f"{m[0]} item {seq}: mock {a} vs SITL {b}"
        else:
            assert m == s, f"mock {m} vs SITL {s}"
