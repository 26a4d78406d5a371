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

Where a change goes: this module has the links, the loop, the heartbeat and the streams' timing,
and the scenario API; :mod:`payload_app.sim.autopilot_routing` the routing and the answers to
commands and requests; :mod:`payload_app.sim.autopilot_mission` the mission's storage,
protocol and execution; :mod:`payload_app.sim.autopilot_messages` how a vehicle message is
encoded, and the constants; :mod:`payload_app.sim.autopilot_link` the per-link state.
"""

from __future__ import annotations

import math
import os
import select
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.mission import is_nav_command
from payload_app.mission_plans import MissionItem
from payload_app.sim.autopilot_link import AutopilotLink, MissionUpload, Received
from payload_app.sim.autopilot_messages import (
    COPTER_MODE_AUTO,
    COPTER_MODE_GUIDED,
    HOME_ALT_MM,
    HOME_LAT_E7,
    HOME_LON_E7,
    STREAMABLE,
    home_item,
    imu_message,
    item_name,
)
from payload_app.sim.autopilot_mission import MissionMixin
from payload_app.sim.autopilot_routing import RoutingMixin
from payload_app.sim.autopilot_signing import ArduPilotSigning
from payload_app.sim.links import TcpListenLink, open_link
from payload_app.sim.vehicle_motion import HoverMotion

__all__ = ["MissionItem", "MockAutopilot", "Received", "home_item", "item_name"]


class MockAutopilot(RoutingMixin, MissionMixin):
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
    #: the STATUSTEXT after an accepted upload (ArduPilot's; PX4 SITL sends none)
    UPLOAD_TEXT: str | None = "Flight plan received"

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
        self._links: dict[str, AutopilotLink] = {}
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
        self._upload: MissionUpload | None = None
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
        self._links[name] = AutopilotLink(name, role, transport, parser, sender, channel)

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

    def statustext(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        with self._lock:
            self._send_statustext(text, severity)

    @property
    def mode(self) -> int:
        return self._mode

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
        seen = 0  # total count of messages already checked

        def match() -> Received | None:
            nonlocal seen
            first = self._received_total - len(self.received)
            start = max(seen, first)
            seen = self._received_total
            for i in range(start - first, len(self.received)):
                r = self.received[i]
                if (since_s is None or r.time_s >= since_s) and predicate(r):
                    return r
            return None

        with self._cond:  # notified as each message is received
            return self._cond.wait_for(match, timeout_s)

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

    def _receive_bytes(self, link: AutopilotLink, chunk: bytes) -> None:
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
    def _send_link(self, link: AutopilotLink, msg: Any) -> None:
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
            return imu_message(msgid, self.motion.state(t))
        if msgid == mav.MAVLINK_MSG_ID_SYS_STATUS:
            return mav.MAVLink_sys_status_message(0, 0, 0, 200, 12600, -1, 90, 0, 0, 0, 0, 0, 0)
        if msgid == mav.MAVLINK_MSG_ID_HOME_POSITION:
            return mav.MAVLink_home_position_message(
                HOME_LAT_E7, HOME_LON_E7, HOME_ALT_MM, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
        return None
