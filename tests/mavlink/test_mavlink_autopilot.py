"""Autopilot inputs over UDP loopback, against the product's mocked autopilot
(:class:`~payload_app.sim.mock_autopilot.MockAutopilot`, as system 7): sysid learning, stream
requests, attitude, armed/mode, MISSION_CURRENT, mission download with retries and re-download;
the accelerometer (issue 12): HIGHRES_IMU asked for at the attitude's rate, SCALED_IMU when the
autopilot refuses it (ArduPilot boards of ≤ 1 MB flash), both decoded to the body-frame specific
force in m/s². What the mock does not make by itself (a router's MISSION_ACK, a SCALED_IMU
next to HIGHRES_IMU) it sends with :meth:`MockAutopilot.send`; a lossy link is
:meth:`MockAutopilot.lose_incoming`; what reached the autopilot is its ``received``."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from estimation.base_accel import specific_force_from_accel_ned
from estimation.frames import quat_wxyz_to_matrix
from estimation.selfload import GRAVITY_M_S2
from mavlink_bridge.api import PeerKind
from mavlink_bridge.bridge import BridgeConfig, MavlinkBridge
from mavlink_bridge.commands import (
    CMD_ARM_PERCH,
    CMD_ARM_SET_CONFIGURATION,
    MAV_CMD_REQUEST_MESSAGE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
)
from mavlink_bridge.params import ParamStore
from payload_app.config import PARAM_TABLE
from payload_app.mission_item import MissionItem
from payload_app.sim.mock_autopilot import HOME_ALT_MM, HOME_LAT_E7, MockAutopilot
from payload_app.sim.mock_px4 import MockPx4Autopilot
from payload_app.sitl import upload
from testsupport.fakes import FakeHandler
from testsupport.peer import Peer
from testsupport.wait import for_duration, wait_until

SYSTEM = 7
AUTOPILOT = (SYSTEM, 1)
SCRIPT_MESSAGE = mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE


def script_item(param1: float) -> MissionItem:
    return MissionItem(command=SCRIPT_MESSAGE, param1=param1, frame=mav.MAV_FRAME_MISSION)


@pytest.fixture
def autopilot() -> Iterator[MockAutopilot]:
    """An ArduCopter mock holding one DO item after its home (MISSION_CURRENT total 1), with a
    GCS link a test drives with a :class:`Peer` (:func:`gcs_of`)."""
    ap = MockAutopilot(gcs=("udpin:127.0.0.1:0",), system_id=SYSTEM)
    ap.load_mission([script_item(CMD_ARM_SET_CONFIGURATION)])
    ap.start()
    yield ap
    ap.stop()


def gcs_of(ap: MockAutopilot) -> Peer:
    """A GCS (255, 190) on the autopilot's GCS link, its heartbeat going while it waits."""
    return Peer.open(f"udpout:127.0.0.1:{ap.link_port('gcs')}", heartbeat=True,
                     dialect="ardupilotmega", app_ids=AUTOPILOT)


def start_bridge(ap: MockAutopilot, handler: FakeHandler, tmp_path: Path,
                 link_timeout_s: float = 3.0, system_id: int | None = SYSTEM,
                 request_acceleration: bool = True) -> MavlinkBridge:
    params = ParamStore(PARAM_TABLE, path=tmp_path / "p.json",
                        config_values={"mavlink.link_timeout_s": link_timeout_s,
                                       "mavlink.attitude_rate_hz": 25.0})
    b = MavlinkBridge(BridgeConfig(connection=f"udpout:127.0.0.1:{ap.companion_port}",
                                   system_id=system_id,
                                   request_acceleration=request_acceleration), handler, params)
    b.start()
    return b


def from_bridge(ap: MockAutopilot, kind: str) -> list[Any]:
    """The messages of ``kind`` the autopilot received from the bridge (191), oldest first."""
    return [r.msg for r in list(ap.received) if r.link == "companion"
            and r.msg.get_type() == kind and r.msg.get_srcComponent() == 191]


def missions(handler: FakeHandler) -> list[Any]:
    return [v for e, v in list(handler.events) if e == "mission"]


