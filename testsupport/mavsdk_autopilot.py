"""A second autopilot peer, built on MAVSDK's server plugins (the native ``mavsdk`` 4.x
package, which loads ``libcmavsdk``; no gRPC ``mavsdk_server`` process is involved).

The point: the app is checked against an autopilot side no one here wrote. MAVSDK itself does
the MAVLink work of an autopilot component (system 1, component 1):

- HEARTBEAT (MAVSDK's own: ``MAV_TYPE_GENERIC``, ``MAV_AUTOPILOT_GENERIC``), AUTOPILOT_VERSION;
- the mission protocol (``MissionRawServer``): a GCS uploads a mission, anyone downloads it
  (MISSION_REQUEST_LIST / MISSION_REQUEST_INT), MISSION_CURRENT and MISSION_ITEM_REACHED as
  :meth:`MavsdkAutopilot.complete_current_item` advances it. MAVSDK steps through *every* item
  and each DO item stays "current" until advanced, unlike ArduPilot, which shows NAV items
  only, and unlike PX4, whose DO items are current for the ~20 ms they take, so its 1 Hz
  MISSION_CURRENT practically never shows one (recorded on PX4 SITL; payload_app/sim/mock_px4.py);
- parameters (``ParamServer``: PARAM_REQUEST_LIST / READ / SET);
- position and home at ``position_rate_hz``, Euler attitude at ``euler_rate_hz``
  (``TelemetryServer``: GLOBAL_POSITION_INT, HOME_POSITION, ATTITUDE), STATUSTEXT; armed
  state (``ActionServer``);
- what the plugins lack, through MAVSDK's ``MavlinkDirectServer``: SET_MESSAGE_INTERVAL (which
  MAVSDK's TelemetryServer ACKs but does not act on) is honoured for ATTITUDE_QUATERNION (``q``
  in w, x, y, z order) and MISSION_CURRENT (repeats in MAVSDK's own encoding: ``total``,
  ``mission_state``, ``mission_id`` all 0);
  MAV_CMD_MISSION_START starts an automatic walk through the mission.

Every link is added with forwarding on, so what the app (companion link) sends reaches the GCS
links and back, the routing a real autopilot does.

Run by hand (Ctrl-C stops it)::

    python -m testsupport.mavsdk_autopilot --companion udpout://127.0.0.1:14550 \
        --gcs udpin://127.0.0.1:14551

MAVSDK connection URLs: ``udpin://HOST:PORT`` (listen), ``udpout://HOST:PORT`` (send to),
``tcpout://HOST:PORT``, ``serial:///dev/ttyUSB0:57600``.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import signal
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from mavsdk import ComponentType, Configuration, ForwardingOption, Mavsdk
from mavsdk.plugins.action_server import ActionServer
from mavsdk.plugins.mavlink_direct_server import MavlinkDirectServer, MavlinkMessage
from mavsdk.plugins.mission_raw_server import MissionRawServer, MissionRawServerResult
from mavsdk.plugins.param_server import ParamServer
from mavsdk.plugins.telemetry_server import (
    AngularVelocityBody,
    EulerAngle,
    Heading,
    Position,
    StatusText,
    StatusTextType,
    TelemetryServer,
    VelocityNed,
)

MAV_CMD_MISSION_START = 300
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MSG_ID_ATTITUDE_QUATERNION = 31
MSG_ID_MISSION_CURRENT = 42
STREAMABLE = frozenset({MSG_ID_ATTITUDE_QUATERNION, MSG_ID_MISSION_CURRENT})
MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_UNSUPPORTED = 0, 2, 3
NAV_LAST = 95
NAV_EXTENSIONS = frozenset({42702, 42703})  # NAV_SCRIPT_TIME, NAV_ATTITUDE_TIME

DEFAULT_PARAMS: Mapping[str, float | int] = {
    "SYSID_THISMAV": 1,
    "MIS_TAKEOFF_ALT": 5.0,
    "NAV_ACC_RAD": 2.0,
    "MPC_XY_CRUISE": 5.0,
}


class PeerError(RuntimeError):
    """The MAVSDK peer could not be set up or did not answer in time."""


@dataclass(frozen=True, slots=True)
class PeerItem:
    """One mission item as MAVSDK's mission server holds it (MISSION_ITEM_INT fields)."""

    seq: int
    frame: int
    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    @property
    def is_nav(self) -> bool:
        return self.command <= NAV_LAST or self.command in NAV_EXTENSIONS


