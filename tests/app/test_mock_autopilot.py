"""The mocked autopilot behaves like ArduPilot towards a companion, over real UDP/TCP sockets."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.commands import CMD_ARM_PERCH, CMD_ARM_SET_CONFIGURATION
from payload_app.sim.mock_autopilot import MissionItem, MockAutopilot
from testsupport.missions import download, upload, with_home
from testsupport.peer import Peer
from testsupport.wait import wait_until

GCS = (255, 190)
COMP = (1, 191)


@pytest.fixture
def ap() -> Iterator[MockAutopilot]:
    with MockAutopilot(gcs=("udpin:127.0.0.1:0",), nav_leg_s=0.3) as a:
        yield a


def companion(ap: MockAutopilot) -> Peer:
    c = Peer.open(ap.companion_url, *COMP, dialect="ardupilotmega")
    c.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4)
    return c


def gcs(ap: MockAutopilot) -> Peer:
    g = Peer.open(f"udpout:127.0.0.1:{ap.link_port('gcs')}", *GCS, dialect="ardupilotmega")
    g.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4)
    return g


def heard(ap: MockAutopilot, ids: tuple[int, int]) -> None:
    wait_until(lambda: ap.heard(*ids), 2.0, f"the autopilot to hear {ids}")


def test_it_sends_an_ardupilot_quadrotor_heartbeat_at_1_hz(ap: MockAutopilot) -> None:
    c = companion(ap)
    # three heartbeats (a busy machine only delays them), and not faster than 1 Hz: the first
    # to the third span two periods (1.5 s allows the first one read up to 0.5 s late)
    beats, times = [], []
    def third_beat() -> bool:
        m = c.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
        if m is not None:
            beats.append(m)
            times.append(time.monotonic())
        return len(beats) >= 3

    wait_until(third_beat, 10.0, "three heartbeats", poll_s=0.0)
    assert len(beats) == 3, beats
    assert times[2] - times[0] >= 1.5, times
    assert beats[0].type == mav.MAV_TYPE_QUADROTOR
    assert beats[0].autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA


def test_no_attitude_is_streamed_until_requested(ap: MockAutopilot) -> None:
    c = companion(ap)
    assert c.next("ATTITUDE_QUATERNION", 0.5) is None


def test_set_message_interval_starts_the_attitude_stream_at_that_rate(ap: MockAutopilot) -> None:
    c = companion(ap)
    c.mav.command_long_send(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                            mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 20_000, 0, 0, 0, 0, 0)
    ack = c.next("COMMAND_ACK", 2.0)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    c.next("ATTITUDE_QUATERNION", 1.0)
    n = len(c.collect(1.0, "ATTITUDE_QUATERNION"))
    assert 40 <= n <= 60


def test_streamed_attitude_is_a_unit_quaternion_with_hover_wobble(ap: MockAutopilot) -> None:
    c = companion(ap)
    c.mav.command_long_send(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                            mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 20_000, 0, 0, 0, 0, 0)
    qs = c.collect(1.5, "ATTITUDE_QUATERNION")
    norms = [abs(q.q1**2 + q.q2**2 + q.q3**2 + q.q4**2 - 1.0) for q in qs]
    assert max(norms) < 1e-5
    xs = [q.q2 for q in qs]
    assert max(xs) - min(xs) > 1e-3  # it moves


def test_companion_heartbeats_are_forwarded_to_the_gcs(ap: MockAutopilot) -> None:
    g = gcs(ap)
    heard(ap, GCS)
    companion(ap)
    hb = g.next("HEARTBEAT", 2.0, lambda m: m.get_srcComponent() == 191)
    assert hb is not None and hb.type == mav.MAV_TYPE_ONBOARD_CONTROLLER


def test_broadcasts_reach_the_gcs_only_after_it_has_been_heard(ap: MockAutopilot) -> None:
    c = companion(ap)
    heard(ap, COMP)
    g = Peer.open(f"udpout:127.0.0.1:{ap.link_port('gcs')}", *GCS, dialect="ardupilotmega")
    c.mav.named_value_float_send(0, b"ARM_FMAG", 0.5)
    time.sleep(0.2)
    g.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4)
    heard(ap, GCS)
    assert g.next("NAMED_VALUE_FLOAT", 0.3) is None
    c.mav.named_value_float_send(0, b"ARM_FMAG", 0.7)
    nvf = g.next("NAMED_VALUE_FLOAT", 2.0)
    assert nvf is not None and nvf.value == pytest.approx(0.7)


def test_a_command_for_the_companion_is_forwarded_and_not_answered(ap: MockAutopilot) -> None:
    c = companion(ap)
    g = gcs(ap)
    heard(ap, COMP)
    heard(ap, GCS)
    g.mav.command_long_send(1, 191, CMD_ARM_SET_CONFIGURATION, 0, 30, 0, 2, 0, 0, 0, 0)
    cmd = c.next("COMMAND_LONG", 2.0)
    assert cmd is not None and cmd.command == CMD_ARM_SET_CONFIGURATION and cmd.param1 == 30
    assert g.next("COMMAND_ACK", 0.5) is None


def test_a_command_for_component_0_is_forwarded_and_acked_unsupported(ap: MockAutopilot) -> None:
    c = companion(ap)
    g = gcs(ap)
    heard(ap, COMP)
    heard(ap, GCS)
    g.mav.command_long_send(1, 0, CMD_ARM_SET_CONFIGURATION, 0, 30, 0, 2, 0, 0, 0, 0)
    assert c.next("COMMAND_LONG", 2.0) is not None
    ack = g.next("COMMAND_ACK", 2.0)
    assert ack.result == mav.MAV_RESULT_UNSUPPORTED and ack.get_srcComponent() == 1


def test_a_command_for_an_unheard_component_is_handled_by_the_autopilot(
    ap: MockAutopilot,
) -> None:
    g = gcs(ap)
    heard(ap, GCS)
    g.mav.command_long_send(1, 191, CMD_ARM_SET_CONFIGURATION, 0, 30, 0, 2, 0, 0, 0, 0)
    ack = g.next("COMMAND_ACK", 2.0)
    assert ack.result == mav.MAV_RESULT_UNSUPPORTED


def test_the_companions_ack_reaches_the_gcs(ap: MockAutopilot) -> None:
    c = companion(ap)
    g = gcs(ap)
    heard(ap, COMP)
    heard(ap, GCS)
    c.mav.command_ack_send(CMD_ARM_SET_CONFIGURATION, mav.MAV_RESULT_ACCEPTED, 100, 0, *GCS)
    ack = g.next("COMMAND_ACK", 2.0)
    assert ack.command == CMD_ARM_SET_CONFIGURATION and ack.get_srcComponent() == 191


def stored(c: Peer) -> list[MissionItem]:
    """The mission the companion downloads."""
    return [it for it, _current in download(c)]


def test_uploading_a_user_command_is_rejected_unsupported(ap: MockAutopilot) -> None:
    g = gcs(ap)
    ack = upload(g, with_home([MissionItem(command=mav.MAV_CMD_NAV_TAKEOFF, z=5),
                               MissionItem(command=CMD_ARM_PERCH, param1=1)]))
    assert ack == mav.MAV_MISSION_UNSUPPORTED
    # as ArduPilot: the items written before the refused one stay (checked against SITL in
    # sitl_tests/test_mission_storage_sitl.py)
    assert [i.command for i in ap.mission[1:]] == [mav.MAV_CMD_NAV_TAKEOFF]


def test_an_uploaded_mission_comes_back_as_ardupilot_stores_it(ap: MockAutopilot) -> None:
    g = gcs(ap)
    items = [MissionItem(command=mav.MAV_CMD_NAV_SCRIPT_TIME, param1=CMD_ARM_PERCH, param2=300,
                         param3=0.3, param4=30.07),
             MissionItem(command=mav.MAV_CMD_DO_GRIPPER, param1=1, param2=1, param3=5)]
    assert upload(g, with_home(items)) == mav.MAV_MISSION_ACCEPTED
    got = stored(companion(ap))
    assert (got[1].param1, got[1].param2) == (36.0, 44.0)  # uint8 command and timeout
    assert (got[1].param3, got[1].param4) == (0.300048828125, 30.0625)  # float16
    assert (got[2].param3, got[2].frame) == (0.0, mav.MAV_FRAME_GLOBAL)


def test_an_uploaded_mission_downloads_identically_to_the_companion(ap: MockAutopilot) -> None:
    g = gcs(ap)
    items = [MissionItem(command=mav.MAV_CMD_NAV_TAKEOFF, z=5),
             MissionItem(command=mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, param1=CMD_ARM_PERCH,
                         param2=1),
             MissionItem(command=mav.MAV_CMD_DO_GRIPPER, param1=1, param2=1)]
    assert upload(g, with_home(items)) == mav.MAV_MISSION_ACCEPTED
    got = stored(companion(ap))
    assert [m.command for m in got[1:]] == [i.command for i in items]
    assert got[2].param1 == CMD_ARM_PERCH and got[3].param2 == 1


def test_mission_execution_announces_items_and_shows_only_nav_items(ap: MockAutopilot) -> None:
    ap.load_mission([
        MissionItem(command=mav.MAV_CMD_NAV_TAKEOFF, z=5),
        MissionItem(command=mav.MAV_CMD_DO_GRIPPER, param2=1),
        MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT),
        MissionItem(command=mav.MAV_CMD_NAV_LAND),
    ])
    c = companion(ap)
    c.mav.command_long_send(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                            mav.MAVLINK_MSG_ID_MISSION_CURRENT, 50_000, 0, 0, 0, 0, 0)
    c.next("COMMAND_ACK", 1.0)
    c.mav.command_long_send(1, 1, mav.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)
    msgs = c.collect(1.6, ["MISSION_CURRENT", "STATUSTEXT", "MISSION_ITEM_REACHED"])
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert texts[:4] == ["Mission: 1 Takeoff", "Mission: 2 Gripper", "Mission: 3 WP",
                         "Mission: 4 Land"]
    seqs = {m.seq for m in msgs if m.get_type() == "MISSION_CURRENT"}
    assert 2 not in seqs and {1, 3, 4} <= seqs
    reached = [m.seq for m in msgs if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached[:3] == [1, 3, 4]


def test_the_do_items_after_a_nav_delay_run_as_the_delay_ends(ap: MockAutopilot) -> None:
    """ArduCopter SITL runs them then (the perching plan's speed change comes after its
    deploy hover because of it); after any other NAV item they run as it starts."""
    ap.load_mission([MissionItem(command=mav.MAV_CMD_NAV_DELAY, param1=1.0),
                     MissionItem(command=mav.MAV_CMD_DO_CHANGE_SPEED, param1=1, param2=0.2),
                     MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT)])
    ap.start_mission()
    wait_until(lambda: "Mission: 1 Delay" in ap.statustexts, 5.0, "the delay started")
    t0 = time.monotonic()
    wait_until(lambda: "Mission: 2 ChangeSpeed" in ap.statustexts, 5.0, "the DO item ran")
    assert time.monotonic() - t0 >= 0.9  # not before the 1 s delay is over (a lower bound)
    wait_until(lambda: "Mission: 3 WP" in ap.statustexts, 5.0, "the waypoint started")
    assert ap.statustexts[-3:] == ["Mission: 1 Delay", "Mission: 2 ChangeSpeed",
                                   "Mission: 3 WP"], ap.statustexts


def test_nav_script_time_holds_the_mission_for_its_timeout(ap: MockAutopilot) -> None:
    ap.load_mission([
        MissionItem(command=mav.MAV_CMD_NAV_SCRIPT_TIME, param1=CMD_ARM_PERCH, param2=1.0),
        MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT)])
    c = companion(ap)
    ap.start_mission()
    t0 = time.monotonic()
    reached = c.next("MISSION_ITEM_REACHED", 3.0, lambda m: m.seq == 1)
    assert reached is not None and time.monotonic() - t0 >= 0.9


def test_a_cut_link_carries_nothing_until_restored(ap: MockAutopilot) -> None:
    c = companion(ap)
    c.next("HEARTBEAT", 2.0)
    ap.cut_link("companion")
    assert c.next("HEARTBEAT", 1.3) is None
    ap.restore_link("companion")
    assert c.next("HEARTBEAT", 1.5) is not None


def test_paused_heartbeats_stop_only_the_autopilots_own(ap: MockAutopilot) -> None:
    c = companion(ap)
    ap.pause_heartbeats()
    c.collect(0.1)  # whatever was already on its way
    assert c.next("HEARTBEAT", 1.3, lambda m: m.get_srcComponent() == 1) is None
    ap.resume_heartbeats()
    assert c.next("HEARTBEAT", 1.0, lambda m: m.get_srcComponent() == 1) is not None


def test_garbage_bytes_do_not_stop_it(ap: MockAutopilot) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.sendto(b"\xfd\xff\x00\x00garbage" * 50, ("127.0.0.1", ap.companion_port))
    s.close()
    c = companion(ap)
    assert c.next("HEARTBEAT", 2.0) is not None


def test_a_tcp_companion_link_works_like_ardupilots_serial_ports() -> None:
    with MockAutopilot(companion="tcpin:127.0.0.1:0", gcs=()) as a:
        assert a.companion_url.startswith("tcp:127.0.0.1:")
        c = companion(a)
        c.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 0, 0, 0, 0, 0, 0)
        assert c.next("ATTITUDE_QUATERNION", 2.0) is not None


def test_paused_streams_stop_the_attitude_until_resumed(ap: MockAutopilot) -> None:
    c = companion(ap)
    c.mav.command_long_send(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                            mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 20_000, 0, 0, 0, 0, 0)
    assert c.next("ATTITUDE_QUATERNION", 1.0) is not None
    ap.pause_streams()
    c.collect(0.1)
    assert c.next("ATTITUDE_QUATERNION", 0.5) is None
    ap.resume_streams()
    assert c.next("ATTITUDE_QUATERNION", 1.0) is not None


NAN = float("nan")


@pytest.mark.parametrize(("command", "p1", "p2", "result"), [
    # as observed on ArduCopter SITL: (uint32_t)NaN is 0 there, i.e. HEARTBEAT, a known id
    (mav.MAV_CMD_SET_MESSAGE_INTERVAL, NAN, 100_000, mav.MAV_RESULT_ACCEPTED),
    (mav.MAV_CMD_SET_MESSAGE_INTERVAL, float("inf"), 100_000, mav.MAV_RESULT_ACCEPTED),
    (mav.MAV_CMD_SET_MESSAGE_INTERVAL, -1.0, 100_000, mav.MAV_RESULT_DENIED),
    (mav.MAV_CMD_SET_MESSAGE_INTERVAL, 1e10, 100_000, mav.MAV_RESULT_DENIED),
    (mav.MAV_CMD_SET_MESSAGE_INTERVAL, 99999.0, 100_000, mav.MAV_RESULT_DENIED),
    (mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, NAN, mav.MAV_RESULT_ACCEPTED),
    (mav.MAV_CMD_REQUEST_MESSAGE, NAN, 0, mav.MAV_RESULT_ACCEPTED),
    (mav.MAV_CMD_REQUEST_MESSAGE, -1.0, 0, mav.MAV_RESULT_FAILED),
    (mav.MAV_CMD_REQUEST_MESSAGE, 1e10, 0, mav.MAV_RESULT_FAILED),
    (mav.MAV_CMD_DO_SET_MODE, NAN, NAN, mav.MAV_RESULT_DENIED),
    (mav.MAV_CMD_DO_SET_MODE, 1, 1e10, mav.MAV_RESULT_FAILED),
    (mav.MAV_CMD_DO_SET_MODE, 1, 8, mav.MAV_RESULT_FAILED),
    (mav.MAV_CMD_COMPONENT_ARM_DISARM, NAN, 0, mav.MAV_RESULT_UNSUPPORTED),
])
@pytest.mark.parametrize("target_comp", [0, 1])
def test_a_hostile_command_gets_ardupilots_answer_and_the_autopilot_lives_on(
    ap: MockAutopilot, command: int, p1: float, p2: float, result: int, target_comp: int,
) -> None:
    g = gcs(ap)
    heard(ap, GCS)
    g.mav.command_long_send(1, target_comp, command, 0, p1, p2, 0, 0, 0, 0, 0)
    ack = g.next("COMMAND_ACK", 2.0)
    assert ack is not None and (ack.command, ack.result) == (command, result)
    assert ap._thread is not None and ap._thread.is_alive()
    g.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0,
                            mav.MAVLINK_MSG_ID_SYS_STATUS, 0, 0, 0, 0, 0, 0)
    ack = g.next("COMMAND_ACK", 2.0)
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED


def test_a_legacy_mission_item_with_a_nan_latitude_is_refused(ap: MockAutopilot) -> None:
    g = gcs(ap)
    heard(ap, GCS)
    g.mav.mission_count_send(1, 1, 2, mav.MAV_MISSION_TYPE_MISSION)
    req = g.next("MISSION_REQUEST_INT", 2.0)
    assert req is not None and req.seq == 0
    g.mav.mission_item_send(1, 1, 0, mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_NAV_WAYPOINT, 0, 1,
                            0, 0, 0, 0, NAN, 149.0, 10.0, mav.MAV_MISSION_TYPE_MISSION)
    ack = g.next("MISSION_ACK", 2.0)
    assert ack is not None and ack.type == mav.MAV_MISSION_INVALID_PARAM5_X
    assert ap._thread is not None and ap._thread.is_alive()


def _ours(sysid: int, compid: int) -> Any:
    """A sender on our own dialect (ARM_STATUS, COMMAND_CANCEL), bytes only."""
    from mavlink_bridge import dialect

    m = dialect.load()
    return m, m.MAVLink(None, srcSystem=sysid, srcComponent=compid)


@pytest.mark.parametrize("mock", ["ardupilot", "px4"])
def test_messages_its_dialect_lacks_are_dropped_as_ardupilot_does(mock: str) -> None:
    """As ArduCopter SITL (sitl_tests/test_ardupilot_routing_sitl.py): our ARM_STATUS does not
    reach the GCS and a GCS's COMMAND_CANCEL does not reach the companion, while a message of
    the common set goes through. The PX4 mock keeps forwarding them (not measured on PX4)."""
    from payload_app.sim.mock_px4 import MockPx4Autopilot

    cls = MockAutopilot if mock == "ardupilot" else MockPx4Autopilot
    with cls(gcs=("udpin:127.0.0.1:0",), nav_leg_s=0.3) as a:
        c, g = companion(a), gcs(a)
        heard(a, COMP)
        heard(a, GCS)
        m, enc = _ours(*COMP)
        c.conn.write(m.MAVLink_arm_status_message(1, [0.0, 0.0, 0.0], 1.0, 2.0, 0.0, 0, 0, 4)
                .pack(enc))
        c.mav.named_value_float_send(1, b"ARM_TH", 1.0)
        mg, encg = _ours(*GCS)
        g.conn.write(mg.MAVLink_command_cancel_message(*COMP, CMD_ARM_PERCH).pack(encg))
        g.mav.named_value_float_send(1, b"GCS_X", 2.0)
        at_gcs = g.collect(1.0)
        at_companion = c.collect(1.0)
    kinds_gcs = {x.get_type() for x in at_gcs}
    kinds_companion = {x.get_type() for x in at_companion}
    assert "NAMED_VALUE_FLOAT" in kinds_gcs and "NAMED_VALUE_FLOAT" in kinds_companion
    forwarded = mock == "px4"
    assert ("UNKNOWN_31010" in kinds_gcs or "ARM_STATUS" in kinds_gcs) is forwarded, kinds_gcs
    assert ("UNKNOWN_80" in kinds_companion) is forwarded, kinds_companion