def test_system_id_auto_is_learned_from_the_autopilot_heartbeat(autopilot, handler,
                                                                tmp_path) -> None:
    b = start_bridge(autopilot, handler, tmp_path, system_id=None)
    try:
        wait_until(lambda: b.system_id == SYSTEM, 10.0, "b.system_id == 7")
        hb = autopilot.wait_for(lambda r: r.msg.get_type() == "HEARTBEAT"
                                and r.msg.get_srcSystem() == SYSTEM, 5.0)
        assert hb is not None, "no heartbeat from the bridge as system 7"
        assert (hb.msg.get_srcComponent(), hb.msg.type, hb.msg.autopilot) == (191, 18, 8)
    finally:
        b.stop()


def test_streams_are_requested_from_the_autopilot(autopilot, handler, tmp_path) -> None:
    b = start_bridge(autopilot, handler, tmp_path)
    try:
        wait_until(lambda: len(from_bridge(autopilot, "COMMAND_LONG")) >= 3, 10.0,
                   "three COMMAND_LONGs at the autopilot")
        commands = from_bridge(autopilot, "COMMAND_LONG")
        asked = [(c.command, int(c.param1), c.param2) for c in commands[:3]]
        assert asked == [
            (MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 40000.0),
            (MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_MISSION_CURRENT, 1e6),
            (MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_MISSION_CURRENT, 0.0)]
        assert all((c.target_system, c.target_component) == AUTOPILOT for c in commands)
    finally:
        b.stop()


def test_attitude_armed_mode_and_mission_current_reach_the_app(autopilot, handler,
                                                               tmp_path) -> None:
    gcs = gcs_of(autopilot)
    try:  # a GCS arms the vehicle (GUIDED) before the bridge starts
        gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        ack = gcs.wait_type("COMMAND_ACK", 5.0)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
    finally:
        gcs.close()
    b = start_bridge(autopilot, handler, tmp_path)
    try:
        state = handler.wait_event("autopilot", 5.0)
        assert state.armed and state.mode == "GUIDED" and state.custom_mode == 4
        sample = handler.wait_event("attitude", 5.0)
        truth = autopilot.motion.state(sample.time_boot_ms / 1000.0).q_ned_body_wxyz
        assert sample.q_wxyz == pytest.approx(tuple(truth), abs=1e-4)
        assert 0 < sample.time_boot_ms <= autopilot.now() * 1000.0
        current = handler.wait_event("mission_current", 5.0)
        assert (current.seq, current.total) == (0, 1)  # ArduPilot's total excludes home
    finally:
        b.stop()


def test_mission_is_downloaded_and_acked(autopilot, handler, tmp_path) -> None:
    b = start_bridge(autopilot, handler, tmp_path)
    try:
        mission = handler.wait_event("mission", 5.0)
        assert [(i.seq, i.command, i.param1) for i in mission.items] == [
            (0, mav.MAV_CMD_NAV_WAYPOINT, 0.0), (1, SCRIPT_MESSAGE, CMD_ARM_SET_CONFIGURATION)]
        assert mission.items[0].x == HOME_LAT_E7 and mission.items[0].z == HOME_ALT_MM / 1000
        wait_until(lambda: from_bridge(autopilot, "MISSION_ACK"), 10.0,
                   "a MISSION_ACK at the autopilot")
        assert from_bridge(autopilot, "MISSION_ACK")[0].type == mav.MAV_MISSION_ACCEPTED
    finally:
        b.stop()


def test_mission_download_retries_lost_requests(autopilot, handler, tmp_path) -> None:
    # the list request and its first retry are lost on the way
    autopilot.lose_incoming({"MISSION_REQUEST_LIST"}, 2)
    b = start_bridge(autopilot, handler, tmp_path)
    b.mission.timeout_s = 0.2
    try:
        mission = handler.wait_event("mission", timeout_s=5)
        assert len(mission.items) == 2
        assert [r.msg.get_type() for r in autopilot.lost] == ["MISSION_REQUEST_LIST"] * 2
        assert len(from_bridge(autopilot, "MISSION_REQUEST_LIST")) >= 1  # the third arrived
    finally:
        b.stop()