@dataclass(frozen=True, slots=True)
class Hover:
    """The vehicle's simulated state: hovering at a fixed place and attitude.

    ``q_wxyz_ned_body``: the body (FRD) → local NED rotation, quaternion in (w, x, y, z) order.
    """

    latitude_deg: float = 47.397742
    longitude_deg: float = 8.545594
    absolute_altitude_m: float = 488.0
    relative_altitude_m: float = 5.0
    roll_rad: float = 0.02
    pitch_rad: float = -0.03
    yaw_rad: float = math.radians(30.0)

    @property
    def q_wxyz_ned_body(self) -> tuple[float, float, float, float]:
        """ZYX (yaw, pitch, roll) Euler angles to a quaternion, (w, x, y, z) order."""
        cr, sr = math.cos(self.roll_rad / 2), math.sin(self.roll_rad / 2)
        cp, sp = math.cos(self.pitch_rad / 2), math.sin(self.pitch_rad / 2)
        cy, sy = math.cos(self.yaw_rad / 2), math.sin(self.yaw_rad / 2)
        return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


@dataclass
class _State:
    mission: list[PeerItem] = field(default_factory=list)
    missions_received: int = 0
    current_seq: int | None = None
    current_changes: int = 0
    #: an advance asked of MAVSDK and not yet confirmed by its current-item callback: MAVSDK
    #: announces the new item from its own thread first, and a repeat of the old one sent in
    #: between made the app see 2, 3, 2 and run item 2 twice (a clean-clone run)
    advancing: bool = False
    intervals_s: dict[int, float] = field(default_factory=dict)
    commands_seen: list[tuple[int, int, int]] = field(default_factory=list)  # (cmd, sys, comp)
    auto_run: bool = False


