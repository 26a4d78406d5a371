"""Autopilot inputs over UDP loopback: sysid learning, stream requests, attitude, armed/mode,
MISSION_CURRENT, mission download with retries and re-download; the accelerometer (issue 12):
HIGHRES_IMU asked for at the attitude's rate, SCALED_IMU when the autopilot refuses it
(ArduPilot boards of ≤ 1 MB flash), both decoded to the body-frame specific force in m/s²."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from mavlink_bridge.api import PeerKind
from mavlink_bridge.bridge import BridgeConfig, MavlinkBridge
from mavlink_bridge.params import ParamStore
from payload_app.config import PARAM_TABLE
from testsupport.fakes import FakeHandler
from testsupport.peer import m
from testsupport.wait import wait_until

from .autopilot_peer import MiniAutopilot


@pytest.fixture
def autopilot() -> Iterator[MiniAutopilot]:
    ap = MiniAutopilot(system_id=7).start()
    yield ap
    ap.stop()


def start_bridge(ap: MiniAutopilot, handler: FakeHandler, tmp_path: Path,
                 link_timeout_s: float = 3.0, system_id: int | None = None,
                 request_acceleration: bool = True) -> MavlinkBridge:
    params = ParamStore(PARAM_TABLE, path=tmp_path / "p.json",
                        config_values={"mavlink.link_timeout_s": link_timeout_s,
                                       "mavlink.attitude_rate_hz": 25.0})
    b = MavlinkBridge(BridgeConfig(connection=f"udpout:127.0.0.1:{ap.port}",
                                   system_id=system_id,
                                   request_acceleration=request_acceleration), handler, params)
    b.start()
    return b


def test_system_id_auto_is_learned_from_the_autopilot_heartbeat(autopilot, handler,
                                                                tmp_path) -> None:
    b = start_bridge(autopilot, handler, tmp_path)
    try:
        wait_until(lambda: b.system_id == 7, 10.0, "b.system_id == 7")
        hb = autopilot.wait_received(
            lambda x: x.get_type() == "HEARTBEAT" and x.get_srcSystem() == 7)
        assert (hb.get_srcComponent(), hb.type, hb.autopilot) == (191, 18, 8)
    finally:
        b.stop()


def test_streams_are_requested_from_the_autopilot(autopilot, handler, tmp_path) -> None:
    b = start_bridge(autopilot, handler, tmp_path, system_id=7)
    try:
        b.link.send(m.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        wait_until(lambda: len(autopilot.commands) >= 3, 10.0, "len(autopilot.commands) >= 3")
        asked = [(c.command, int(c.param1), c.param2) for c in autopilot.commands[:3]]
        assert asked == [(511, 31, 40000.0), (511, 42, 1e6), (512, 42, 0.0)]
        assert all((c.target_system, c.target_component) == (7, 1) for c in autopilot.commands)
    finally:
        b.stop()


def test_attitude_armed_mode_and_mission_current_reach_the_app(autopilot, handler,
                                                               tmp_path) -> None:
    autopilot.armed = True
    b = start_bridge(autopilot, handler, tmp_path, system_id=7)
    try:
        b.link.send(m.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        state = handler.wait_event("autopilot")
        assert state.armed and state.mode == "GUIDED" and state.custom_mode == 4
        autopilot.send(m.MAVLink_attitude_quaternion_message(1234, 0.5, 0.5, -0.5, 0.5,
                                                             0.1, 0.2, 0.3))
        sample = handler.wait_event("attitude")
        assert sample.q_wxyz == (0.5, 0.5, -0.5, 0.5)
        assert sample.time_boot_ms == 1234
        current = handler.wait_event("mission_current")
        assert (current.seq, current.total) == (0, 2)
    finally:
        b.stop()


def test_mission_is_downloaded_and_acked(autopilot, handler, tmp_path) -> None:
    b = start_bridge(autopilot, handler, tmp_path, system_id=7)
    try:
        b.link.send(m.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        mission = handler.wait_event("mission")
        assert [(i.seq, i.command, i.param1) for i in mission.items] == [
            (0, 16, 0.0), (1, 217, 31010.0)]
        assert mission.items[0].x == 473977000 and mission.items[0].z == 10.0
        wait_until(lambda: len(autopilot.mission_acks) == 1, 10.0,
                   "len(autopilot.mission_acks) == 1")
        assert autopilot.mission_acks[0].type == 0
    finally:
        b.stop()


def test_mission_download_retries_lost_requests(autopilot, handler, tmp_path) -> None:
    autopilot.drop_requests = 2  # the list request and its first retry are lost
    b = start_bridge(autopilot, handler, tmp_path, system_id=7)
    b.mission.timeout_s = 0.2
    try:
        b.link.send(m.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        mission = handler.wait_event("mission", timeout_s=5)
        assert len(mission.items) == 2
        kinds = [r.get_type() for r in autopilot.mission_requests]
        assert kinds[:3] == ["MISSION_REQUEST_LIST"] * 3
    finally:
        b.stop()


def test_mission_is_downloaded_again_when_its_count_changes(autopilot, handler,
                                                           tmp_path) -> None:
    b = start_bridge(autopilot, handler, tmp_path, system_id=7)
    try:
        b.link.send(m.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        handler.wait_event("mission")
        autopilot.send_mission_current()
        autopilot.mission = [(16, 0.0), (16, 0.0), (211, 1.0)]
        autopilot.send_mission_current()
        wait_until(lambda: sum(1 for e, _ in handler.events if e == "mission") == 2, 10.0,
                   "sum(1 for e, _ in handler.events if e == 'mission') == 2")
        last = [v for e, v in handler.events if e == "mission"][-1]
        assert [i.command for i in last.items] == [16, 16, 211]
    finally:
        b.stop()


def test_link_lost_after_timeout_then_restored_with_streams_requested_again(
        autopilot, handler, tmp_path) -> None:
    b = start_bridge(autopilot, handler, tmp_path, link_timeout_s=0.5, system_id=7)
    try:
        b.link.send(m.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        def count(event: str) -> int:
            return handler.events.count((event, PeerKind.AUTOPILOT))

        wait_until(lambda: count("restored") >= 1, 10.0, "count('restored') >= 1")
        wait_until(lambda: len(autopilot.commands) >= 3, 10.0,
                   "len(autopilot.commands) >= 3")
        # counted from here: a starved test machine can lose (and restore) the 0.5 s link
        # before the heartbeats stop, and a "lost" already seen would pass the wait below
        lost = count("lost")
        autopilot.heartbeats = False
        wait_until(lambda: count("lost") > lost, 10.0, "count('lost') > lost")
        wait_until(lambda: not b.status().autopilot_up, 10.0, "not b.status().autopilot_up")
        requests_before = len(autopilot.commands)
        restored = count("restored")
        autopilot.heartbeats = True
        wait_until(lambda: count("restored") > restored, 10.0, "count('restored') > restored")
        wait_until(lambda: len(autopilot.commands) >= requests_before + 3, 10.0,
                   "len(autopilot.commands) >= requests_before + 3")
    finally:
        b.stop()


def test_mission_is_downloaded_again_after_an_upload_is_acked(autopilot, handler,
                                                              tmp_path) -> None:
    b = start_bridge(autopilot, handler, tmp_path, system_id=7)
    try:
        b.link.send(m.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        handler.wait_event("mission")
        autopilot.mission = [(16, 0.0), (217, 31012.0), (217, 31014.0)]
        # the autopilot accepts a GCS's upload: MISSION_ACK to the GCS (255:190)
        autopilot.send(m.MAVLink_mission_ack_message(255, 190, 0, 0))
        wait_until(lambda: sum(1 for e, _ in handler.events if e == "mission") == 2, 10.0,
                   "sum(1 for e, _ in handler.events if e == 'mission') == 2")
        last = [v for e, v in handler.events if e == "mission"][-1]
        assert [i.param1 for i in last.items] == [0.0, 31012.0, 31014.0]
    finally:
        b.stop()


def test_system_id_auto_sends_only_fallback_heartbeats_until_the_autopilot_is_heard(
        handler, tmp_path) -> None:
    from testsupport.peer import PeerEnd
    listener = PeerEnd("udpin:127.0.0.1:0")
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
    def boom(sample):
        raise RuntimeError("estimator crashed")
    handler.on_attitude = boom  # type: ignore[method-assign]
    b = start_bridge(autopilot, handler, tmp_path, system_id=7)
    try:
        b.link.send(m.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        autopilot.send(m.MAVLink_attitude_quaternion_message(1, 1, 0, 0, 0, 0, 0, 0))
        handler.wait_event("mission")  # later traffic is still handled
        assert b._thread is not None and b._thread.is_alive()
    finally:
        b.stop()


def test_a_mission_download_that_times_out_is_reported_and_retried(autopilot, handler,
                                                                  tmp_path) -> None:
    autopilot.drop_requests = 10**6  # the autopilot never answers mission requests
    b = start_bridge(autopilot, handler, tmp_path, system_id=7)
    b.mission.timeout_s, b.mission.retries, b.mission.retry_after_failure_s = 0.1, 2, 0.3
    try:
        b.link.send(m.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        wait_until(lambda: b.mission.failures >= 1, 10.0, "b.mission.failures >= 1")
        wait_until(lambda: len(autopilot.mission_requests) >= 4, 10.0,
                   "len(autopilot.mission_requests) >= 4")  # tried again after a pause
        text = autopilot.wait_received(lambda t: t.get_type() == "STATUSTEXT"
                                       and "mission" in t.text)
        assert "timed out" in text.text
        assert not any(e == "mission" for e, _ in handler.events)
    finally:
        b.stop()


def test_px4_no_mission_total_does_not_start_a_download_each_time(autopilot, handler,
                                                                  tmp_path) -> None:
    """PX4 sends MISSION_CURRENT.total = UINT16_MAX while it holds no mission: one download
    (0 items), not one per MISSION_CURRENT; the upload's real count starts the next one."""
    autopilot.mission = []
    autopilot.total = 0xFFFF
    b = start_bridge(autopilot, handler, tmp_path, system_id=7)
    try:
        b.link.send(m.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        handler.wait_event("mission")
        for _ in range(4):
            autopilot.send_mission_current()
            time.sleep(0.1)
        time.sleep(0.3)
        assert sum(1 for e, _ in handler.events if e == "mission") == 1
        autopilot.mission = [(22, 0.0), (211, 1.0)]
        autopilot.total = None
        autopilot.send_mission_current()
        wait_until(lambda: sum(1 for e, _ in handler.events if e == "mission") == 2, 10.0,
                   "sum(1 for e, _ in handler.events if e == 'mission') == 2")
    finally:
        b.stop()


# --- the accelerometer ----------------------------------------------------------------------
G = 9.80665


def start_accel_bridge(ap: MiniAutopilot, handler: FakeHandler, tmp_path: Path, *,
                       acceleration: bool = True) -> MavlinkBridge:
    b = start_bridge(ap, handler, tmp_path, system_id=7, request_acceleration=acceleration)
    b.link.send(m.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
    return b


def intervals(ap: MiniAutopilot) -> list[tuple[int, float]]:
    return [(int(c.param1), c.param2) for c in ap.commands if c.command == 511]


def accelerations(handler: FakeHandler) -> list:
    return [v for e, v in list(handler.events) if e == "acceleration"]


def test_highres_imu_is_asked_for_at_the_attitude_rate(autopilot, handler, tmp_path) -> None:
    b = start_accel_bridge(autopilot, handler, tmp_path)
    try:
        wait_until(lambda: (105, 40000.0) in intervals(autopilot), 10.0,
                   "(105, 40000.0) in intervals(autopilot)")
        assert (31, 40000.0) in intervals(autopilot)
        assert all(i != 26 for i, _ in intervals(autopilot))  # accepted: no fallback
    finally:
        b.stop()


def test_scaled_imu_is_asked_for_when_highres_imu_is_refused(autopilot, handler,
                                                            tmp_path) -> None:
    autopilot.refuse_intervals = {105}
    b = start_accel_bridge(autopilot, handler, tmp_path)
    try:
        wait_until(lambda: (26, 40000.0) in intervals(autopilot), 10.0,
                   "(26, 40000.0) in intervals(autopilot)")
        assert [i for i, _ in intervals(autopilot)].index(105) < [
            i for i, _ in intervals(autopilot)].index(26)
    finally:
        b.stop()


def test_a_massless_arm_asks_for_no_accelerometer(autopilot, handler, tmp_path) -> None:
    b = start_accel_bridge(autopilot, handler, tmp_path, acceleration=False)
    try:
        wait_until(lambda: len(autopilot.commands) >= 3, 10.0, "len(autopilot.commands) >= 3")
        time.sleep(0.3)
        assert {i for i, _ in intervals(autopilot)} == {31, 42}
    finally:
        b.stop()


def test_highres_imu_reaches_the_app_as_specific_force_in_m_s2(autopilot, handler,
                                                              tmp_path) -> None:
    b = start_accel_bridge(autopilot, handler, tmp_path)
    try:
        wait_until(lambda: b.status().autopilot_up, 10.0, "b.status().autopilot_up")
        autopilot.send(m.MAVLink_highres_imu_message(
            12_345_678, 0.5, -0.25, -9.7, 0.01, 0.02, 0.03, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0))
        s = handler.wait_event("acceleration", 10.0)
        assert s.source == "HIGHRES_IMU"
        assert s.specific_force_body_mps2 == pytest.approx((0.5, -0.25, -9.7), abs=1e-6)
        assert s.time_boot_s == pytest.approx(12.345678)
    finally:
        b.stop()


def test_scaled_imu_in_mg_becomes_m_s2_and_is_ignored_while_highres_imu_comes(
        autopilot, handler, tmp_path) -> None:
    b = start_accel_bridge(autopilot, handler, tmp_path)
    try:
        wait_until(lambda: b.status().autopilot_up, 10.0, "b.status().autopilot_up")
        autopilot.send(m.MAVLink_scaled_imu_message(4321, 100, -50, -1000, 0, 0, 0, 0, 0, 0, 0))
        wait_until(lambda: len(accelerations(handler)) == 1, 10.0,
                   "len(accelerations(handler)) == 1")
        s = accelerations(handler)[0]
        assert s.source == "SCALED_IMU" and s.time_boot_s == pytest.approx(4.321)
        assert s.specific_force_body_mps2 == pytest.approx((0.1 * G, -0.05 * G, -G))
        autopilot.send(m.MAVLink_highres_imu_message(
            5_000_000, 0.0, 0.0, -G, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0))
        wait_until(lambda: len(accelerations(handler)) == 2, 10.0,
                   "len(accelerations(handler)) == 2")
        autopilot.send(m.MAVLink_scaled_imu_message(5001, 0, 0, -1000, 0, 0, 0, 0, 0, 0, 0))
        autopilot.send(m.MAVLink_highres_imu_message(
            5_020_000, 0.0, 0.0, -G, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0))
        wait_until(lambda: len(accelerations(handler)) == 3, 10.0,
                   "len(accelerations(handler)) == 3")
        time.sleep(0.2)
        assert [s.source for s in accelerations(handler)] == [
            "SCALED_IMU", "HIGHRES_IMU", "HIGHRES_IMU"]
    finally:
        b.stop()