def test_mission_is_downloaded_again_when_its_count_changes(autopilot, handler,
                                                           tmp_path) -> None:
    b = start_bridge(autopilot, handler, tmp_path)
    try:
        handler.wait_event("mission", 5.0)
        autopilot.load_mission([MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT),
                                MissionItem(command=mav.MAV_CMD_DO_GRIPPER, param1=1.0,
                                            frame=mav.MAV_FRAME_MISSION)])
        # MISSION_CURRENT.total goes 1 -> 2 (the bridge asks for it at 1 Hz)
        wait_until(lambda: len(missions(handler)) == 2, 10.0, "a second mission download")
        assert [i.command for i in missions(handler)[-1].items] == [
            mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_DO_GRIPPER]
    finally:
        b.stop()


def test_link_lost_after_timeout_then_restored_with_streams_requested_again(
        autopilot, handler, tmp_path) -> None:
    b = start_bridge(autopilot, handler, tmp_path, link_timeout_s=1.5)

    def count(event: str) -> int:
        return handler.events.count((event, PeerKind.AUTOPILOT))

    def requests() -> int:
        return len(from_bridge(autopilot, "COMMAND_LONG"))

    try:
        wait_until(lambda: count("restored") >= 1, 10.0, "count('restored') >= 1")
        wait_until(lambda: requests() >= 3, 10.0, "three stream requests")
        # counted from here: a starved test machine can lose (and restore) the link before
        # the cable is cut, and a "lost" already seen would pass the wait below
        lost = count("lost")
        autopilot.cut_link()
        wait_until(lambda: count("lost") > lost, 10.0, "count('lost') > lost")
        wait_until(lambda: not b.status().autopilot_up, 10.0, "not b.status().autopilot_up")
        requests_before = requests()
        restored = count("restored")
        autopilot.restore_link()
        wait_until(lambda: count("restored") > restored, 10.0, "count('restored') > restored")
        wait_until(lambda: requests() >= requests_before + 3, 10.0,
                   "the streams requested again")
    finally:
        b.stop()


def test_mission_is_downloaded_again_after_an_upload_is_acked(autopilot, handler,
                                                              tmp_path) -> None:
    b = start_bridge(autopilot, handler, tmp_path)
    try:
        handler.wait_event("mission", 5.0)
        # a GCS's upload of as many items (MISSION_CURRENT.total unchanged): the ACK the
        # autopilot sent the GCS (255:190) reaches the companion link through a router
        autopilot.load_mission([script_item(CMD_ARM_PERCH)])
        autopilot.send(mav.MAVLink_mission_ack_message(255, 190, mav.MAV_MISSION_ACCEPTED, 0))
        wait_until(lambda: len(missions(handler)) == 2, 10.0, "a second mission download")
        assert [i.param1 for i in missions(handler)[-1].items] == [0.0, CMD_ARM_PERCH]
    finally:
        b.stop()


def test_system_id_auto_sends_only_fallback_heartbeats_until_the_autopilot_is_heard(
        handler, tmp_path) -> None:
    listener = Peer.open("udpin:127.0.0.1:0")
    b = MavlinkBridge(BridgeConfig(connection=f"udpout:127.0.0.1:{listener.port}",
                                   fallback_system_id=42), handler, ParamStore(PARAM_TABLE))
    b.start()
    try:
        got = listener.collect(1.3)
        assert got and {x.get_type() for x in got} == {"HEARTBEAT"}
        assert {(x.get_srcSystem(), x.get_srcComponent()) for x in got} == {(42, 191)}
    finally:
        b.stop()
        listener.close()


