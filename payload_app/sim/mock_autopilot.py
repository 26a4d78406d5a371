"""A mocked ArduPilot autopilot/router on real sockets, for the demo and end-to-end tests.

It behaves as ``AUTOPILOTS.md`` describes ArduCopter towards a companion component:

- its own HEARTBEAT at 1 Hz (MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA) on every link;
- route learning (sysid, compid) → link from every packet; heartbeats forwarded to every other
  link; addressed messages forwarded only to the link where the target was heard; unaddressed
  messages forwarded to links that have been heard from; RADIO/RADIO_STATUS not forwarded;
  a message its dialect does not define (our ARM_STATUS, COMMAND_CANCEL) is dropped, neither
  forwarded nor learnt from, as ArduCopter SITL does (it cannot check such a packet's CRC;
  sitl_tests/test_ardupilot_routing_sitl.py and tests/app/test_mock_autopilot.py);
- a COMMAND_LONG for another component is forwarded, not answered; addressed to component 0 it
  is forwarded *and* handled (unknown commands ACK'd UNSUPPORTED); for an unheard component it
  is handled locally;
- no streams until asked: MAV_CMD_SET_MESSAGE_INTERVAL per link (ATTITUDE_QUATERNION,
  ATTITUDE, MISSION_CURRENT, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, SYS_STATUS,
  HIGHRES_IMU, SCALED_IMU, RAW_IMU) and MAV_CMD_REQUEST_MESSAGE;
- the mission protocol: uploads (USER commands rejected with MAV_MISSION_UNSUPPORTED), downloads,
  clear, set-current; execution on a timeline (NAV items take ``nav_leg_s`` plus their own
  time), MISSION_CURRENT showing NAV items only, STATUSTEXT "Mission: N Name" per item as it
  starts, MISSION_ITEM_REACHED per NAV item;
- ATTITUDE_QUATERNION (w, x, y, z) from a scripted
  :class:`~payload_app.sim.vehicle_motion.HoverMotion`, and the accelerometer as ArduPilot
  reports it (body FRD specific force, gravity included,
  ``f = R_ned_bodyᵀ·(a − g·e_z)`` from the motion's acceleration): HIGHRES_IMU in m/s² (float,
  ``time_usec`` since boot), SCALED_IMU and RAW_IMU in mG (int16, truncated as ArduPilot's
  ``accel·1000/GRAVITY_MSS`` cast is); gyros from the body rates (rad/s; mrad/s).
  ``highres_imu=False`` is an ArduPilot built without HIGHRES_IMU (≤ 1 MB flash: DENIED).

The scenario API (``cut_link``, ``pause_heartbeats``, ``start_mission``, …) lets
tests and the demo script failures; :meth:`MockAutopilot.send` and
:meth:`MockAutopilot.lose_incoming` script one link's traffic (a message the simulation does not
make by itself, a lossy link), and :attr:`MockAutopilot.received` / :meth:`MockAutopilot.wait_for`
show what came in on each link. Everything runs in one background thread; the public
methods are thread-safe.
"""

from __future__ import annotations

import math
import os
import select
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from estimation.base_accel import specific_force_from_accel_ned
from estimation.frames import quat_wxyz_to_matrix
from estimation.selfload import GRAVITY_M_S2
from mavlink_bridge.mission import is_nav_command
from payload_app.ardupilot_storage import store
from payload_app.mission_plans import MissionItem
from payload_app.sim.autopilot_signing import SIGNING_REFUSED_ARMED, ArduPilotSigning
from payload_app.sim.links import PacketLink, TcpListenLink, open_link
from payload_app.sim.vehicle_motion import HoverMotion, VehicleState

COPTER_MODE_AUTO = 3
COPTER_MODE_GUIDED = 4
COPTER_MODE_LOITER = 5

__all__ = ["MissionItem", "MockAutopilot", "Received", "home_item", "item_name"]

STREAMABLE = {
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mav.MAVLINK_MSG_ID_ATTITUDE,
    mav.MAVLINK_MSG_ID_MISSION_CURRENT,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mav.MAVLINK_MSG_ID_SYS_STATUS,
    mav.MAVLINK_MSG_ID_HOME_POSITION,
    mav.MAVLINK_MSG_ID_HIGHRES_IMU,
    mav.MAVLINK_MSG_ID_SCALED_IMU,
    mav.MAVLINK_MSG_ID_RAW_IMU,
}

#: HIGHRES_IMU.fields_updated: x/y/z acceleration and x/y/z gyro (the mock has no compass or
#: barometer; ArduPilot adds their bits, 0x1c0 and 0x1e00, where it has them)
HIGHRES_IMU_ACCEL_GYRO_FIELDS = 0x3F

_ITEM_NAMES = {
    mav.MAV_CMD_NAV_WAYPOINT: "WP",
    mav.MAV_CMD_NAV_TAKEOFF: "Takeoff",
    mav.MAV_CMD_NAV_LAND: "Land",
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: "RTL",
    mav.MAV_CMD_NAV_LOITER_TIME: "LoitTime",
    mav.MAV_CMD_NAV_DELAY: "Delay",
    mav.MAV_CMD_NAV_SCRIPT_TIME: "NavScriptTime",
    mav.MAV_CMD_DO_SET_SERVO: "SetServo",
    mav.MAV_CMD_DO_SET_RELAY: "SetRelay",
    mav.MAV_CMD_DO_GRIPPER: "Gripper",
    mav.MAV_CMD_DO_WINCH: "Winch",
    mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE: "SendScriptMessage",
    mav.MAV_CMD_DO_CHANGE_SPEED: "ChangeSpeed",
    mav.MAV_CMD_DO_JUMP: "Jump",
}

