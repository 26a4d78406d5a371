"""ArduCopter SITL for the tests: start it in a scratch folder, connect a GCS to SERIAL0, and
the mission protocol seen from that GCS (upload, download), usable against the mocked autopilot
too (same messages, so the two can be compared item by item).

The binary comes from ``ARDUPILOT_SITL_BIN`` (nothing of ArduPilot is in this repository);
:func:`sitl_bin_or_skip` skips the calling module with the reason when it is not usable.
"""

from __future__ import annotations

import os
import socket
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from payload_app.mission_plans import MissionItem
from sitl_tests.harness import Gcs

AUTOPILOT = (1, 1)
HOME = (-35.363261, 149.165230, 584.0, 353.0)  # lat, lon, alt m, heading deg

#: Ours, not ArduPilot's: a quad frame, logging while disarmed, MAVLink 2 on SERIAL1.
SITL_PARAMS = """FRAME_CLASS 1
FRAME_TYPE 1
LOG_DISARMED 1
SERIAL1_PROTOCOL 2
"""


def sitl_bin_or_skip() -> str:
    path = os.environ.get("ARDUPILOT_SITL_BIN", "")
    if not path:
        pytest.skip("ARDUPILOT_SITL_BIN is not set: no ArduPilot SITL (ArduCopter) binary to "
                    "run against; set it to the path of an arducopter SITL build to run these "
                    "tests", allow_module_level=True)
    if not (Path(path).is_file() and os.access(path, os.X_OK)):
        pytest.skip(f"ARDUPILOT_SITL_BIN={path!r} is not an executable file",
                    allow_module_level=True)
    return str(Path(path).resolve())  # SITL runs in its scratch folder: a relative path breaks


def port_free(port: int, kind: int = socket.SOCK_STREAM, host: str = "127.0.0.1") -> bool:
    """True if ``port`` (TCP, or UDP with ``kind=socket.SOCK_DGRAM``) can be bound on ``host``."""
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def free_instance() -> int:
    for i in range(10):
        if all(port_free(5760 + 10 * i + k) for k in (0, 2, 3)):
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

    @property
    def serial2_port(self) -> int:
        """SERIAL2 (MAVLink 2 by default): a second GCS link."""
        return 5763 + 10 * self.instance

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


def start_sitl(binary: str, workdir: Path, *, params: str = SITL_PARAMS,
               defaults: Sequence[Path] = (), speedup: float = 1.0) -> Sitl:
    """ArduCopter SITL in ``workdir`` on the first free instance (output in ``sitl.out``)."""
    inst = free_instance()
    (workdir / "ours.parm").write_text(params)
    files = ",".join(str(p) for p in (*defaults, workdir / "ours.parm"))
    proc = subprocess.Popen(
        [binary, "--model", "quad", "--speedup", f"{speedup:g}", "--instance", str(inst),
         "--home", ",".join(str(v) for v in HOME), "--defaults", files],
        cwd=workdir, stdout=(workdir / "sitl.out").open("wb"), stderr=subprocess.STDOUT)
    return Sitl(proc, inst, workdir)


def connect_gcs(sitl: Sitl, timeout_s: float = 30.0) -> Gcs:
    """A GCS (255, 190) on SERIAL0; SITL runs nothing (and opens no other port) before it."""
    port = sitl.gcs_port
    end = time.monotonic() + timeout_s
    while True:
        if sitl.proc.poll() is not None:
            raise AssertionError(f"SITL exited with code {sitl.proc.returncode} before "
                                 f"listening; see {sitl.workdir / 'sitl.out'}")
        if port_free(port):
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


def wait_until(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout_s:g} s: {what}")


def _from(msg: object, ids: tuple[int, int]) -> bool:
    return (msg.get_srcSystem(), msg.get_srcComponent()) == ids  # type: ignore[attr-defined]


def upload(g: Gcs, items: Sequence[MissionItem], *, target: tuple[int, int] = AUTOPILOT,
           timeout_s: float = 20.0) -> int:
    """Upload ``items`` (seq 0 = home) with MISSION_ITEM_INT; returns the MISSION_ACK type.

    An autopilot still starting may answer MAV_MISSION_NO_SPACE (SITL does, for its first
    second or two): that upload is repeated until the timeout.
    """
    end = time.monotonic() + timeout_s
    while True:
        result = _upload_once(g, items, target, end)
        if result != mav.MAV_MISSION_NO_SPACE or time.monotonic() > end:
            return result
        g.pump(0.5)


def _upload_once(g: Gcs, items: Sequence[MissionItem], target: tuple[int, int],
                 end: float) -> int:
    g.conn.mav.mission_count_send(*target, len(items), 0)
    while time.monotonic() < end:
        for msg in g.pump(0.1):
            if not _from(msg, target):
                continue
            if msg.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                it = items[msg.seq]
                g.conn.mav.mission_item_int_send(
                    *target, msg.seq, it.frame, it.command, 0, it.autocontinue, it.param1,
                    it.param2, it.param3, it.param4, it.x, it.y, it.z, 0)
            elif msg.get_type() == "MISSION_ACK":
                return int(msg.type)
    raise AssertionError("no MISSION_ACK")


def download(g: Gcs, *, target: tuple[int, int] = AUTOPILOT,
             timeout_s: float = 5.0) -> list[tuple[MissionItem, int]]:
    """The autopilot's mission as MISSION_ITEM_INT: (item, its ``current`` flag) per seq."""
    g.conn.mav.mission_request_list_send(*target, 0)
    count = g.wait(lambda m: m.get_type() == "MISSION_COUNT" and _from(m, target), timeout_s,
                   "MISSION_COUNT").count
    out = []
    for seq in range(count):
        for attempt in range(3):
            g.conn.mav.mission_request_int_send(*target, seq, 0)
            try:
                m = g.wait(lambda m, s=seq: m.get_type() == "MISSION_ITEM_INT"
                           and _from(m, target) and m.seq == s, timeout_s / 3,
                           f"MISSION_ITEM_INT {seq}")
                break
            except AssertionError:
                if attempt == 2:
                    raise
        out.append((MissionItem.from_message(m), int(m.current)))
    g.conn.mav.mission_ack_send(*target, mav.MAV_MISSION_ACCEPTED, 0)
    return out