def test_a_failing_app_event_handler_does_not_stop_the_bridge(autopilot, handler,
                                                              tmp_path) -> None:
    calls: list[Any] = []

    def boom(sample: Any) -> None:
        calls.append(sample)
        raise RuntimeError("estimator crashed")
    handler.on_attitude = boom  # type: ignore[method-assign]
    b = start_bridge(autopilot, handler, tmp_path)
    try:
        wait_until(lambda: len(calls) >= 3, 10.0, "attitude handled after the handler failed")
        handler.wait_event("mission", 5.0)  # other traffic is still handled
        assert b._thread is not None and b._thread.is_alive()
    finally:
        b.stop()


def test_a_mission_download_that_times_out_is_reported_and_retried(autopilot, handler,
                                                                  tmp_path) -> None:
    # the autopilot never hears a mission request
    autopilot.lose_incoming({"MISSION_REQUEST_LIST", "MISSION_REQUEST_INT"}, 10**6)
    b = start_bridge(autopilot, handler, tmp_path)
    b.mission.timeout_s, b.mission.retries, b.mission.retry_after_failure_s = 0.1, 2, 0.3
    try:
        wait_until(lambda: b.mission.failures >= 1, 10.0, "b.mission.failures >= 1")
        wait_until(lambda: len(autopilot.lost) >= 4, 10.0,
                   "len(autopilot.lost) >= 4")  # tried again after a pause
        text = autopilot.wait_for(lambda r: r.msg.get_type() == "STATUSTEXT"
                                  and "mission" in r.msg.text, 5.0)
        assert text is not None and "timed out" in text.msg.text
        assert not missions(handler)
    finally:
        b.stop()


def test_px4_no_mission_total_does_not_start_a_download_each_time(handler, tmp_path) -> None:
    """PX4 sends MISSION_CURRENT.total = UINT16_MAX while it holds no mission: one download
    (0 items), not one per MISSION_CURRENT; a GCS upload's real count starts the next one."""
    ap = MockPx4Autopilot(gcs=("udpin:127.0.0.1:0",), system_id=SYSTEM).start()
    b = start_bridge(ap, handler, tmp_path)
    gcs = gcs_of(ap)
    try:
        assert handler.wait_event("mission", 5.0).items == ()
        # MISSION_CURRENT at 20 Hz on the companion link (asked for on the bridge's link)
        b.link.send(b.m.MAVLink_command_long_message(
            *AUTOPILOT, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            mav.MAVLINK_MSG_ID_MISSION_CURRENT, 50_000, 0, 0, 0, 0, 0))
        for _ in for_duration(1.0):
            gcs.pump(0.1)
        assert len(missions(handler)) == 1
        assert upload(gcs, [MissionItem(command=mav.MAV_CMD_NAV_TAKEOFF, z=10.0),
                            MissionItem(command=mav.MAV_CMD_NAV_LAND)],
                      target=AUTOPILOT) == mav.MAV_MISSION_ACCEPTED
        wait_until(lambda: len(missions(handler)) == 2, 10.0, "a download after the upload")
        assert [i.command for i in missions(handler)[-1].items] == [
            mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_NAV_LAND]
    finally:
        b.stop()
        gcs.close()
        ap.stop()


# --- the accelerometer ----------------------------------------------------------------------
def intervals(ap: MockAutopilot) -> list[tuple[int, float]]:
    return [(int(c.param1), c.param2) for c in from_bridge(ap, "COMMAND_LONG")
            if c.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL]


def accelerations(handler: FakeHandler) -> list[Any]:
    return [v for e, v in list(handler.events) if e == "acceleration"]


def specific_force(ap: MockAutopilot, time_s: float) -> tuple[float, ...]:
    """What the mocked vehicle's accelerometer reads at ``time_s`` (body FRD, m/s²)."""
    s = ap.motion.state(time_s)
    f = specific_force_from_accel_ned(quat_wxyz_to_matrix(s.q_ned_body_wxyz), s.accel_ned_mps2)
    return tuple(float(v) for v in f)


@pytest.fixture
def no_highres_autopilot() -> Iterator[MockAutopilot]:
    """An ArduPilot built without HIGHRES_IMU (≤ 1 MB flash): its request is DENIED."""
    with MockAutopilot(gcs=(), system_id=SYSTEM, highres_imu=False) as ap:
        yield ap


