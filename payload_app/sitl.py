"""ArduCopter SITL as the demo's autopilot (``continuum-payload demo --sitl PATH``), and the
same launcher for the SITL tests (``sitl_tests/ardupilot.py``): start SITL in a scratch folder
on the first free instance, a GCS peer on SERIAL0, mission upload and arming in AUTO.

Nothing of ArduPilot is in this package: the binary is the user's (``--sitl PATH``; CI points
the tests at ``../shared/sitl/arducopter``). ArduPilot's own ``copter.parm`` is used as the
defaults when it lies next to the binary. Ports of instance I: TCP 5760 + 10·I (SERIAL0, the
GCS; SITL opens nothing else before a client connects there), 5762 + 10·I (SERIAL1, the
payload), 5763 + 10·I (SERIAL2, free for the user's GCS).
"""

from __future__ import annotations

import os
import socket
import subprocess
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mav

from continuum_payload.errors import PayloadInitError, PayloadTimeoutError
from continuum_payload.waiting import first_within, for_duration
from mavlink_bridge.link import mavutil  # MAVLink 2, set where the product sets it
from payload_app.mission_plans import MissionItem

AUTOPILOT = (1, 1)
GCS_IDS = (255, 190)
HOME = (-35.363261, 149.165230, 584.0, 353.0)  # lat, lon, alt m, heading deg (CMAC)
INSTANCES = 10
COPTER_MODE_AUTO = 3

#: Ours, on top of ArduPilot's copter.parm: a quad frame, logging while disarmed, MAVLink 2 on
#: SERIAL1 (the payload) and SERIAL2 (a user's GCS).
SITL_PARAMS = """FRAME_CLASS 1
FRAME_TYPE 1
LOG_DISARMED 1
SERIAL1_PROTOCOL 2
SERIAL2_PROTOCOL 2
"""
#: arm and take off in AUTO without an RC transmitter
AUTO_WITHOUT_RC = "AUTO_OPTIONS 7\n"


class SitlError(PayloadInitError):
    """SITL could not be started or reached (the message says what to check)."""


class SitlTimeoutError(PayloadTimeoutError):
    """SITL did not do something in time (the message says what, and where its output is)."""


def check_binary(path: str) -> str:
    """``path`` as an absolute executable path (SITL runs in its scratch folder), or
    :class:`SitlError` saying what is wrong."""
    p = Path(path)
    if not p.is_file():
        raise SitlError(f"{path}: no such file (give the path of an ArduCopter SITL binary, "
                        "e.g. ../shared/sitl/arducopter)")
    if not os.access(p, os.X_OK):
        raise SitlError(f"{path}: not executable (chmod +x it)")
    return str(p.resolve())


def port_free(port: int, kind: int = socket.SOCK_STREAM, host: str = "127.0.0.1") -> bool:
    """True if ``port`` (TCP, or UDP with ``kind=socket.SOCK_DGRAM``) can be bound on ``host``."""
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


#: The SITL instances this process may take, ``A-B`` (inclusive); all of 0..9 when unset. Two
#: processes starting SITL at the same moment with disjoint ranges (e.g. two test workers,
#: two demos) cannot both pick the same free instance.
INSTANCES_ENV = "CONTINUUM_SITL_INSTANCES"


def instance_range(spec: str | None = None) -> range:
    """The SITL instances this process may use: ``spec`` (default: the environment's
    CONTINUUM_SITL_INSTANCES, e.g. "5-9"), else 0..INSTANCES-1."""
    spec = (os.environ.get(INSTANCES_ENV, "") if spec is None else spec).strip()
    if not spec:
        return range(INSTANCES)
    try:
        first, last = (int(v) for v in spec.split("-"))
    except ValueError:
        raise SitlError(f"{INSTANCES_ENV}={spec!r}: give a range of SITL instances, e.g. "
                        "0-4") from None
    if not 0 <= first <= last:
        raise SitlError(f"{INSTANCES_ENV}={spec!r}: the range must be A-B with 0 <= A <= B")
    return range(first, last + 1)


