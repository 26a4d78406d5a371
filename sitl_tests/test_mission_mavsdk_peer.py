"""End to end against an autopilot no one here wrote: MAVSDK's own server plugins.

The app runs as a subprocess from a config pointed at :class:`MavsdkAutopilot`; a MAVSDK
ground station (``mission_raw`` client) uploads a mission with payload items to it; the peer
advances the mission with MAVSDK's ``set_current_item_complete``; a pymavlink observer on
another link of the peer checks from the outside (STATUSTEXT, NAMED_VALUE_FLOAT from 1/191)
that the app triggers the payload items once each, in order.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.commands import CMD_ARM_SET_CONFIGURATION
from payload_app.perch import PerchState
from testsupport.harness import REPO, app_env, supervised_app, write_config
from testsupport.peer import GCS_IDS, Peer
from testsupport.wait import wait_until

try:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw import MissionItem, MissionRaw

    from testsupport.mavsdk_autopilot import STREAMABLE, MavsdkAutopilot
except Exception as exc:  # the native library missing raises at import time
    pytest.skip(f"mavsdk cannot be imported ({type(exc).__name__}: {exc})",
                allow_module_level=True)

FRAME = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT

# (command, param1, param2, param3, param4, z) — MAVSDK steps through every one of them
PLAN = [
    (mav.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, 0.0, 0.0),        # 0 home
    (mav.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, 0.0, 5.0),         # 1
    (mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, CMD_ARM_SET_CONFIGURATION, 20.0, 0.0, 1.0, 0.0),  # 2
    (mav.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, 0.0, 5.0),        # 3
    (mav.MAV_CMD_DO_GRIPPER, 1.0, 1.0, 0.0, 0.0, 0.0),          # 4 grab: perch
    (mav.MAV_CMD_NAV_LOITER_TIME, 5.0, 0.0, 0.0, 0.0, 5.0),     # 5
    (mav.MAV_CMD_DO_GRIPPER, 1.0, 0.0, 0.0, 0.0, 0.0),          # 6 release
    (mav.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, 0.0, 5.0),        # 7
    (mav.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, 0.0, 0.0),            # 8
]
PAYLOAD_ITEMS = (2, 4, 6)
SHORT_PLAN = [
    (mav.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, 0.0, 0.0),
    (mav.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, 0.0, 5.0),
    (mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, CMD_ARM_SET_CONFIGURATION, 10.0, 90.0, 1.0, 0.0),
    (mav.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, 0.0, 0.0),
]
# MAVSDK tells nobody but the uploading GCS about a new mission (its MISSION_CURRENT has no
# total / mission_id): the app finds out by re-downloading every mavlink.mission_refresh_s
REFRESH_S = 3.0


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Rig:
    peer: MavsdkAutopilot
    ground: Mavsdk
    observer: Peer
    proc: subprocess.Popen[str]

    def app_texts(self) -> list[Any]:
        return [m for m in self.observer.seen if m.get_type() == "STATUSTEXT"
                and self.observer.from_app(m)]

    def summary(self) -> str:
        """What the observer saw, for failure messages."""
        texts = [m.text for m in self.app_texts()]
        mission = [f"{m.get_type()}({m.get_srcSystem()}/{m.get_srcComponent()}"
                   f"{'' if not hasattr(m, 'seq') else ' seq=' + str(m.seq)})"
                   for m in self.observer.seen if m.get_type().startswith("MISSION")]
        states = [int(m.value) for m in self.observer.seen if m.get_type() == "NAMED_VALUE_FLOAT"
                  and m.name == "ARM_STATE"]
        changes = [s for i, s in enumerate(states) if i == 0 or states[i - 1] != s]
        return (f"app texts: {texts}\nARM_STATE changes: {changes}\n"
                f"mission traffic: {mission[-40:]}")


@contextmanager
def running_rig(tmp: Path, streams: frozenset[int] = STREAMABLE) -> Iterator[Rig]:
    """The MAVSDK autopilot with the mission on it, a MAVSDK ground station, the observer, and
    the app started from a config pointed at the autopilot (ready: "Arm ready" seen)."""
    observer_conn = mavutil.mavlink_connection(
        "udpin:127.0.0.1:0", source_system=GCS_IDS[0], source_component=GCS_IDS[1],
        dialect="ardupilotmega")
    observer_port = observer_conn.port.getsockname()[1]
    app_port, ground_port = free_udp_port(), free_udp_port()
    peer = MavsdkAutopilot(f"udpout://127.0.0.1:{app_port}",
                           [f"udpin://127.0.0.1:{ground_port}",
                            f"udpout://127.0.0.1:{observer_port}"], streams=streams)
    try:
        peer.start()
    except Exception as exc:  # libcmavsdk failing to start is an environment problem
        observer_conn.close()
        pytest.skip(f"MAVSDK's autopilot side cannot start ({type(exc).__name__}: {exc})")
    ground_cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    ground = Mavsdk(ground_cfg)
    ground_cfg.destroy()
    ground.add_any_connection(f"udpout://127.0.0.1:{ground_port}")
    try:  # the mission is on the autopilot before the companion boots
        upload_from_mavsdk_ground_station(ground)
    except BaseException:
        ground.destroy()
        peer.stop()
        observer_conn.close()
        raise
    cfg = write_config(tmp, f"udpin:127.0.0.1:{app_port}",
                       f"[mavlink]\nmission_refresh_s = {REFRESH_S}\n")
    proc = subprocess.Popen(
        [sys.executable, "-m", "payload_app", "run", "--config", str(cfg), "--log-level",
         "WARNING"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=app_env(tmp), cwd=REPO)
    rig = Rig(peer, ground, Peer(observer_conn), proc)
    try:
        with supervised_app(proc, lambda: rig.observer.wait_text("Arm ready", 20.0)):
            yield rig
    finally:
        ground.destroy()
        peer.stop()
        observer_conn.close()


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    with running_rig(tmp_path_factory.mktemp("mavsdk_peer")) as r:
        yield r


def upload_from_mavsdk_ground_station(ground: Mavsdk, plan: list[tuple[float, ...]] = PLAN
                                      ) -> None:
    system = ground.first_autopilot(5.0)
    assert system is not None, "the MAVSDK ground station never saw the MAVSDK autopilot"
    items = [MissionItem(seq=i, frame=FRAME, command=int(c), current=int(i == 0), autocontinue=1,
                         param1=p1, param2=p2, param3=p3, param4=p4, x=int(47.3977e7),
                         y=int(8.5456e7), z=z, mission_type=0)
             for i, (c, p1, p2, p3, p4, z) in enumerate(plan)]
    MissionRaw(system).upload_mission(items)


def test_a_bare_mavsdk_autopilot_streams_nothing_yet_the_app_gets_ready_and_follows(
        tmp_path: Path) -> None:
    # runs first, before the module's rig exists: one app at a time
    with running_rig(tmp_path, streams=frozenset()) as bare:  # ready = tared, with attitude
        obs = bare.observer
        assert mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION not in bare.peer.requested_intervals_s
        obs.pump(1.0)
        kinds = {m.get_type() for m in obs.seen if m.get_srcComponent() == 1}
        assert "ATTITUDE" in kinds and "ATTITUDE_QUATERNION" not in kinds
        assert any(f"Mission: {len(PLAN)} items downloaded" in m.text
                   for m in bare.app_texts())
        # It sends MISSION_CURRENT only when the item changes, so the app has seen none: the
        # first change must still run the payload item after takeoff (not be taken for
        # "joined mid-item").
        assert mav.MAVLINK_MSG_ID_MISSION_CURRENT not in bare.peer.streams
        obs.pump(2.0)  # > mission quiet time after the download
        bare.peer.advance_to(1)
        try:
            obs.wait_text("Mission item 2", 5.0)
        except AssertionError as e:
            raise AssertionError(f"{e}\n{bare.summary()}") from None


def test_the_app_downloads_the_mission_a_mavsdk_ground_station_uploaded(rig: Rig) -> None:
    served = rig.peer.wait_for_mission(len(PLAN), 5.0)
    assert [it.command for it in served] == [p[0] for p in PLAN]
    wanted = f"Mission: {len(PLAN)} items downloaded"
    if not any(wanted in m.text for m in rig.app_texts()):  # (often before "Arm ready")
        try:
            rig.observer.wait_text(wanted, 10.0)
        except AssertionError as e:
            raise AssertionError(f"{e}\n{rig.summary()}") from None


def test_the_app_asked_the_mavsdk_autopilot_for_attitude_and_got_it(rig: Rig) -> None:
    assert mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION in rig.peer.requested_intervals_s
    q = rig.observer.wait(lambda m: m.get_type() == "ATTITUDE_QUATERNION", 3.0, "attitude")
    assert abs(q.q1 ** 2 + q.q2 ** 2 + q.q3 ** 2 + q.q4 ** 2 - 1.0) < 1e-5


def test_payload_items_run_once_each_in_order_as_mavsdk_advances_the_mission(rig: Rig) -> None:
    peer, obs = rig.peer, rig.observer
    assert peer.current_seq == 0
    start = len(obs.seen)

    peer.advance_to(1)  # takeoff starts: the set-configuration item after it is due
    obs.wait_text("Mission item 2", 5.0)
    obs.wait_value("ARM_THETA", lambda v: abs(v - 20.0) < 1.0, 10.0)
    peer.advance_to(3)  # through the DO item itself, onto the waypoint: the grab is due
    obs.wait_text("Mission item 4", 5.0)
    try:
        obs.wait_value("ARM_STATE", lambda v: v == PerchState.PERCHED, 25.0)
    except AssertionError as e:
        raise AssertionError(f"{e}\n{rig.summary()}") from None
    peer.advance_to(5)  # loiter starts: the release after it is due
    obs.wait_text("Mission item 6", 5.0)
    obs.wait_value("ARM_STATE", lambda v: v in (PerchState.RELEASE, PerchState.STOW), 5.0)
    obs.wait_value("ARM_STATE", lambda v: v == PerchState.IDLE, 15.0)
    peer.advance_to(8)
    obs.pump(1.5)  # let any late (duplicate) trigger show up

    texts = [m.text for m in obs.seen[start:] if m.get_type() == "STATUSTEXT"
             and obs.from_app(m) and m.text.startswith("Mission item ")]
    assert [int(t.split()[2].rstrip(":")) for t in texts] == list(PAYLOAD_ITEMS), texts
    assert not any("refused" in t for t in texts)


def test_a_mission_uploaded_while_the_app_runs_reaches_it_and_runs(rig: Rig) -> None:
    peer, obs = rig.peer, rig.observer
    upload_from_mavsdk_ground_station(rig.ground, SHORT_PLAN)
    peer.wait_for_mission(len(SHORT_PLAN), 5.0)
    try:
        obs.wait_text(f"Mission: {len(SHORT_PLAN)} items downloaded", REFRESH_S + 5.0)
    except AssertionError as e:
        raise AssertionError(f"{e}\n{rig.summary()}") from None
    obs.pump(1.5)  # item 0 current is seen with the new mission
    peer.advance_to(1)
    obs.wait_text("Mission item 2", 5.0)
    obs.wait_value("ARM_THETA", lambda v: abs(v - 10.0) < 1.0, 10.0)
    obs.wait_value("ARM_DELTA", lambda v: abs(v - 90.0) < 2.0, 5.0)


def test_mission_start_makes_the_mavsdk_autopilot_walk_a_new_upload_by_itself(rig: Rig) -> None:
    peer, obs = rig.peer, rig.observer
    upload_from_mavsdk_ground_station(rig.ground)  # the long plan again, current back to 0
    obs.wait(lambda m: m.get_type() == "MISSION_CURRENT" and m.get_srcComponent() == 1
             and m.seq == 0, 3.0, "MISSION_CURRENT back at 0")
    obs.wait_text(f"Mission: {len(PLAN)} items downloaded", REFRESH_S + 5.0)
    obs.pump(1.5)  # the app sees item 0 current before the start
    start = len(obs.seen)
    obs.conn.mav.command_long_send(1, 1, mav.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = obs.wait(lambda m: m.get_type() == "COMMAND_ACK"
                   and m.command == mav.MAV_CMD_MISSION_START, 3.0, "MISSION_START ACK")
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    obs.wait_text("Mission item 2", 5.0)
    obs.wait_text("Mission item 4", 5.0)
    peer.hold()
    texts = [m.text for m in obs.seen[start:] if m.get_type() == "STATUSTEXT"
             and obs.from_app(m) and m.text.startswith("Mission item ")]
    assert [int(t.split()[2].rstrip(":")) for t in texts] == [2, 4], texts


def test_the_mavsdk_autopilot_exposes_its_params_to_a_pymavlink_gcs(rig: Rig) -> None:
    obs = rig.observer
    obs.conn.mav.param_request_read_send(1, 1, b"NAV_ACC_RAD", -1)
    value = obs.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.get_srcComponent() == 1
                     and m.param_id == "NAV_ACC_RAD", 3.0, "PARAM_VALUE NAV_ACC_RAD")
    assert value.param_value == pytest.approx(2.0)


def test_sigterm_ends_the_app_cleanly_with_the_mavsdk_autopilot_still_up(rig: Rig) -> None:
    rig.proc.send_signal(signal.SIGTERM)
    def ended() -> bool:
        rig.observer.pump(0.1)
        return rig.proc.poll() is not None

    wait_until(ended, 20.0, "the app to end after SIGTERM", poll_s=0.0)
    assert rig.proc.poll() == 0, rig.proc.communicate(timeout=5)[1][-2000:]
    # the text left the app before it exited; the MAVSDK autopilot forwards it a moment
    # later (later still on a busy machine: seen missing when checked at once, under a hog)
    if not any("shutting down" in m.text for m in rig.app_texts()):
        rig.observer.wait(lambda m: m.get_type() == "STATUSTEXT" and rig.observer.from_app(m)
                          and "shutting down" in m.text, 10.0, "the app's shutting-down text")