class MavsdkAutopilot:
    """An autopilot component made of MAVSDK server plugins, serving a mission.

    ``companion``: MAVSDK URL of the link to the payload app; ``gcs``: further links (GCSs,
    observers). :meth:`start` connects and starts the vehicle thread; :meth:`stop` tears it all
    down (also as a context manager). ``streams``: the message ids whose SET_MESSAGE_INTERVAL
    requests are honoured (ATTITUDE_QUATERNION, MISSION_CURRENT); ``frozenset()`` gives the
    behaviour of a bare MAVSDK autopilot, which ACKs such requests but streams nothing.
    """

    def __init__(
        self,
        companion: str,
        gcs: Sequence[str] = (),
        *,
        params: Mapping[str, float | int] | None = None,
        hover: Hover | None = None,
        position_rate_hz: float = 2.0,
        euler_rate_hz: float = 20.0,
        nav_leg_s: float = 1.0,
        do_item_s: float = 0.2,
        streams: frozenset[int] = STREAMABLE,
    ) -> None:
        self.companion_url = companion
        self.gcs_urls = tuple(gcs)
        self.params = dict(DEFAULT_PARAMS if params is None else params)
        self.hover = hover or Hover()
        self.position_period_s = 1.0 / position_rate_hz
        self.euler_period_s = 1.0 / euler_rate_hz
        self.nav_leg_s = nav_leg_s
        self.do_item_s = do_item_s
        self.streams = streams & STREAMABLE
        self._lock = threading.Condition()
        self._state = _State()
        self._work: queue.Queue[MavlinkMessage] = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._mavsdk: Mavsdk | None = None
        self._plugins: dict[str, Any] = {}
        self._t0 = time.monotonic()

    # --- lifecycle ------------------------------------------------------------------------
    def start(self) -> MavsdkAutopilot:
        config = Configuration.create_with_component_type(ComponentType.AUTOPILOT)
        self._mavsdk = Mavsdk(config)
        config.destroy()
        for url in (self.companion_url, *self.gcs_urls):
            result = self._mavsdk.add_any_connection_with_forwarding(url, ForwardingOption.ON)
            if result.name != "SUCCESS":
                self.stop()
                raise PeerError(f"MAVSDK could not open {url!r}: {result.name}")
        component = self._mavsdk.server_component()
        if component is None:
            self.stop()
            raise PeerError("MAVSDK returned no server component for the autopilot")
        p = self._plugins
        p["component"] = component
        p["mission"] = MissionRawServer(component)
        p["telemetry"] = TelemetryServer(component)
        p["param"] = ParamServer(component)
        p["action"] = ActionServer(component)
        p["direct"] = MavlinkDirectServer(component)
        for name, value in self.params.items():
            if isinstance(value, int):
                p["param"].provide_param_int(name, value)
            else:
                p["param"].provide_param_float(name, float(value))
        p["action"].set_armable(True, True)
        p["action"].set_disarmable(True, True)
        p["mission"].subscribe_incoming_mission(self._on_incoming_mission)
        p["mission"].subscribe_current_item_changed(self._on_current_item)
        p["mission"].subscribe_clear_all(self._on_clear_all)
        for cmd in (MAV_CMD_SET_MESSAGE_INTERVAL, MAV_CMD_MISSION_START):
            p["direct"].subscribe_command(cmd, self._on_command)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="mavsdk-autopilot", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._plugins.clear()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None

    def __enter__(self) -> MavsdkAutopilot:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    # --- what a test or operator does -----------------------------------------------------
    @property
    def mission(self) -> list[PeerItem]:
        with self._lock:
            return list(self._state.mission)

    @property
    def current_seq(self) -> int | None:
        with self._lock:
            return self._state.current_seq

    @property
    def requested_intervals_s(self) -> dict[int, float]:
        """Message id → interval (s) the peers asked for with SET_MESSAGE_INTERVAL."""
        with self._lock:
            return dict(self._state.intervals_s)

    @property
    def commands_seen(self) -> list[tuple[int, int, int]]:
        with self._lock:
            return list(self._state.commands_seen)

    def wait_for_mission(self, count: int, timeout_s: float) -> list[PeerItem]:
        """Block until a mission of ``count`` items was uploaded to us."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while len(self._state.mission) != count:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise PeerError(f"no {count}-item mission uploaded within {timeout_s:g} s "
                                    f"(have {len(self._state.mission)})")
                self._lock.wait(left)
            return list(self._state.mission)

    def complete_current_item(self, timeout_s: float = 2.0) -> int:
        """Report the current item done (MISSION_ITEM_REACHED); MAVSDK makes the next one
        current (MISSION_CURRENT). Returns the new current seq (unchanged on the last item)."""
        with self._lock:
            before = self._state.current_changes
            seq = self._state.current_seq
            last = seq is not None and seq + 1 >= len(self._state.mission)
        if seq is None:
            raise PeerError("no mission: upload one before advancing it")
        self._complete_current(last)
        if last:
            return seq
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while self._state.current_changes == before:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise PeerError(f"MAVSDK did not move past item {seq} in {timeout_s:g} s")
                self._lock.wait(left)
            assert self._state.current_seq is not None
            return self._state.current_seq

    def advance_to(self, seq: int, timeout_s: float = 5.0) -> None:
        """Complete items until ``seq`` is current."""
        deadline = time.monotonic() + timeout_s
        while (self.current_seq or 0) < seq:
            if time.monotonic() > deadline:
                raise PeerError(f"mission did not reach item {seq} in {timeout_s:g} s")
            self.complete_current_item(max(0.1, deadline - time.monotonic()))

    def start_mission(self) -> None:
        """Walk the mission by itself: ``nav_leg_s`` per NAV item, ``do_item_s`` per DO item
        (what MAV_CMD_MISSION_START does)."""
        with self._lock:
            self._state.auto_run = True

    def hold(self) -> None:
        """Stop walking the mission (the current item stays current)."""
        with self._lock:
            self._state.auto_run = False

    def status_text(self, text: str) -> None:
        self._plugins["telemetry"].publish_status_text(StatusText(StatusTextType.INFO, text[:50]))

    # --- MAVSDK callbacks (MAVSDK's thread: record and hand over, never block) -------------
    def _on_incoming_mission(self, result: MissionRawServerResult, plan: Any, _ud: Any) -> None:
        if result != MissionRawServerResult.SUCCESS:
            return
        items = [PeerItem(int(i.seq), int(i.frame), int(i.command), float(i.param1),
                          float(i.param2), float(i.param3), float(i.param4), int(i.x),
                          int(i.y), float(i.z)) for i in plan.mission_items]
        with self._lock:
            self._state.mission = items
            self._state.missions_received += 1
            self._state.auto_run = False
            self._state.advancing = False
            self._lock.notify_all()

    def _on_current_item(self, item: Any, _ud: Any) -> None:
        with self._lock:
            self._state.current_seq = int(item.seq)
            self._state.current_changes += 1
            self._state.advancing = False
            self._lock.notify_all()

    def _on_clear_all(self, _value: Any, _ud: Any) -> None:
        with self._lock:
            self._state.mission = []
            self._state.current_seq = None
            self._state.auto_run = False
            self._lock.notify_all()

    def _on_command(self, msg: MavlinkMessage, _ud: Any) -> None:
        self._work.put(msg)

    # --- the vehicle thread ---------------------------------------------------------------
    def _run(self) -> None:
        next_position = next_euler = 0.0
        next_stream: dict[int, float] = {}
        next_step: float | None = None
        publish = {MSG_ID_ATTITUDE_QUATERNION: self._publish_attitude,
                   MSG_ID_MISSION_CURRENT: self._publish_mission_current}
        while not self._stop.is_set():
            now = time.monotonic()
            while True:
                try:
                    self._handle_command(self._work.get_nowait())
                except queue.Empty:
                    break
            if now >= next_position:
                next_position = now + self.position_period_s
                self._publish_position()
            if now >= next_euler:
                next_euler = now + self.euler_period_s
                self._publish_euler()
            wake = [next_position, next_euler, now + 0.02]
            for msg_id, interval in self.requested_intervals_s.items():
                if now >= next_stream.get(msg_id, 0.0):
                    next_stream[msg_id] = now + interval
                    publish[msg_id]()
                wake.append(next_stream[msg_id])
            next_step = self._auto_step(now, next_step)
            if next_step is not None:
                wake.append(next_step)
            self._stop.wait(max(0.001, min(wake) - time.monotonic()))

    def _auto_step(self, now: float, next_step: float | None) -> float | None:
        with self._lock:
            running = self._state.auto_run and self._state.current_seq is not None
            mission = self._state.mission
            seq = self._state.current_seq
        if not running or seq is None:
            return None
        item = mission[seq] if seq < len(mission) else None
        dwell = self.nav_leg_s if item is None or item.is_nav else self.do_item_s
        if next_step is None:
            return now + dwell
        if now < next_step:
            return next_step
        if seq + 1 >= len(mission):
            self._complete_current(last=True)
            with self._lock:
                self._state.auto_run = False
            return None
        self._complete_current(last=False)
        return None  # the dwell of the new item starts on the next tick

    def _complete_current(self, last: bool) -> None:
        """MAVSDK's set_current_item_complete, with the repeats held until it has moved on
        (the last item moves nowhere)."""
        if not last:
            with self._lock:
                self._state.advancing = True
        self._plugins["mission"].set_current_item_complete()

    def _handle_command(self, msg: MavlinkMessage) -> None:
        try:
            fields = json.loads(msg.fields_json)
        except ValueError:
            return
        command = int(fields.get("command", 0))
        with self._lock:
            self._state.commands_seen.append((command, msg.system_id, msg.component_id))
        if command == MAV_CMD_SET_MESSAGE_INTERVAL:
            # MAVSDK's TelemetryServer already answers it (ACCEPTED): only honour it here
            self._set_interval(int(fields.get("param1", 0)), float(fields.get("param2", 0.0)))
            return
        result = MAV_RESULT_UNSUPPORTED
        if command == MAV_CMD_MISSION_START:
            if self.current_seq is None:
                result = MAV_RESULT_DENIED
            else:
                self.start_mission()
                result = MAV_RESULT_ACCEPTED
        self._send("COMMAND_ACK", {"command": command, "result": result, "progress": 0,
                                   "result_param2": 0, "target_system": msg.system_id,
                                   "target_component": msg.component_id},
                   target=(msg.system_id, msg.component_id))

    def _set_interval(self, msg_id: int, interval_us: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: −1 off, 0 default (10 Hz here), > 0 µs."""
        if msg_id not in self.streams:
            return  # the plugins publish the rest their own way (or, like bare MAVSDK, not)
        with self._lock:
            if interval_us < 0:
                self._state.intervals_s.pop(msg_id, None)
            else:
                self._state.intervals_s[msg_id] = max(interval_us / 1e6, 0.005) \
                    if interval_us > 0 else 0.1

    def _send(self, name: str, fields: Mapping[str, Any],
              target: tuple[int, int] = (0, 0)) -> None:
        message = MavlinkMessage(message_name=name, system_id=1, component_id=1,
                                 target_system_id=target[0], target_component_id=target[1],
                                 fields_json=json.dumps(dict(fields)))
        try:
            self._plugins["direct"].send_message(message)
        except Exception:  # a send failing must not end the vehicle thread
            return

    def _time_boot_ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF

    def _publish_attitude(self) -> None:
        w, x, y, z = self.hover.q_wxyz_ned_body
        self._send("ATTITUDE_QUATERNION", {
            "time_boot_ms": self._time_boot_ms(), "q1": w, "q2": x, "q3": y, "q4": z,
            "rollspeed": 0.0, "pitchspeed": 0.0, "yawspeed": 0.0,
            "repr_offset_q": [0.0, 0.0, 0.0, 0.0]})

    def _publish_mission_current(self) -> None:
        """MISSION_CURRENT repeated in MAVSDK's own encoding (total, mission_state and
        mission_id left 0, as MissionRawServer sends it on every change), so the repeats
        and MAVSDK's messages never disagree."""
        with self._lock:
            seq = None if self._state.advancing else self._state.current_seq
        if seq is not None:
            self._send("MISSION_CURRENT", {"seq": seq, "total": 0, "mission_state": 0,
                                           "mission_mode": 0})

    def _publish_position(self) -> None:
        h = self.hover
        tel = self._plugins.get("telemetry")
        if tel is None:
            return
        try:
            tel.publish_position(
                Position(h.latitude_deg, h.longitude_deg, h.absolute_altitude_m,
                         h.relative_altitude_m),
                VelocityNed(0.0, 0.0, 0.0), Heading(math.degrees(h.yaw_rad) % 360.0))
            tel.publish_home(Position(h.latitude_deg, h.longitude_deg,
                                      h.absolute_altitude_m - h.relative_altitude_m, 0.0))
        except Exception:  # MAVSDK refusing one publish must not end the vehicle thread
            return

    def _publish_euler(self) -> None:
        """ATTITUDE through TelemetryServer (all a bare MAVSDK autopilot sends of attitude)."""
        h = self.hover
        tel = self._plugins.get("telemetry")
        if tel is None:
            return
        try:
            tel.publish_attitude(
                EulerAngle(math.degrees(h.roll_rad), math.degrees(h.pitch_rad),
                           math.degrees(h.yaw_rad), self._time_boot_ms() * 1000),
                AngularVelocityBody(0.0, 0.0, 0.0))
        except Exception:  # MAVSDK refusing one publish must not end the vehicle thread
            return


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--companion", required=True, help="MAVSDK URL of the payload app link")
    ap.add_argument("--gcs", action="append", default=[], help="MAVSDK URL of a GCS link")
    ap.add_argument("--nav-leg-s", type=float, default=3.0)
    args = ap.parse_args(argv)
    done = threading.Event()
    signal.signal(signal.SIGINT, lambda *_a: done.set())
    signal.signal(signal.SIGTERM, lambda *_a: done.set())
    with MavsdkAutopilot(args.companion, args.gcs, nav_leg_s=args.nav_leg_s):
        done.wait()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