def free_instance() -> int:
    """The first SITL instance of :func:`instance_range` whose ports (5760..5763 + 10·I) are
    free."""
    instances = instance_range()
    for i in instances:
        if all(port_free(5760 + 10 * i + k) for k in (0, 2, 3)):
            return i
    raise SitlError(f"no free SITL instance: TCP 5760+10·I .. 5763+10·I are taken for every "
                    f"I in {instances.start}..{instances.stop - 1} (other SITLs running?)")


@dataclass
class Sitl:
    proc: subprocess.Popen[bytes]
    instance: int
    workdir: Path
    command: tuple[str, ...] = ()

    @property
    def gcs_port(self) -> int:
        return 5760 + 10 * self.instance

    @property
    def companion_port(self) -> int:
        return 5762 + 10 * self.instance

    @property
    def user_gcs_port(self) -> int:
        return 5763 + 10 * self.instance

    @property
    def output(self) -> Path:
        return self.workdir / "sitl.out"

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)

    def kill(self) -> None:
        """SIGKILL: the autopilot dies at once, its TCP connections reset."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)

    def restart(self) -> None:
        """The same command again, in the same folder (its eeprom.bin), on the same ports."""
        self.stop()
        self.proc = _popen(self.command, self.workdir, "ab")


def _popen(command: Sequence[str], workdir: Path, mode: str) -> subprocess.Popen[bytes]:
    with (workdir / "sitl.out").open(mode) as out:
        return subprocess.Popen(list(command), cwd=workdir, stdout=out,
                                stderr=subprocess.STDOUT)


def start_sitl(binary: str, workdir: Path, *, params: str = SITL_PARAMS,
               defaults: Sequence[Path] = (), speedup: float = 1.0,
               instance: int | None = None) -> Sitl:
    """ArduCopter SITL in ``workdir`` on ``instance`` or the first free one (its output in
    ``sitl.out``)."""
    inst = free_instance() if instance is None else instance
    (workdir / "ours.parm").write_text(params)
    files = ",".join(str(p) for p in (*defaults, workdir / "ours.parm"))
    command = (binary, "--model", "quad", "--speedup", f"{speedup:g}", "--instance", str(inst),
               "--home", ",".join(str(v) for v in HOME), "--defaults", files)
    return Sitl(_popen(command, workdir, "wb"), inst, workdir, command)


def copter_defaults(binary: str) -> list[Path]:
    """ArduPilot's autotest ``copter.parm`` when it lies next to the binary."""
    parm = Path(binary).resolve().parent / "copter.parm"
    return [parm] if parm.is_file() else []


class MavPeer(Protocol):
    """A MAVLink peer that keeps its heartbeat going while it pumps (:class:`SitlGcs`, the
    tests' ``Peer``)."""

    conn: Any

    def pump(self, duration_s: float = 0.05) -> list[Any]: ...


def _from(msg: Any, ids: tuple[int, int]) -> bool:
    return (msg.get_srcSystem(), msg.get_srcComponent()) == ids


@dataclass
class SitlGcs:
    """A GCS peer (255, 190) on SITL's SERIAL0 that keeps its heartbeat going while it waits,
    and remembers what it received (``seen``)."""

    conn: Any
    seen: deque[Any] = field(default_factory=lambda: deque(maxlen=5000))
    #: called with every message as it arrives (before :meth:`pump` returns its batch)
    listeners: list[Callable[[Any], None]] = field(default_factory=list)
    _next_hb: float = 0.0

    def pump(self, duration_s: float = 0.05) -> list[Any]:
        out = []
        self._heartbeat()
        for left in for_duration(duration_s):
            m = self.conn.recv_match(blocking=True, timeout=min(left, 0.05))
            if m is not None and m.get_type() != "BAD_DATA":
                out.append(m)
                self.seen.append(m)
                for listener in self.listeners:
                    listener(m)
            self._heartbeat()
        return out

    def _heartbeat(self) -> None:
        now = time.monotonic()
        if now >= self._next_hb:
            self._next_hb = now + 1.0
            self.conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                         mav.MAV_STATE_ACTIVE)

    def wait(self, pred: Callable[[Any], bool], timeout_s: float, what: str) -> Any:
        for _ in for_duration(timeout_s):
            for m in self.pump(0.05):
                if pred(m):
                    return m
        raise SitlTimeoutError(f"SITL: no {what} within {timeout_s:g} s")

    def request_streams(self, intervals_us: dict[int, int]) -> None:
        for msgid, interval_us in intervals_us.items():
            self.conn.mav.command_long_send(*AUTOPILOT, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                            msgid, interval_us, 0, 0, 0, 0, 0)

    def close(self) -> None:
        self.conn.close()


