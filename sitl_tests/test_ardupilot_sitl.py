"""The app against a real ArduPilot SITL (ArduCopter) over TCP: GCS on SERIAL0 (5760 + 10·I),
the app (emulated servos and IMU) on SERIAL1 (5762 + 10·I).

Runs only when ``ARDUPILOT_SITL_BIN`` names an ``arducopter`` SITL binary; skips otherwise.
Nothing of ArduPilot is in this repository: the binary comes from the environment; the
parameter file below is ours. Written against AUTOPILOTS.md:

- SITL waits for a client on SERIAL0 before SERIAL1 even opens: the GCS connects first (and
  sends its heartbeat, or the companion's broadcasts are not routed to it);
- stream rates are 0 on every link: the app must request ATTITUDE_QUATERNION and
  MISSION_CURRENT itself (we check its tlog received them); the GCS requests what it watches;
- USER commands are rejected in missions; DO_SEND_SCRIPT_MESSAGE, NAV_SCRIPT_TIME and
  DO_GRIPPER are accepted, and DO items never reach the companion as COMMAND_LONG: the app
  follows the mission it downloaded and MISSION_CURRENT (set here with MISSION_SET_CURRENT,
  which works disarmed);
- a command to (1, 191) is forwarded only to the companion, which ACKs it.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

SITL_BIN = os.environ.get("ARDUPILOT_SITL_BIN", "")
if not SITL_BIN:
    pytest.skip("ARDUPILOT_SITL_BIN is not set: no ArduPilot SITL (ArduCopter) binary to run "
                "the app against; set it to the path of an arducopter SITL build to run these "
                "tests", allow_module_level=True)
if not (Path(SITL_BIN).is_file() and os.access(SITL_BIN, os.X_OK)):
    pytest.skip(f"ARDUPILOT_SITL_BIN={SITL_BIN!r} is not an executable file",
                allow_module_level=True)

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

from sitl_tests.harness import BASE_CONFIG, Gcs, app_env  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
APP = (1, 191)
AUTOPILOT = (1, 1)
ARM_SET_CONFIGURATION = 31010
ARM_PERCH = 31012
MAV_CMD_DO_SEND_SCRIPT_MESSAGE = 217
MAV_CMD_NAV_SCRIPT_TIME = 42702
HOME = (-35.363261, 149.165230, 584.0, 353.0)  # lat, lon, alt m, heading deg

#: Ours, not ArduPilot's: a quad frame and logging while disarmed (NVAL records).
SITL_PARAMS = """FRAME_CLASS 1
FRAME_TYPE 1
LOG_DISARMED 1
SERIAL1_PROTOCOL 2
"""


def _free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _instance() -> int:
    for i in range(10):
        if all(_free(5760 + 10 * i + k) for k in (0, 2, 3)):
            return i
    pytest.skip("no free SITL instance ports (5760+10·I .. 5763+10·I, I = 0..9)")


@dataclass
class Sitl:
    proc: subprocess.Popen[bytes]
    instance: int
    workdir: Path

    @property
    def gcs_port(self) -> int:
        return 5760 + 10 * self.instance

    @property
    def companion_port(self) -> int:
        return 5762 + 10 * self.instance


@dataclass
class Setup:
    sitl: Sitl
    gcs: Gcs
    app: subprocess.Popen[str]
    log_dir: Path


def _wait(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout_s:g} s: {what}")


def _connect_gcs(sitl: Sitl, timeout_s: float = 30.0) -> Gcs:
    port = sitl.gcs_port
    end = time.monotonic() + timeout_s
    while True:
        if sitl.proc.poll() is not None:
            raise AssertionError(f"SITL exited with code {sitl.proc.returncode} before "
                                 f"listening; see {sitl.workdir / 'sitl.out'}")
        if _free(port):
            if time.monotonic() > end:
                raise AssertionError(f"SITL never listened on {port}")
            time.sleep(0.2)
            continue
        try:
            conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255,
                                              source_component=190, dialect="ardupilotmega",
                                              autoreconnect=True)
            return Gcs(conn)
        except OSError:
            if time.monotonic() > end:
                raise
            time.sleep(0.2)


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Setup]:
    work = tmp_path_factory.mktemp("sitl")
    inst = _instance()
    (work / "ours.parm").write_text(SITL_PARAMS)
    sitl_proc = subprocess.Popen(
        [SITL_BIN, "--model", "quad", "--speedup", "1", "--instance", str(inst),
         "--home", ",".join(str(v) for v in HOME), "--defaults", str(work / "ours.parm")],
        cwd=work, stdout=(work / "sitl.out").open("wb"), stderr=subprocess.STDOUT)
    sitl = Sitl(sitl_proc, inst, work)
    app: subprocess.Popen[str] | None = None
    try:
        gcs = _connect_gcs(sitl)  # first: SITL waits for SERIAL0 before SERIAL1
        gcs.wait(lambda msg: msg.get_type() == "HEARTBEAT"
                 and (msg.get_srcSystem(), msg.get_srcComponent()) == AUTOPILOT, 60.0,
                 "the autopilot's HEARTBEAT on 5760")
        _wait(lambda: not _free(sitl.companion_port), 30.0, "SERIAL1 (companion) listening")
        log_dir = work / "logs"
        cfg = work / "app.toml"
        cfg.write_text(BASE_CONFIG.format(connection=f"tcp:127.0.0.1:{sitl.companion_port}",
                                          log_dir=log_dir))
        app = subprocess.Popen([sys.executable, "-m", "payload_app", "run", "--config",
                                str(cfg), "--log-level", "INFO"], cwd=REPO, env=app_env(work),
                               stdout=subprocess.DEVNULL,
                               stderr=(work / "app.err").open("w"), text=True)
        gcs.wait_text("Arm ready", 60.0)
        # the GCS watches the vehicle's attitude too (stream rates are 0 until asked)
        gcs.conn.mav.command_long_send(*AUTOPILOT, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                       mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 100_000,
                                       0, 0, 0, 0, 0)
        yield Setup(sitl, gcs, app, log_dir)
    finally:
        if app is not None and app.poll() is None:
            app.send_signal(signal.SIGTERM)
            try:
                app.wait(20)
            except subprocess.TimeoutExpired:
                app.kill()
                app.wait(5)
        sitl_proc.terminate()
        try:
            sitl_proc.wait(10)
        except subprocess.TimeoutExpired:
            sitl_proc.kill()
            sitl_proc.wait(5)


def _from(msg: Any, ids: tuple[int, int]) -> bool:
    return (msg.get_srcSystem(), msg.get_srcComponent()) == ids


def test_the_apps_heartbeat_and_telemetry_are_routed_to_the_gcs(setup: Setup) -> None:
    g = setup.gcs
    hb = g.wait(lambda msg: msg.get_type() == "HEARTBEAT" and _from(msg, APP), 10.0,
                "the app's HEARTBEAT at the GCS")
    assert hb.type == mav.MAV_TYPE_ONBOARD_CONTROLLER
    assert hb.autopilot == mav.MAV_AUTOPILOT_INVALID
    g.wait(lambda msg: msg.get_type() == "NAMED_VALUE_FLOAT" and _from(msg, APP)
           and msg.name == "ARM_THETA", 10.0, "NAMED_VALUE_FLOAT ARM_THETA")
    g.wait(lambda msg: msg.get_type() == "DEBUG_VECT" and _from(msg, APP)
           and msg.name == "ARM_FORCE", 10.0, "DEBUG_VECT ARM_FORCE")


def test_a_gcs_command_is_routed_to_the_app_and_acknowledged_by_it(setup: Setup) -> None:
    g = setup.gcs
    g.command(ARM_SET_CONFIGURATION, 30.0, 0.0, 1.0)
    ack = g.wait(lambda msg: msg.get_type() == "COMMAND_ACK" and _from(msg, APP)
                 and msg.command == ARM_SET_CONFIGURATION, 10.0, "the app's COMMAND_ACK")
    assert ack.result in (mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_IN_PROGRESS)
    g.wait_value("ARM_THETA", lambda v: abs(v - 30.0) < 3.0, 15.0)


def test_attitude_quaternion_is_requested_and_consumed(setup: Setup) -> None:
    from pymavlink import mavutil as mu

    g = setup.gcs
    att = g.wait(lambda msg: msg.get_type() == "ATTITUDE_QUATERNION" and _from(msg, AUTOPILOT),
                 10.0, "ATTITUDE_QUATERNION at the GCS")
    yaw_vehicle = math.atan2(2 * (att.q1 * att.q4 + att.q2 * att.q3),
                             1 - 2 * (att.q3 ** 2 + att.q4 ** 2))
    g.pump(2.0)  # the app's logs flush (the GCS keeps its heartbeat going meanwhile)
    tlogs = sorted(setup.log_dir.glob("*mavlink*.tlog"))
    assert tlogs, f"no tlog in {setup.log_dir}"
    seen = 0
    for path in tlogs:
        log = mu.mavlink_connection(str(path), dialect="ardupilotmega")
        while True:
            msg = log.recv_match(type="ATTITUDE_QUATERNION")
            if msg is None:
                break
            seen += _from(msg, AUTOPILOT)
    assert seen > 20, "the app's link received (so requested) ATTITUDE_QUATERNION"
    samples = sorted(setup.log_dir.glob("*samples*.csv"))
    assert samples
    last = samples[-1].read_text().strip().splitlines()[-1].split(",")
    header = samples[-1].read_text().splitlines()[0].split(",")
    col = {name: i for i, name in enumerate(header)}
    w, x, y, z = (float(last[col[f"q_world_base_{c}"]]) for c in "wxyz")
    yaw_base = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    err = math.remainder(yaw_base - yaw_vehicle, 2 * math.pi)
    assert abs(err) < math.radians(10), "the app's base attitude follows the vehicle's yaw"


def _text_since(g: Gcs, first: int, needle: str, timeout_s: float) -> None:
    """A STATUSTEXT from the app containing ``needle`` received since message ``first`` (it
    may already have arrived while something else was being waited for)."""
    if any(m.get_type() == "STATUSTEXT" and _from(m, APP) and needle in m.text
           for m in g.seen[first:]):
        return
    g.wait_text(needle, timeout_s)


def _upload_mission(g: Gcs, items: list[tuple[int, float, float, float, float]]) -> int:
    """Mission protocol (MISSION_ITEM_INT); returns the MISSION_ACK type."""
    g.conn.mav.mission_count_send(*AUTOPILOT, len(items) + 1, 0)
    lat, lon = int(HOME[0] * 1e7), int(HOME[1] * 1e7)
    all_items = [(16, 0.0, 0.0, 0.0, 0.0), *items]  # 0 = home
    end = time.monotonic() + 20.0
    while time.monotonic() < end:
        for msg in g.pump(0.1):
            if msg.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST") \
                    and _from(msg, AUTOPILOT):
                cmd, p1, p2, p3, p4 = all_items[msg.seq]
                frame = 0 if msg.seq == 0 else mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
                g.conn.mav.mission_item_int_send(*AUTOPILOT, msg.seq, frame, cmd, 0, 1, p1, p2,
                                                 p3, p4, lat, lon, 10.0, 0)
            elif msg.get_type() == "MISSION_ACK" and _from(msg, AUTOPILOT):
                return int(msg.type)
    raise AssertionError("no MISSION_ACK")


def test_user_commands_are_rejected_in_missions(setup: Setup) -> None:
    ack = _upload_mission(setup.gcs, [(ARM_SET_CONFIGURATION, 30.0, 0.0, 1.0, 0.0)])
    assert ack == mav.MAV_MISSION_UNSUPPORTED


def test_a_mission_with_payload_items_is_followed(setup: Setup) -> None:
    g = setup.gcs
    items = [
        (mav.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, 0.0),  # 1
        (MAV_CMD_DO_SEND_SCRIPT_MESSAGE, ARM_SET_CONFIGURATION, 25.0, 0.0, 1.0),  # 2
        (mav.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, 0.0),  # 3
        (mav.MAV_CMD_DO_GRIPPER, 1.0, 1.0, 0.0, 0.0),  # 4: grab = perch start
        (MAV_CMD_NAV_SCRIPT_TIME, ARM_PERCH, 5.0, 0.3, 0.0),  # 5: perch, hold the mission 5 s
    ]
    first = len(g.seen)
    assert _upload_mission(g, items) == mav.MAV_MISSION_ACCEPTED
    _text_since(g, first, "Mission: 6 items downloaded", 20.0)

    def set_current(seq: int) -> None:  # MISSION_SET_CURRENT: handled by ArduPilot 4.x
        g.conn.mav.mission_set_current_send(*AUTOPILOT, seq)

    first = len(g.seen)
    set_current(1)
    _text_since(g, first, "Mission item 2", 15.0)
    g.wait_value("ARM_THETA", lambda v: abs(v - 25.0) < 3.0, 15.0)
    first = len(g.seen)
    set_current(3)
    _text_since(g, first, "Mission item 4", 15.0)
    g.wait_value("ARM_STATE", lambda v: v != 0.0, 15.0)
    g.command(ARM_PERCH, 0.0)  # abort between the items
    first = len(g.seen)
    set_current(5)
    _text_since(g, first, "Mission item 5", 15.0)
    assert setup.app.poll() is None, "the app is still running"