def test_highres_imu_is_asked_for_at_the_attitude_rate(autopilot, handler, tmp_path) -> None:
    b = start_bridge(autopilot, handler, tmp_path)
    try:
        wait_until(lambda: (105, 40000.0) in intervals(autopilot), 10.0,
                   "(105, 40000.0) in intervals(autopilot)")
        assert (31, 40000.0) in intervals(autopilot)
        handler.wait_event("acceleration", 5.0)
        assert all(i != 26 for i, _ in intervals(autopilot))  # accepted: no fallback
    finally:
        b.stop()


def test_scaled_imu_is_asked_for_when_highres_imu_is_refused(no_highres_autopilot, handler,
                                                            tmp_path) -> None:
    ap = no_highres_autopilot
    b = start_bridge(ap, handler, tmp_path)
    try:
        wait_until(lambda: (26, 40000.0) in intervals(ap), 10.0, "(26, 40000.0) in intervals")
        ids = [i for i, _ in intervals(ap)]
        assert ids.index(105) < ids.index(26)
    finally:
        b.stop()


def test_a_massless_arm_asks_for_no_accelerometer(autopilot, handler, tmp_path) -> None:
    b = start_bridge(autopilot, handler, tmp_path, request_acceleration=False)
    try:
        wait_until(lambda: len(from_bridge(autopilot, "COMMAND_LONG")) >= 3, 10.0,
                   "three stream requests")
        handler.wait_event("mission", 5.0)  # the bridge went on to the mission download
        assert {i for i, _ in intervals(autopilot)} == {31, 42}
        assert not accelerations(handler)
    finally:
        b.stop()


def test_highres_imu_reaches_the_app_as_specific_force_in_m_s2(autopilot, handler,
                                                              tmp_path) -> None:
    b = start_bridge(autopilot, handler, tmp_path)
    try:
        s = handler.wait_event("acceleration", 10.0)
        assert s.source == "HIGHRES_IMU"
        assert 0 < s.time_boot_s <= autopilot.now()
        assert s.specific_force_body_mps2 == pytest.approx(
            specific_force(autopilot, s.time_boot_s), abs=1e-4)  # float32 on the wire
        assert s.specific_force_body_mps2[2] == pytest.approx(-GRAVITY_M_S2, abs=0.5)
    finally:
        b.stop()


def test_scaled_imu_in_mg_becomes_m_s2(no_highres_autopilot, handler, tmp_path) -> None:
    ap = no_highres_autopilot
    b = start_bridge(ap, handler, tmp_path)
    try:
        s = handler.wait_event("acceleration", 10.0)
        assert s.source == "SCALED_IMU" and 0 < s.time_boot_s <= ap.now()
        # int16 mG, truncated: within 1 mG of the truth at the sample's instant; that instant
        # is known to the ms (time_boot_ms), in which the wobble moves it up to ~0.3 mG (a
        # loaded run read 1.04 mG off with 1.01 allowed)
        mg = GRAVITY_M_S2 / 1000.0
        assert s.specific_force_body_mps2 == pytest.approx(
            specific_force(ap, s.time_boot_s), abs=1.5 * mg)
    finally:
        b.stop()


def test_scaled_imu_is_ignored_while_highres_imu_comes(autopilot, handler, tmp_path) -> None:
    b = start_bridge(autopilot, handler, tmp_path)
    try:
        handler.wait_event("acceleration", 10.0)
        for t_ms in (5001, 5002, 5003):  # SCALED_IMU too, between the HIGHRES_IMU stream's
            autopilot.send(mav.MAVLink_scaled_imu_message(t_ms, 0, 0, -1000, 0, 0, 0, 0, 0, 0,
                                                          0))
        sent_s = autopilot.now()
        # a HIGHRES_IMU made after them came after them on the same link
        wait_until(lambda: any(s.time_boot_s > sent_s for s in accelerations(handler)), 10.0,
                   "a HIGHRES_IMU sample made after the SCALED_IMUs")
        assert {s.source for s in accelerations(handler)} == {"HIGHRES_IMU"}
    finally:
        b.stop()