def connect_gcs(sitl: Sitl, timeout_s: float = 30.0) -> SitlGcs:
    """A GCS on SERIAL0, connected as soon as SITL listens there."""
    port = sitl.gcs_port

    def connected() -> SitlGcs | None:
        if sitl.proc.poll() is not None:
            raise SitlError(f"SITL exited with code {sitl.proc.returncode} before listening; "
                            f"see {sitl.output}")
        if port_free(port):
            return None
        try:
            return SitlGcs(mavutil.mavlink_connection(
                f"tcp:127.0.0.1:{port}", source_system=GCS_IDS[0], source_component=GCS_IDS[1],
                dialect="ardupilotmega", autoreconnect=True))
        except OSError:  # listening, not accepting yet
            return None

    gcs = first_within(connected, timeout_s, poll_s=0.2)
    if gcs is None:
        raise SitlTimeoutError(f"SITL did not take a GCS on TCP {port} within {timeout_s:g} s; "
                               f"see {sitl.output}")
    return gcs


def wait_companion_port(sitl: Sitl, timeout_s: float = 30.0) -> None:
    """SERIAL1 opens once a GCS is on SERIAL0."""
    def opened_or_ended() -> bool:
        return not port_free(sitl.companion_port) or sitl.proc.poll() is not None

    if not first_within(opened_or_ended, timeout_s, poll_s=0.1) or port_free(
            sitl.companion_port):
        raise SitlTimeoutError(f"SITL's SERIAL1 (TCP {sitl.companion_port}) never opened; "
                               f"see {sitl.output}")


def upload(g: MavPeer, items: Sequence[MissionItem], *, target: tuple[int, int] = AUTOPILOT,
           timeout_s: float = 20.0) -> int:
    """Upload ``items`` (seq 0 = home) with MISSION_ITEM_INT; returns the MISSION_ACK type.

    An autopilot still starting may answer MAV_MISSION_NO_SPACE (SITL does, for its first
    second or two): that upload is repeated until the timeout (``timeout_s`` > 0).
    """
    result = mav.MAV_MISSION_NO_SPACE
    for left in for_duration(timeout_s):
        result = _upload_once(g, items, target, left)
        if result != mav.MAV_MISSION_NO_SPACE:
            break
        g.pump(0.5)
    return result


def _upload_once(g: MavPeer, items: Sequence[MissionItem], target: tuple[int, int],
                 timeout_s: float) -> int:
    g.conn.mav.mission_count_send(*target, len(items), 0)
    for _ in for_duration(timeout_s):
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
    raise SitlTimeoutError("SITL: no MISSION_ACK for the mission upload")


def send_auto_and_arm(g: MavPeer) -> None:
    """Ask for AUTO, then arm (with AUTO_OPTIONS 7 SITL then takes off by itself)."""
    g.conn.mav.command_long_send(*AUTOPILOT, mav.MAV_CMD_DO_SET_MODE, 0,
                                 mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_MODE_AUTO,
                                 0, 0, 0, 0, 0)
    g.conn.mav.command_long_send(*AUTOPILOT, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                 1, 0, 0, 0, 0, 0, 0)