HOME_LAT_E7 = -353632610  # ArduPilot SITL's default home (CMAC, Canberra)
HOME_LON_E7 = 1491652300
HOME_ALT_MM = 584000


# ArduCopter's flight mode numbers (custom_mode), from the dialect; others are refused.
COPTER_MODES = frozenset(k for k, e in mav.enums["COPTER_MODE"].items()
                         if not e.name.endswith("ENUM_END"))


def _c_uint32(v: float) -> int:
    """A float command param as ArduPilot's ``(uint32_t)param`` yields it on x86 SITL: NaN
    and inf come out as 0 (observed on SITL: SET_MESSAGE_INTERVAL and REQUEST_MESSAGE with
    param1 NaN are ACCEPTED, for HEARTBEAT); a value out of range is an id nobody knows (-1)."""
    if not math.isfinite(v):
        return 0
    return int(v) if 0 <= v < 2.0**32 else -1


def _c_int32(v: float) -> int:
    """``(int32_t)param`` on x86: NaN, inf and out-of-range values give INT32_MIN."""
    if not math.isfinite(v) or not -2.0**31 <= v < 2.0**31:
        return -(2**31)
    return int(v)


def _imu_message(msgid: int, s: VehicleState) -> Any:
    """HIGHRES_IMU, SCALED_IMU or RAW_IMU of the vehicle state ``s``, as ArduPilot encodes
    them (``GCS_MAVLINK::send_highres_imu``/``send_scaled_imu``/``send_raw_imu``)."""
    f = specific_force_from_accel_ned(quat_wxyz_to_matrix(s.q_ned_body_wxyz), s.accel_ned_mps2)
    g = s.rates_body_rad_s
    t_us = int(s.time_s * 1e6)
    if msgid == mav.MAVLINK_MSG_ID_HIGHRES_IMU:
        return mav.MAVLink_highres_imu_message(
            t_us, *(float(v) for v in f), *(float(v) for v in g), 0.0, 0.0, 0.0, 0.0, 0.0,
            0.0, 0.0, HIGHRES_IMU_ACCEL_GYRO_FIELDS, 0)
    acc_mg = [_int16(v * 1000.0 / GRAVITY_M_S2) for v in f]
    gyro_mrad = [_int16(v * 1000.0) for v in g]
    if msgid == mav.MAVLINK_MSG_ID_SCALED_IMU:
        return mav.MAVLink_scaled_imu_message(int(s.time_s * 1000) & 0xFFFFFFFF, *acc_mg,
                                              *gyro_mrad, 0, 0, 0, 0)
    return mav.MAVLink_raw_imu_message(t_us, *acc_mg, *gyro_mrad, 0, 0, 0, 0, 0)


def _int16(v: float) -> int:
    """C's float → int16_t: truncation towards zero (saturated here instead of wrapping)."""
    return max(-32768, min(32767, int(v)))


def item_name(command: int) -> str:
    return _ITEM_NAMES.get(command, f"Cmd{command}")


def home_item() -> MissionItem:
    return MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT, x=HOME_LAT_E7, y=HOME_LON_E7,
                       z=HOME_ALT_MM / 1000.0, frame=mav.MAV_FRAME_GLOBAL)


@dataclass
class _Link:
    name: str
    role: str  # "gcs" or "companion"
    transport: PacketLink
    parser: Any
    sender: Any  # our own packets on this link (its own sequence numbers, as ArduPilot's)
    channel: int  # ArduPilot's MAVLink channel: 0 the first GCS link (SERIAL0), 1 the companion
    cut: bool = False
    heard: bool = False
    streams: dict[int, list[float]] = field(default_factory=dict)  # msgid -> [interval, due]


@dataclass
class _Upload:
    link: str
    src: tuple[int, int]
    count: int
    items: list[MissionItem]
    next_seq: int
    last_request_s: float
    retries: int = 0


@dataclass(frozen=True, slots=True)
class Received:
    """A message the autopilot received: when (monotonic s), on which link, the message."""

    time_s: float
    link: str
    msg: Any


