"""The app against a real PX4 SITL (SIH simulator) over UDP, checked from a GCS through PX4.

Runs only when ``PX4_SITL_RUN_SIH`` names PX4's ``run-sih`` script (``run-sih WORKDIR MODEL
INSTANCE`` starts PX4 in WORKDIR and prints its PID); skips otherwise. Nothing of PX4 is in
this repository. One PX4 and one app serve the whole module (the last test kills PX4 and starts
it again on the same ports). Written against what this PX4 was seen to do:

- the companion is on PX4's Onboard link (PX4 listens on 14580 + I and sends to 14540 + I), the
  GCS on the Normal link (18570 + I; PX4 sends to 14550 until someone talks to it). The first
  sender on a link takes it until PX4 restarts: one client per link; both links start with
  forwarding on (``mavlink start -f``), so HEARTBEAT, NAMED_VALUE_FLOAT, DEBUG_VECT, STATUSTEXT,
  COMMAND_ACK and PARAM_VALUE of component 191 reach the GCS, and commands and parameter
  requests for (1, 191) reach the app;
- PX4 does not answer a COMMAND_LONG addressed to (1, 191);
- the Onboard link streams ATTITUDE_QUATERNION (50 Hz) and MISSION_CURRENT (1 Hz) unasked;
  SET_MESSAGE_INTERVAL changes the attitude rate; for MISSION_CURRENT it is ACKed FAILED;
- in AUTO.MISSION, MISSION_CURRENT steps onto DO items (not always: two items run in the same
  cycle show only the last), and a DO item runs only when the NAV item before it is reached;
  PX4 re-sends DO_GRIPPER / DO_SET_ACTUATOR as COMMAND_LONG to (1, 0) (retried 3 times).
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

RUN_SIH = os.environ.get("PX4_SITL_RUN_SIH", "")
if not RUN_SIH:
    pytest.skip("PX4_SITL_RUN_SIH is not set: no PX4 SITL to run the app against; set it to "
                "the path of PX4's run-sih script (e.g. ../shared/px4/run-sih) to run these "
                "tests", allow_module_level=True)
if not (Path(RUN_SIH).is_file() and os.access(RUN_SIH, os.X_OK)):
    pytest.skip(f"PX4_SITL_RUN_SIH={RUN_SIH!r} is not an executable file",
                allow_module_level=True)

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

from mavlink_bridge.commands import CMD_ARM_SET_CONFIGURATION  # noqa: E402
from payload_app.perch import PerchState  # noqa: E402
from sitl_tests.ardupilot import port_free  # noqa: E402
from testsupport.harness import (  # noqa: E402
    request_param_list,
    start_app,
    stop_app,
    tlog_messages,
    write_config,
)
from testsupport.missions import from_rows, upload  # noqa: E402
from testsupport.peer import Peer  # noqa: E402
from testsupport.wait import for_duration, wait_until  # noqa: E402


@dataclass
class Ids:
    """(system, component) of PX4 and of the app. PX4 instance I is system I + 1 (its rcS sets
    MAV_SYS_ID), and the app takes the autopilot's system id: with instance 0 taken (another
    PX4 on the other test worker) every message for system 1 went unanswered."""

    system: int = 1

    @property
    def ap(self) -> tuple[int, int]:
        return (self.system, 1)

    @property
    def app(self) -> tuple[int, int]:
        return (self.system, 191)


IDS = Ids()
ATT_RATE_HZ = 20.0  # not PX4's 50 Hz default: the rate must be the one the app asks for
#: (port PX4 listens on, base) of the links PX4 opens for instance I: each + I must be free
PX4_PORTS = (18570, 14580, 14540, 14280, 13030, 19450)
APP_EXTRA = f"""
[mavlink]
attitude_rate_hz = {ATT_RATE_HZ}
"""
MODULE_T0 = time.monotonic()


def _instance() -> int:
    for i in range(10):
        if all(port_free(p + i, socket.SOCK_DGRAM, "0.0.0.0") for p in PX4_PORTS):
            return i
    pytest.skip("no free PX4 instance ports (18570+I, 14580+I, 14540+I, ... for I = 0..9)")


@dataclass
class Px4:
    workdir: Path
    instance: int
    pid: int = 0

    def start(self) -> None:
        out = subprocess.run([RUN_SIH, str(self.workdir), "sihsim_quadx", str(self.instance)],
                             capture_output=True, text=True, timeout=20, check=True)
        self.pid = int(out.stdout.split()[-1])

    def alive(self) -> bool:
        try:
            os.kill(self.pid, 0)
        except ProcessLookupError:
            return False
        # a zombie would still answer; run-sih's nohup child is reparented to init
        stat = Path(f"/proc/{self.pid}/stat")
        return stat.exists() and stat.read_text().split()[2] != "Z"

    def stop(self, sig: int = signal.SIGTERM) -> None:
        if not self.pid or not self.alive():
            return
        os.kill(self.pid, sig)
        if not self._gone_within(10.0):
            os.kill(self.pid, signal.SIGKILL)
            self._gone_within(5.0)

    def _gone_within(self, timeout_s: float) -> bool:
        for _ in for_duration(timeout_s):
            if not self.alive():
                return True
            time.sleep(0.1)
        return not self.alive()


@dataclass
class Setup:
    px4: Px4
    gcs: Peer
    app: subprocess.Popen[str]
    work: Path
    log_dir: Path
    home: tuple[int, int] = (0, 0)
    notes: dict[str, Any] = field(default_factory=dict)


def _from(msg: Any, ids: tuple[int, int]) -> bool:
    return (msg.get_srcSystem(), msg.get_srcComponent()) == ids


def px4_system_id(instance: int) -> int:
    """PX4 SITL instance I is MAVLink system I + 1 (its rcS: ``MAV_SYS_ID $((px4_instance+1))``)."""
    return instance + 1


def _gcs(instance: int) -> Peer:
    # udpout: the GCS talks first (its heartbeat), so PX4's Normal link answers this socket
    return Peer(mavutil.mavlink_connection(f"udpout:127.0.0.1:{18570 + instance}",
                                          source_system=255, source_component=190,
                                          dialect="ardupilotmega"),
               app_ids=(px4_system_id(instance), 191))


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Setup]:
    work = tmp_path_factory.mktemp("px4")
    px4 = Px4(work / "px4", _instance())
    IDS.system = px4_system_id(px4.instance)
    app: subprocess.Popen[str] | None = None
    try:
        px4.start()
        gcs = _gcs(px4.instance)
        gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and _from(m, IDS.ap), 30.0,
                 "PX4's HEARTBEAT on the GCS link")
        pos = gcs.wait(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and _from(m, IDS.ap),
                       20.0, "PX4's GLOBAL_POSITION_INT")
        log_dir = work / "logs"
        # the app listens where PX4's Onboard link sends (14540 + I) and answers its sender
        cfg = write_config(work, f"udpin:127.0.0.1:{14540 + px4.instance}", APP_EXTRA)
        app = start_app(cfg, work)
        gcs.wait_text("Arm ready", 60.0)
        # a slow start-up can outlast LINK_TIMEOUT before PX4 is first heard: that failsafe
        # clears recovery_s after the first heartbeat
        gcs.wait_status(mav.MAV_STATE_ACTIVE, 15.0)
        yield Setup(px4, gcs, app, work, log_dir, home=(pos.lat, pos.lon))
    finally:
        stop_app(app)
        px4.stop()
        print(f"\ntest_px4_sitl: module wall time {time.monotonic() - MODULE_T0:.1f} s")


def test_the_apps_heartbeat_and_telemetry_reach_the_gcs_through_px4(setup: Setup) -> None:
    g = setup.gcs
    hb = g.wait(lambda m: m.get_type() == "HEARTBEAT" and _from(m, IDS.app), 10.0,
                "the app's HEARTBEAT at the GCS")
    assert hb.type == mav.MAV_TYPE_ONBOARD_CONTROLLER
    assert hb.system_status == mav.MAV_STATE_ACTIVE
    g.wait(lambda m: m.get_type() == "NAMED_VALUE_FLOAT" and _from(m, IDS.app)
           and m.name == "ARM_THETA", 10.0, "NAMED_VALUE_FLOAT ARM_THETA")
    g.wait(lambda m: m.get_type() == "DEBUG_VECT" and _from(m, IDS.app)
           and m.name == "ARM_FORCE", 10.0, "DEBUG_VECT ARM_FORCE")


def test_a_command_to_191_is_answered_by_the_app_and_not_by_px4(setup: Setup) -> None:
    g = setup.gcs
    first = g.mark()
    g.command(CMD_ARM_SET_CONFIGURATION, 20.0, 0.0, 1.0)
    ack = g.wait(lambda m: m.get_type() == "COMMAND_ACK" and _from(m, IDS.app)
                 and m.command == CMD_ARM_SET_CONFIGURATION, 10.0, "the app's COMMAND_ACK")
    assert ack.result in (mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_IN_PROGRESS)
    assert (ack.target_system, ack.target_component) == (255, 190)
    g.wait_value("ARM_THETA", lambda v: abs(v - 20.0) < 3.0, 15.0)
    g.pump(1.0)
    px4_acks = [m for m in g.seen[first:] if m.get_type() == "COMMAND_ACK"
                and not _from(m, IDS.app) and m.command == CMD_ARM_SET_CONFIGURATION]
    assert px4_acks == [], "PX4 answered a command meant for component 191"


def test_the_parameter_protocol_works_for_191_through_px4(setup: Setup) -> None:
    g = setup.gcs
    # PX4's forwarding drops messages (a fresh-clone run lost a lone PARAM_REQUEST_READ or
    # its answer; 13 of a burst of 16 PARAM_VALUEs came through here): a GCS (QGC, MAVSDK)
    # asks again, and so does this test
    pv = g.ask(lambda: g.conn.mav.param_request_read_send(*IDS.app, b"ARM_THETA_MAX", -1),
               lambda m: m.get_type() == "PARAM_VALUE" and _from(m, IDS.app)
               and m.param_id == "ARM_THETA_MAX", 15.0, "PARAM_VALUE ARM_THETA_MAX")
    count = int(pv.param_count)
    assert count >= 10
    g.ask(lambda: g.conn.mav.param_set_send(*IDS.app, b"PERCH_TIMEOUT", 45.0,
                                            mav.MAV_PARAM_TYPE_REAL32),
          lambda m: m.get_type() == "PARAM_VALUE" and _from(m, IDS.app)
          and m.param_id == "PERCH_TIMEOUT" and abs(m.param_value - 45.0) < 1e-3, 15.0,
          "PARAM_VALUE PERCH_TIMEOUT = 45 after PARAM_SET")
    # the missing indices of the list, likewise
    got = request_param_list(g, IDS.app, count)
    setup.notes["params_first_pass"] = (got.first_pass, count)
    assert len(got.values) == count, f"PARAM_REQUEST_LIST + reads: {len(got.values)} of {count}"
    assert not any(m.get_type() == "PARAM_VALUE" and _from(m, IDS.ap)
                   and m.param_id == "ARM_THETA_MAX" for m in g.seen), "PX4 answered for 191"


def test_attitude_quaternion_reaches_the_app_at_the_rate_it_asks_for(setup: Setup) -> None:
    setup.gcs.pump(2.0)  # the app's tlog flushes meanwhile
    att = [m for m in tlog_messages(setup.log_dir, "ATTITUDE_QUATERNION")
           if _from(m, IDS.ap)]
    assert len(att) > 50, "the app's link received ATTITUDE_QUATERNION"
    last = att[-1]._timestamp
    window = [m for m in att if last - 5.0 <= m._timestamp <= last]
    rate = (len(window) - 1) / (window[-1]._timestamp - window[0]._timestamp)
    setup.notes["attitude_rate_hz"] = rate
    # honoured: near the rate asked, far below the Onboard link's 50 Hz default. Not within
    # 20 %: a clean-clone run measured 14.5 Hz (PX4 thins its streams when its loop or the
    # link falls behind); the figure itself is in the module's notes, not an assert
    assert 0.5 * ATT_RATE_HZ <= rate <= 1.25 * ATT_RATE_HZ, f"{rate:.1f} Hz, asked {ATT_RATE_HZ}"


# ---------------------------------------------------------------------------- the mission
def _offset(home: tuple[int, int], north_m: float, east_m: float) -> tuple[int, int]:
    lat, lon = home
    return (int(lat + north_m / 111_111.0 * 1e7),
            int(lon + east_m / (111_111.0 * math.cos(math.radians(lat / 1e7))) * 1e7))


def px4_payload_mission(home: tuple[int, int]) -> list[tuple[Any, ...]]:
    """Take off, set the arm (DO_SET_ACTUATOR), fly, grab (DO_GRIPPER), fly, release, land."""
    rel = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    nan = float("nan")
    here, a, b = _offset(home, 0, 0), _offset(home, 12, 0), _offset(home, 12, 12)
    return [
        (mav.MAV_CMD_NAV_TAKEOFF, rel, 0, 0, 0, nan, *here, 5.0),  # 0
        (mav.MAV_CMD_DO_SET_ACTUATOR, 2, 0.3, 0.0, nan, nan, 0, 0, 0.0),  # 1: θ = 0.3 θ_max
        (mav.MAV_CMD_NAV_WAYPOINT, rel, 0, 0, 0, nan, *a, 5.0),  # 2
        (mav.MAV_CMD_DO_GRIPPER, 2, 1, 1, 0, 0, 0, 0, 0.0),  # 3: grab = perch start
        (mav.MAV_CMD_NAV_WAYPOINT, rel, 4, 0, 0, nan, *b, 5.0),  # 4: hold 4 s there
        (mav.MAV_CMD_DO_GRIPPER, 2, 1, 0, 0, 0, 0, 0, 0.0),  # 5: release
        (mav.MAV_CMD_NAV_LAND, rel, 0, 0, 0, nan, *b, 0.0),  # 6
    ]


def arm_px4(g: Peer, timeout_s: float = 60.0) -> None:
    """Arm PX4, again until it accepts: it denies arming until its pre-flight checks pass
    (estimator and GPS settled), which on a busy machine takes longer than the first HEARTBEAT
    and position suggest; a denied arm left the whole mission unflown."""
    result = None
    for _ in for_duration(timeout_s):
        g.conn.mav.command_long_send(*IDS.ap, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0,
                                     0, 0, 0, 0)
        ack = g.wait(lambda m: m.get_type() == "COMMAND_ACK" and _from(m, IDS.ap)
                     and m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM, 5.0, "PX4 ACKs arming")
        result = int(ack.result)
        if result == mav.MAV_RESULT_ACCEPTED:
            return
        g.pump(1.0)
    texts = [m.text for m in g.seen if m.get_type() == "STATUSTEXT" and _from(m, IDS.ap)]
    raise AssertionError(f"PX4 did not arm in {timeout_s:g} s (last result {result}); "
                         f"its texts: {texts[-8:]}")


def _latest(g: Peer, upto: int, kind: str, ids: tuple[int, int]) -> Any:
    return next((m for m in reversed(g.seen[:upto]) if m.get_type() == kind and _from(m, ids)),
                None)


def test_a_px4_mission_with_payload_items_makes_the_arm_act_in_flight(setup: Setup) -> None:
    g = setup.gcs
    t0 = time.monotonic()
    before = [m.text for m in g.seen if m.get_type() == "STATUSTEXT" and _from(m, IDS.app)]
    assert sum("Mission: 0 items downloaded" in t for t in before) <= 1, before
    first = g.mark()
    assert upload(g, from_rows(px4_payload_mission(setup.home)), target=IDS.ap,
                  timeout_s=15.0) == mav.MAV_MISSION_ACCEPTED
    g.wait_text("Mission: 7 items downloaded", 10.0, since=first)
    arm_px4(g)
    # AUTO.MISSION: base mode custom, main mode 4 (AUTO), sub mode 4 (MISSION)
    g.conn.mav.command_long_send(*IDS.ap, mav.MAV_CMD_DO_SET_MODE, 0, 1 | 128, 4, 4, 0, 0,
                                 0, 0)
    mode_ack = g.wait(lambda m: m.get_type() == "COMMAND_ACK" and _from(m, IDS.ap)
                      and m.command == mav.MAV_CMD_DO_SET_MODE, 5.0, "PX4 ACKs AUTO.MISSION")
    assert mode_ack.result == mav.MAV_RESULT_ACCEPTED, f"AUTO.MISSION refused: {mode_ack}"
    actuator = g.wait_text("Mission item 1: set configuration", 40.0, since=first)
    i_act = g.seen.index(actuator)
    g.wait_value("ARM_THETA", lambda v: abs(v - 27.0) < 3.0, 10.0)
    grab = g.wait_text("Mission item 3: perch", 40.0, since=i_act)
    i_grab = g.seen.index(grab)
    g.wait_value("ARM_STATE", lambda v: v != PerchState.IDLE, 10.0)
    release = g.wait_text("Mission item 5: perch", 40.0, since=i_grab)
    i_rel = g.seen.index(release)
    g.wait(lambda m: m.get_type() == "STATUSTEXT" and _from(m, IDS.ap)
           and "landed" in m.text.lower(), 40.0, "PX4: mission finished, landed")
    setup.notes["mission_s"] = time.monotonic() - t0
    # each item ran when PX4 reached it, not as the NAV item before it started (ArduPilot's
    # rule, ~6 s early here): the next MISSION_CURRENT PX4 sent is on that item or beyond it
    for i_text, item_seq in ((i_act, 1), (i_grab, 3), (i_rel, 5)):
        after = next(m for m in g.seen[i_text:] if m.get_type() == "MISSION_CURRENT"
                     and _from(m, IDS.ap))
        assert after.seq >= item_seq, f"item {item_seq} ran while PX4 was on {after.seq}"
        pos = _latest(g, i_text, "GLOBAL_POSITION_INT", IDS.ap)
        assert pos is not None and pos.relative_alt > 3000, "the vehicle was flying"
    texts = [m.text for m in g.seen[first:] if m.get_type() == "STATUSTEXT"
             and _from(m, IDS.app)]
    for n in (1, 3, 5):
        assert sum(t.startswith(f"Mission item {n}:") for t in texts) == 1, texts
    assert setup.app.poll() is None


# ---------------------------------------------------------------------------- last: kill PX4
def test_heartbeat_lost_failsafe_when_px4_dies_and_recovery_when_it_returns(
        setup: Setup) -> None:
    err = setup.work / "app.err"
    setup.px4.stop(signal.SIGKILL)
    wait_until(lambda: "Failsafe heartbeat_lost" in err.read_text(), 15.0,
               lambda: f"'Failsafe heartbeat_lost' in app.err: {err.read_text()[-2000:]}",
               poll_s=0.2)
    setup.px4.start()  # same workdir, instance and ports
    g = _gcs(setup.px4.instance)  # a new GCS socket: the restarted PX4 takes the first sender
    setup.gcs.conn.close()
    setup.gcs = g
    g.wait(lambda m: m.get_type() == "HEARTBEAT" and _from(m, IDS.ap), 30.0,
           "the restarted PX4's HEARTBEAT")
    g.wait(lambda m: m.get_type() == "HEARTBEAT" and _from(m, IDS.app), 15.0,
           "the app's HEARTBEAT through the restarted PX4")
    g.wait_text("Failsafe heartbeat_lost cleared", 20.0)
    g.wait_status(mav.MAV_STATE_ACTIVE, 10.0)
    assert setup.app.poll() is None