class MockAutopilot:
    """See the module docstring. Use as a context manager or call :meth:`start`/:meth:`stop`.

    Args:
        companion: URL of the companion-side link (``udpin:127.0.0.1:0`` = a free UDP port the
            app connects to with ``udpout:``; ``tcpin:127.0.0.1:0`` = a TCP listener).
        gcs: URLs of GCS-side links (default ``udpout:127.0.0.1:14550``; ``()`` for none).
        system_id: the vehicle's MAVLink system id.
        motion: the scripted vehicle motion (attitude wobble, approach leg).
        nav_leg_s: time a NAV item takes in addition to its own delay/hold time.
        highres_imu: False = an ArduPilot built without HIGHRES_IMU (boards of ≤ 1 MB flash):
            SET_MESSAGE_INTERVAL for it is DENIED, REQUEST_MESSAGE FAILED.
        realtime_priority: run its thread at SCHED_FIFO with this priority (it stands for the
            flight controller's own processor, which a busy companion does not slow down);
            without the privilege (CAP_SYS_NICE) it runs as started and :attr:`realtime` says
            why.
        signing_storage: a file that keeps the signing key and clock across restarts (as
            ArduPilot's storage does); None = the key lasts as long as this object.
    """

    #: seq of the first uploaded item: ArduPilot keeps its home position as item 0
    FIRST_ITEM = 1
    #: custom_mode of the mode that flies the mission
    AUTO_MODE = COPTER_MODE_AUTO
    #: drop what the dialect does not define (ArduPilot); PX4's behaviour is not measured
    DROPS_UNKNOWN_MESSAGES = True
    #: SETUP_SIGNING gives the autopilot a key (ArduPilot); PX4's behaviour is not measured
    TAKES_SIGNING_KEY = True

    def __init__(
        self,
        companion: str = "udpin:127.0.0.1:0",
        gcs: Iterable[str] = ("udpout:127.0.0.1:14550",),
        *,
        system_id: int = 1,
        component_id: int = 1,
        motion: HoverMotion | None = None,
        nav_leg_s: float = 3.0,
        record: int = 20000,
        highres_imu: bool = True,
        realtime_priority: int | None = None,
        signing_storage: Path | None = None,
    ) -> None:
        self.streamable = frozenset(STREAMABLE) if highres_imu else \
            frozenset(STREAMABLE - {mav.MAVLINK_MSG_ID_HIGHRES_IMU})
        self.system_id = system_id
        self.component_id = component_id
        self.motion = motion or HoverMotion()
        self.nav_leg_s = nav_leg_s
        self.realtime_priority = realtime_priority
        #: "" until the thread runs; then "fifo N", "normal" or why SCHED_FIFO was refused
        self.realtime = ""
        self.signing = ArduPilotSigning(signing_storage if self.TAKES_SIGNING_KEY else None)
        self._links: dict[str, _Link] = {}
        self._routes: dict[tuple[int, int], str] = {}
        self._add_link("companion", "companion", companion)
        for i, url in enumerate(gcs):
            self._add_link("gcs" if i == 0 else f"gcs{i}", "gcs", url)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = time.monotonic()
        self._heartbeats = True
        self._streams_paused = False
        self._next_heartbeat = 0.0
        self._mode = COPTER_MODE_GUIDED
        self._armed = False
        self.mission: list[MissionItem] = self._empty_mission()
        self._upload: _Upload | None = None
        self._mission_running = False
        self._mission_complete = False
        self._current = 0
        self._set_current_pending = False
        self._nav_end_s = 0.0
        self.received: deque[Received] = deque(maxlen=record)
        self._received_total = 0
        self._cond = threading.Condition(self._lock)
        self.messages_sent = 0
        self.statustexts: list[str] = []  # every STATUSTEXT we sent (mission progress etc.)
        #: messages a lossy link lost (:meth:`lose_incoming`): never handled, not in received
        self.lost: list[Received] = []
        self._losses: dict[str, tuple[frozenset[str], int]] = {}

    # ------------------------------------------------------------------ lifecycle
    def _add_link(self, name: str, role: str, url: str) -> None:
        transport = open_link(name, url)
        parser = mav.MAVLink(None)
        parser.robust_parsing = True
        sender = mav.MAVLink(None, srcSystem=self.system_id, srcComponent=self.component_id)
        # ArduPilot's channels: SERIAL0 (the first GCS link) 0, SERIAL1 (companion) 1, then on
        channel = 0 if name == "gcs" else 1 if role == "companion" else len(self._links)
        self.signing.attach(parser, sender, channel=channel)
        self._links[name] = _Link(name, role, transport, parser, sender, channel)

    @property
    def companion_port(self) -> int:
        return self._links["companion"].transport.local_port

    @property
    def companion_url(self) -> str:
        """The pymavlink URL the app should use to reach this autopilot."""
        t = self._links["companion"].transport
        scheme = "tcp" if isinstance(t, TcpListenLink) else "udpout"
        return f"{scheme}:127.0.0.1:{t.local_port}"

    def link_port(self, name: str) -> int:
        return self._links[name].transport.local_port

    def start(self) -> MockAutopilot:
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="mock-autopilot", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for link in self._links.values():
            link.transport.close()

    def __enter__(self) -> MockAutopilot:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def now(self) -> float:
        """Seconds since start (the scenario clock)."""
        return time.monotonic() - self._t0

    # ------------------------------------------------------------------ scenario API
    def cut_link(self, name: str = "companion") -> None:
        """Drop everything in and out of a link (a broken cable / radio out of range)."""
        with self._lock:
            self._links[name].cut = True

    def restore_link(self, name: str = "companion") -> None:
        with self._lock:
            self._links[name].cut = False

    def pause_heartbeats(self) -> None:
        """Stop sending our own HEARTBEAT (the autopilot seems dead; forwarding goes on)."""
        with self._lock:
            self._heartbeats = False

    def resume_heartbeats(self) -> None:
        with self._lock:
            self._heartbeats = True
            self._next_heartbeat = 0.0

    def pause_streams(self) -> None:
        """Stop every requested stream (ATTITUDE_QUATERNION etc.); heartbeats go on."""
        with self._lock:
            self._streams_paused = True

    def resume_streams(self) -> None:
        with self._lock:
            self._streams_paused = False

    def stop_stream(self, msgid: int, link: str = "companion") -> None:
        """Stop one requested stream (an autopilot that stops sending one message)."""
        with self._lock:
            self._links[link].streams.pop(msgid, None)

    def set_motion(self, motion: HoverMotion) -> None:
        with self._lock:
            self.motion = motion

    def send(self, msg: Any, link: str = "companion") -> None:
        """Send ``msg`` as the autopilot on one link (its own sequence numbers, signed when
        signing is on): what a scenario needs beyond what the simulation makes by itself, e.g.
        an exact attitude or IMU sample, or a GCS upload's MISSION_ACK a router passed on."""
        with self._lock:
            self._send_link(self._links[link], msg)

    def lose_incoming(self, kinds: Iterable[str], count: int, link: str = "companion") -> None:
        """A lossy link: the next ``count`` messages of these types (``"MISSION_REQUEST_LIST"``
        …) that arrive on ``link`` are lost, never handled; each goes to :attr:`lost`."""
        with self._lock:
            self._losses[link] = (frozenset(kinds), count)

    # ------------------------------------------------------------------ the autopilot's storage
    def _empty_mission(self) -> list[MissionItem]:
        """What the vehicle holds with no mission: ArduPilot its home item."""
        return [home_item()]

    def _store(self, item: MissionItem) -> MissionItem | int:
        """An uploaded item as the autopilot stores it, or the MAV_MISSION_RESULT refusing it
        (ArduPilot: :func:`~payload_app.ardupilot_storage.store`)."""
        return store(item)

    def _in_auto(self) -> bool:
        return self._mode == self.AUTO_MODE

    def _has_mission(self) -> bool:
        return len(self.mission) > self.FIRST_ITEM

    def _mission_total(self) -> int:
        """MISSION_CURRENT.total: ArduPilot's excludes home (item 0)."""
        return len(self.mission) - self.FIRST_ITEM

    def load_mission(self, items: Iterable[MissionItem]) -> None:
        """Replace the mission directly (as if a GCS uploaded it: each item goes through the
        autopilot's storage, :meth:`_store`; ArduPilot's home item 0 is added). An item the
        autopilot would refuse raises ValueError."""
        stored: list[MissionItem] = []
        for i, it in enumerate(items, start=self.FIRST_ITEM):
            st = self._store(it)
            if isinstance(st, int):
                raise ValueError(f"mission item {i} (command {it.command}) refused by "
                                 f"the autopilot's storage: MAV_MISSION_RESULT {st}")
            stored.append(st)
        with self._lock:
            self.mission = [*self._empty_mission(), *stored]
            self._mission_running = False
            self._mission_complete = False
            self._current = 0

    def start_mission(self) -> None:
        """Arm, switch to AUTO and start the mission at item 1."""
        with self._lock:
            self._armed = True
            self._start_mission_locked()

    def statustext(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        with self._lock:
            self._send_statustext(text, severity)

    @property
    def current_seq(self) -> int:
        with self._lock:
            return self._current

    @property
    def mode(self) -> int:
        return self._mode

    @property
    def mission_complete(self) -> bool:
        """The mission ran to its last item ("Mission complete" was said)."""
        with self._lock:
            return self._mission_complete

    def wait_for(
        self,
        predicate: Callable[[Received], bool],
        timeout_s: float,
        *,
        since_s: float | None = None,
    ) -> Received | None:
        """Wait until a received message satisfies ``predicate`` (or the timeout passes).

        ``since_s`` (monotonic) ignores older messages; default: any message still recorded.
        """
        deadline = time.monotonic() + timeout_s
        seen = 0  # total count of messages already checked
        with self._cond:
            while True:
                first = self._received_total - len(self.received)
                start = max(seen, first)
                for i in range(start - first, len(self.received)):
                    r = self.received[i]
                    if since_s is not None and r.time_s < since_s:
                        continue
                    if predicate(r):
                        return r
                seen = self._received_total
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(min(remaining, 0.05))

    def heard(self, sysid: int, compid: int) -> bool:
        with self._lock:
            return (sysid, compid) in self._routes

    # ------------------------------------------------------------------ loop
    def _run(self) -> None:
        self.realtime = "normal"
        if self.realtime_priority is not None:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.realtime_priority))
                self.realtime = f"fifo {self.realtime_priority}"
            except OSError as exc:  # no CAP_SYS_NICE: as started
                self.realtime = f"normal (SCHED_FIFO refused: {exc})"
        while not self._stop.is_set():
            socks = [s for link in self._links.values() for s in link.transport.sockets()]
            try:
                select.select(socks, [], [], 0.004)
            except (OSError, ValueError):
                time.sleep(0.004)
            with self._lock:
                for link in self._links.values():
                    for chunk in link.transport.poll():
                        if link.cut:
                            continue
                        self._receive_bytes(link, chunk)
                self._periodic(self.now())

    def _receive_bytes(self, link: _Link, chunk: bytes) -> None:
        try:
            msgs = link.parser.parse_buffer(chunk) or []
        except Exception:  # pymavlink raises bare exceptions on some garbage
            link.parser.buf = bytearray()
            link.parser.buf_index = 0
            return
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                continue
            self._handle(link, m)

    def _periodic(self, t: float) -> None:
        if self._heartbeats and t >= self._next_heartbeat:
            self._next_heartbeat = t + 1.0
            self._broadcast(self._heartbeat_msg())
        self._mission_tick(t)
        self._upload_tick(t)
        self.signing.tick()
        for link in self._links.values():
            if self._streams_paused:
                break
            for msgid, slot in link.streams.items():
                interval, due = slot
                if t >= due:
                    slot[1] = due + interval if t - due < interval else t + interval
                    m = self._make_stream_msg(msgid, t)
                    if m is not None:
                        self._send_link(link, m)

    # ------------------------------------------------------------------ sending
    def _send_link(self, link: _Link, msg: Any) -> None:
        if link.cut:
            return
        link.transport.send(self.signing.pack(msg, link.sender, link.channel))
        self.messages_sent += 1

    def _broadcast(self, msg: Any) -> None:
        for link in self._links.values():
            if not link.cut:
                link.transport.send(self.signing.pack(msg, link.sender, link.channel))
        self.messages_sent += 1

    def _send_statustext(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        self.statustexts.append(text)
        self._broadcast(mav.MAVLink_statustext_message(severity, text.encode()[:50]))

    def _heartbeat_msg(self) -> Any:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self._armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        status = mav.MAV_STATE_ACTIVE if self._armed else mav.MAV_STATE_STANDBY
        return mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self._mode, status, 3)

    def _make_stream_msg(self, msgid: int, t: float) -> Any:
        boot_ms = int(t * 1000) & 0xFFFFFFFF
        if msgid in (mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mav.MAVLINK_MSG_ID_ATTITUDE):
            s = self.motion.state(t)
            if msgid == mav.MAVLINK_MSG_ID_ATTITUDE:
                r, p, y = s.roll_pitch_yaw_rad
                return mav.MAVLink_attitude_message(boot_ms, r, p, y, *s.rates_body_rad_s)
            w, x, yq, z = (float(v) for v in s.q_ned_body_wxyz)
            return mav.MAVLink_attitude_quaternion_message(
                boot_ms, w, x, yq, z, *(float(v) for v in s.rates_body_rad_s), [0.0] * 4)
        if msgid == mav.MAVLINK_MSG_ID_MISSION_CURRENT:
            if self._set_current_pending and not self._mission_running:
                self._set_current_pending = False
            elif not self._mission_running and \
                    self.FIRST_ITEM <= self._current < len(self.mission) and \
                    not is_nav_command(self.mission[self._current].command):
                self._current = next((i for i in range(self._current, len(self.mission))
                                      if is_nav_command(self.mission[i].command)),
                                     self._current)
            state = (mav.MISSION_STATE_COMPLETE if self._mission_complete else
                     mav.MISSION_STATE_ACTIVE if self._mission_running else
                     mav.MISSION_STATE_NO_MISSION if not self._has_mission() else
                     mav.MISSION_STATE_NOT_STARTED)
            return mav.MAVLink_mission_current_message(
                self._current, self._mission_total(), state, int(self._in_auto()))
        if msgid == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            s = self.motion.state(t)
            n, e, d = s.position_ned_m
            lat = HOME_LAT_E7 + int(n / 6371000.0 * 1e7 * 180 / math.pi)
            lon = HOME_LON_E7 + int(e / (6371000.0 * math.cos(math.radians(-35.36))) * 1e7
                                    * 180 / math.pi)
            vn, ve, vd = (int(v * 100) for v in s.velocity_ned_m_s)
            yaw = s.roll_pitch_yaw_rad[2]
            return mav.MAVLink_global_position_int_message(
                boot_ms, lat, lon, HOME_ALT_MM - int(d * 1000), -int(d * 1000), vn, ve, vd,
                int(math.degrees(yaw) % 360 * 100))
        if msgid == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            s = self.motion.state(t)
            return mav.MAVLink_local_position_ned_message(
                boot_ms, *(float(v) for v in s.position_ned_m),
                *(float(v) for v in s.velocity_ned_m_s))
        if msgid in (mav.MAVLINK_MSG_ID_HIGHRES_IMU, mav.MAVLINK_MSG_ID_SCALED_IMU,
                     mav.MAVLINK_MSG_ID_RAW_IMU):
            return _imu_message(msgid, self.motion.state(t))
        if msgid == mav.MAVLINK_MSG_ID_SYS_STATUS:
            return mav.MAVLink_sys_status_message(0, 0, 0, 200, 12600, -1, 90, 0, 0, 0, 0, 0, 0)
        if msgid == mav.MAVLINK_MSG_ID_HOME_POSITION:
            return mav.MAVLink_home_position_message(
                HOME_LAT_E7, HOME_LON_E7, HOME_ALT_MM, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
        return None

    # ------------------------------------------------------------------ receiving & routing
    def _handle(self, link: _Link, m: Any) -> None:
        kinds, left = self._losses.get(link.name, (frozenset(), 0))
        if left > 0 and m.get_type() in kinds:
            self._losses[link.name] = (kinds, left - 1)
            self.lost.append(Received(time.monotonic(), link.name, m))
            return
        if self.DROPS_UNKNOWN_MESSAGES and isinstance(m, mav.MAVLink_unknown):
            return
        src = (m.get_srcSystem(), m.get_srcComponent())
        now = time.monotonic()
        link.heard = True
        if src != (self.system_id, self.component_id):
            self._routes[src] = link.name
        self.received.append(Received(now, link.name, m))
        self._received_total += 1
        self._cond.notify_all()
        mtype = m.get_type()
        if mtype in ("RADIO", "RADIO_STATUS"):
            return
        target_sys = getattr(m, "target_system", 0) if "target_system" in m.fieldnames else 0
        target_comp = (getattr(m, "target_component", 0)
                       if "target_component" in m.fieldnames else 0)
        local = False
        if mtype == "HEARTBEAT":
            self._forward(link, m, exclude_unheard=False)
            return
        if target_sys == 0:
            self._forward(link, m, exclude_unheard=True)
            local = True
        elif target_sys == self.system_id:
            if target_comp == self.component_id:
                local = True
            elif target_comp == 0:
                self._forward(link, m, exclude_unheard=True, only_system=target_sys)
                local = True
            else:
                dest = self._routes.get((target_sys, target_comp))
                if dest is None:
                    local = True  # never heard that component: the autopilot handles it
                elif dest != link.name:
                    self._forward_to(self._links[dest], m)
        else:
            for (sysid, _comp), name in list(self._routes.items()):
                if sysid == target_sys and name != link.name:
                    self._forward_to(self._links[name], m)
                    break
        if local:
            self._handle_local(link, src, m)

    def _forward(self, origin: _Link, m: Any, *, exclude_unheard: bool,
                 only_system: int | None = None) -> None:
        for link in self._links.values():
            if link is origin:
                continue
            if exclude_unheard and not link.heard:
                continue
            if only_system is not None and not any(
                    s == only_system and n == link.name for (s, _c), n in self._routes.items()):
                continue
            self._forward_to(link, m)

    def _forward_to(self, link: _Link, m: Any) -> None:
        if not link.cut:
            link.transport.send(bytes(m.get_msgbuf()))

    def _ack(self, link: _Link, src: tuple[int, int], command: int, result: int) -> None:
        self._send_link(link, mav.MAVLink_command_ack_message(command, result, 0, 0, *src))

    def _handle_local(self, link: _Link, src: tuple[int, int], m: Any) -> None:
        mtype = m.get_type()
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self._handle_command(link, src, m)
        elif mtype == "REQUEST_DATA_STREAM":
            rate = m.req_message_rate if m.start_stop else 0
            groups = {
                mav.MAV_DATA_STREAM_ALL: self.streamable,
                mav.MAV_DATA_STREAM_EXTENDED_STATUS: {mav.MAVLINK_MSG_ID_SYS_STATUS,
                                                      mav.MAVLINK_MSG_ID_MISSION_CURRENT},
                mav.MAV_DATA_STREAM_POSITION: {mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                               mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED},
                mav.MAV_DATA_STREAM_EXTRA1: {mav.MAVLINK_MSG_ID_ATTITUDE},
                mav.MAV_DATA_STREAM_RAW_SENSORS: {mav.MAVLINK_MSG_ID_RAW_IMU},
            }
            for msgid in groups.get(m.req_stream_id, set()):
                self._set_stream(link, msgid, 1.0 / rate if rate > 0 else -1.0)
        elif mtype == "MISSION_REQUEST_LIST":
            if m.mission_type == mav.MAV_MISSION_TYPE_MISSION:
                self._send_link(link, mav.MAVLink_mission_count_message(
                    src[0], src[1], len(self.mission), m.mission_type))
            else:
                self._send_link(link, mav.MAVLink_mission_count_message(
                    src[0], src[1], 0, m.mission_type))
        elif mtype in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if self._upload is not None and self._upload.src == src:
                return  # requests are ours to send during an upload
            if 0 <= m.seq < len(self.mission):
                self._send_link(link, self._item_msg(src, m.seq, mtype == "MISSION_REQUEST"))
            else:
                self._send_link(link, mav.MAVLink_mission_ack_message(
                    src[0], src[1], mav.MAV_MISSION_INVALID_SEQUENCE, 0))
        elif mtype == "MISSION_COUNT":
            if m.mission_type != mav.MAV_MISSION_TYPE_MISSION:
                self._send_link(link, mav.MAVLink_mission_ack_message(
                    src[0], src[1], mav.MAV_MISSION_UNSUPPORTED, m.mission_type))
                return
            if m.count == 0:
                self.load_mission([])
                self._send_link(link, mav.MAVLink_mission_ack_message(
                    src[0], src[1], mav.MAV_MISSION_ACCEPTED, 0))
                return
            # ArduPilot truncates its mission to the new count at once and then writes the
            # items as they arrive: a refused item leaves the old one at that seq
            del self.mission[max(self.FIRST_ITEM, m.count):]
            self._upload = _Upload(link.name, src, m.count, [], 0, time.monotonic())
            self._request_next(link)
        elif mtype in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._upload_item(link, src, m)
        elif mtype == "MISSION_CLEAR_ALL":
            self.load_mission([])
            self._send_link(link, mav.MAVLink_mission_ack_message(
                src[0], src[1], mav.MAV_MISSION_ACCEPTED, 0))
        elif mtype == "MISSION_SET_CURRENT":
            if not self.FIRST_ITEM <= m.seq < len(self.mission):
                return
            if self._mission_running:
                self._jump_to(m.seq, self.now())
            else:
                # ArduPilot only moves where the mission will start: it stays NOT_STARTED
                # (MISSION_CURRENT shows the item, a DO item then the NAV item after it)
                self._current = m.seq
                self._set_current_pending = True
        elif mtype == "SET_MODE":
            if int(m.custom_mode) in COPTER_MODES:
                self._set_mode(int(m.custom_mode))
        elif mtype == "SETUP_SIGNING" and self.TAKES_SIGNING_KEY:
            # it got here, so it passed this link's check (autopilot_signing's docstring)
            if self._armed:
                self._send_statustext(SIGNING_REFUSED_ARMED, mav.MAV_SEVERITY_WARNING)
            else:
                self.signing.setup(bytes(m.secret_key), int(m.initial_timestamp))

    def _handle_command(self, link: _Link, src: tuple[int, int], m: Any) -> None:
        """Answer a command as ArduCopter does, whatever its params hold (NaN, inf, huge):
        every attempt gets exactly one COMMAND_ACK and nothing here raises."""
        cmd = m.command
        ok, bad = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            msgid = _c_uint32(m.param1)
            if msgid == mav.MAVLINK_MSG_ID_HEARTBEAT:
                self._ack(link, src, cmd, ok)  # heartbeats go out at 1 Hz regardless
                return
            if msgid not in self.streamable:
                self._ack(link, src, cmd, bad)  # ArduPilot: DENIED for an unknown id
                return
            interval_us = _c_int32(m.param2)
            # 0 = default rate: none for our streams, like SITL's 0 SRx_ rates; < 0 = off
            interval = interval_us / 1e6 if interval_us > 0 else -1.0
            self._set_stream(link, msgid, interval)
            self._ack(link, src, cmd, ok)
        elif cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            msgid = _c_uint32(m.param1)
            msg = (self._heartbeat_msg() if msgid == mav.MAVLINK_MSG_ID_HEARTBEAT
                   else self._make_stream_msg(msgid, self.now()) if msgid in self.streamable
                   else None)
            if msg is None:
                self._ack(link, src, cmd, mav.MAV_RESULT_FAILED)  # ArduPilot: FAILED
                return
            self._ack(link, src, cmd, ok)
            self._send_link(link, msg)
        elif cmd == mav.MAV_CMD_MISSION_START:
            if not self._has_mission():
                self._ack(link, src, cmd, bad)
                return
            self._ack(link, src, cmd, ok)
            self._start_mission_locked()
        elif cmd == mav.MAV_CMD_DO_SET_MODE:
            # ArduPilot's _set_mode_common: only custom modes (else DENIED, NaN included);
            # a mode it does not have is FAILED
            if not _c_uint32(m.param1) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                self._ack(link, src, cmd, bad)
                return
            mode = _c_uint32(m.param2)
            if mode not in COPTER_MODES:
                self._ack(link, src, cmd, mav.MAV_RESULT_FAILED)
                return
            self._ack(link, src, cmd, ok)
            self._set_mode(mode)
        elif cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if m.param1 not in (0.0, 1.0):
                self._ack(link, src, cmd, mav.MAV_RESULT_UNSUPPORTED)  # ArduPilot: so for NaN
                return
            was_armed, self._armed = self._armed, m.param1 == 1.0
            self._ack(link, src, cmd, ok)
            if self._armed and not was_armed and self._in_auto() \
                    and self._has_mission():  # armed in AUTO (AUTO_OPTIONS 7): it starts
                self._start_mission_locked()
        else:
            self._ack(link, src, cmd, mav.MAV_RESULT_UNSUPPORTED)

    def _set_mode(self, mode: int) -> None:
        previous = self._mode
        self._mode = mode
        if mode == self.AUTO_MODE and previous != self.AUTO_MODE and self._has_mission() \
                and self._armed:  # disarmed, ArduCopter's mission stays NOT_STARTED in AUTO
            self._start_mission_locked()
        elif mode != self.AUTO_MODE:
            self._mission_running = False

    def _set_stream(self, link: _Link, msgid: int, interval_s: float) -> None:
        if interval_s <= 0:
            link.streams.pop(msgid, None)
        else:
            link.streams[msgid] = [interval_s, self.now()]

    # ------------------------------------------------------------------ mission protocol
    def _item_msg(self, dst: tuple[int, int], seq: int, legacy: bool) -> Any:
        it = self.mission[seq]
        cls = mav.MAVLink_mission_item_message if legacy else mav.MAVLink_mission_item_int_message
        x: float = it.x / 1e7 if legacy else it.x
        y: float = it.y / 1e7 if legacy else it.y
        # ArduPilot marks no item "current" in a download (seen disarmed, NOT_STARTED)
        current = int(seq == self._current and self._mission_running)
        return cls(dst[0], dst[1], seq, it.frame, it.command, current,
                   it.autocontinue, it.param1, it.param2, it.param3, it.param4, x, y, it.z,
                   mav.MAV_MISSION_TYPE_MISSION)

    def _request_next(self, link: _Link) -> None:
        up = self._upload
        assert up is not None
        up.last_request_s = time.monotonic()
        self._send_link(link, mav.MAVLink_mission_request_int_message(
            up.src[0], up.src[1], up.next_seq, mav.MAV_MISSION_TYPE_MISSION))

    def _upload_item(self, link: _Link, src: tuple[int, int], m: Any) -> None:
        up = self._upload
        if up is None or up.src != src:
            self._send_link(link, mav.MAVLink_mission_ack_message(
                src[0], src[1], mav.MAV_MISSION_DENIED, 0))
            return
        if m.seq != up.next_seq:
            return  # a duplicate; the timer re-requests the one we need
        if m.get_type() == "MISSION_ITEM":  # float lat/lon: ArduPilot's range check
            for value, error in ((m.x, mav.MAV_MISSION_INVALID_PARAM5_X),
                                 (m.y, mav.MAV_MISSION_INVALID_PARAM6_Y)):
                if not (math.isfinite(value) and abs(value * 1e7) < 2.0**31):
                    self._upload = None
                    self._send_link(link, mav.MAVLink_mission_ack_message(
                        src[0], src[1], error, 0))
                    return
        stored = self._store(MissionItem.from_message(m))
        if isinstance(stored, int):  # refused, as ArduPilot refuses it (e.g. USER commands)
            self._upload = None
            self._send_link(link, mav.MAVLink_mission_ack_message(src[0], src[1], stored, 0))
            return
        if m.seq >= self.FIRST_ITEM:  # item 0 is home: ArduPilot keeps its own
            if m.seq < len(self.mission):
                self.mission[m.seq] = stored
            else:
                self.mission.append(stored)
        up.next_seq += 1
        up.retries = 0
        if up.next_seq < up.count:
            self._request_next(link)
            return
        self._upload = None
        self._mission_running = False
        self._mission_complete = False
        self._current = 0
        self._send_link(link, mav.MAVLink_mission_ack_message(
            src[0], src[1], mav.MAV_MISSION_ACCEPTED, 0))
        self._send_statustext("Flight plan received")

    def _upload_tick(self, _t: float) -> None:
        up = self._upload
        if up is None or time.monotonic() - up.last_request_s < 1.5:
            return
        up.retries += 1
        if up.retries > 5:
            self._upload = None
            return
        self._request_next(self._links[up.link])

    # ------------------------------------------------------------------ mission execution
    def _start_mission_locked(self) -> None:
        if not self._has_mission():
            return
        self._mode = self.AUTO_MODE
        self._mission_running = True
        self._mission_complete = False
        first = next((i for i in range(self.FIRST_ITEM, len(self.mission))
                      if is_nav_command(self.mission[i].command)), None)
        if first is None:
            self._run_do_items(self.FIRST_ITEM)
            self._finish_mission()
            return
        self._run_do_items(self.FIRST_ITEM, until=first)
        self._begin_item(first, self.now())

    def _nav_duration_s(self, it: MissionItem) -> float:
        if it.command == mav.MAV_CMD_NAV_DELAY:
            return max(0.0, it.param1)
        if it.command == mav.MAV_CMD_NAV_SCRIPT_TIME:
            return max(0.0, it.param2)
        if it.command == mav.MAV_CMD_NAV_LOITER_TIME:
            return self.nav_leg_s + max(0.0, it.param1)
        if it.command == mav.MAV_CMD_NAV_WAYPOINT:
            return self.nav_leg_s + max(0.0, it.param1)
        return self.nav_leg_s

    def _jump_to(self, seq: int, t: float) -> None:
        """A running mission set to ``seq``: a DO item runs with the DO items after it, then
        the next NAV item starts."""
        if is_nav_command(self.mission[seq].command):
            self._begin_item(seq, t)
            return
        nxt = next((i for i in range(seq, len(self.mission))
                    if is_nav_command(self.mission[i].command)), None)
        self._run_do_items(seq, until=nxt)
        if nxt is None:
            self._finish_mission()
        else:
            self._begin_item(nxt, t)

    def _begin_item(self, seq: int, t: float) -> None:
        self._mission_running = True
        self._current = seq
        it = self.mission[seq]
        self._send_statustext(f"Mission: {seq} {item_name(it.command)}")
        self._nav_end_s = t + self._nav_duration_s(it)
        self._run_do_items(seq + 1)

    def _run_do_items(self, start: int, until: int | None = None) -> None:
        end = len(self.mission) if until is None else until
        for j in range(start, end):
            if is_nav_command(self.mission[j].command):
                break
            self._send_statustext(f"Mission: {j} {item_name(self.mission[j].command)}")

    def _mission_tick(self, t: float) -> None:
        if not self._mission_running or not self._in_auto():
            return
        if t < self._nav_end_s:
            return
        self._broadcast(mav.MAVLink_mission_item_reached_message(self._current))
        nxt = next((i for i in range(self._current + 1, len(self.mission))
                    if is_nav_command(self.mission[i].command)), None)
        if nxt is None:
            self._finish_mission()
        else:
            self._begin_item(nxt, t)

    def _finish_mission(self) -> None:
        self._mission_running = False
        self._mission_complete = True
        landed = self.FIRST_ITEM <= self._current < len(self.mission) and \
            self.mission[self._current].command == mav.MAV_CMD_NAV_LAND
        if landed:
            self._armed = False  # ArduCopter disarms by itself once landed
        else:
            self._mode = COPTER_MODE_LOITER
        self._send_statustext("Mission complete")

