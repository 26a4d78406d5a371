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

``personality="px4"`` makes the same MAVSDK autopilot behave as PX4 SITL was seen to towards a
companion (payload_app/sim/mock_px4.py holds the recorded facts; sitl_tests/
test_px4_mock_comparison.py runs one script against PX4 SITL, the mock and this):

- flying: armed in AUTO.MISSION (MAV_CMD_DO_SET_MODE 129, 4, 4, handled by MAVSDK's
  ActionServer, which encodes PX4's custom modes itself) or after MAV_CMD_MISSION_START, a NAV
  item takes ``nav_leg_s``; the DO items after it run when it is reached, one after the other,
  ``do_item_s`` (20 ms) each; DO_GRIPPER / DO_SET_ACTUATOR are re-sent as COMMAND_LONG to
  (1, 0) with ``confirmation`` 0..3 every 0.5 s until someone ACKs; the landing disarms, with
  PX4's texts; the mode stays AUTO.MISSION;
- MISSION_CURRENT at 1 Hz and right after an upload, with PX4's ``total`` (65535 without a
  mission), ``mission_state`` (1 none, 2 not started, 3 active, 5 complete) and
  ``mission_mode`` (1 in AUTO.MISSION, else 2); MISSION_ITEM_REACHED of the last item reached
  repeated with it; ATTITUDE_QUATERNION and HIGHRES_IMU at 50 Hz unasked (rates asked are
  honoured); REQUEST_MESSAGE for MISSION_CURRENT DENIED.

What MAVSDK 4.1's server plugins cannot be made to do is done on the **companion link only**,
which then runs over MAVSDK's raw-bytes connection (``raw://``; :class:`_RawUdpLink` carries the
bytes over UDP) so that three of MAVSDK's messages can be put right on the way out:

- HEARTBEAT: MAVSDK sends ``type`` 0, ``autopilot`` 0 (GENERIC), ``base_mode`` 1 (+128 armed),
  ``system_status`` 0, with no API to change the autopilot or the status (its C API has no
  autopilot setter); PX4 sends 2, 12, 29 (+128), 3 standby / 4 armed. The app keys its PX4
  mission rule on ``autopilot`` 12, so these four fields are rewritten (MAVSDK's ``custom_mode``
  is already PX4's encoding and is kept).
- MISSION_CURRENT: MissionRawServer sends one on every item change with ``total``,
  ``mission_state``, ``mission_mode`` 0, and ``seq`` = N past the end; PX4 sends it only at 1 Hz
  (and after an upload), so DO items practically never show. MAVSDK's own are dropped on the
  companion link; the stand-in's PX4 ones go out.
- COMMAND_ACK of SET_MESSAGE_INTERVAL: MAVSDK's TelemetryServer ACKs every one ACCEPTED; PX4
  ACKs the one for MISSION_CURRENT FAILED (and streams 1 Hz anyway): that ACK's result is
  rewritten.

Not possible at all, on any link: refusing a mission item (MissionRawServer stores every item
and ACKs MAV_MISSION_ACCEPTED; PX4 refuses USER commands, NAV_SCRIPT_TIME,
DO_SEND_SCRIPT_MESSAGE and DO_SET_SERVO with MAV_MISSION_UNSUPPORTED and keeps its old
mission): :attr:`MavsdkAutopilot.refused_uploads` counts the uploads PX4 would have refused, and
such a mission is not flown. The GCS links keep MAVSDK's own HEARTBEAT and MISSION_CURRENT, and
every stream goes to every link (MavlinkDirectServer has no per-link send; PX4 streams
HIGHRES_IMU on the Onboard link only). MISSION_ITEM_REACHED goes out for every item (MAVSDK's
``set_current_item_complete``); PX4 sends it only for the last item reached in one cycle (a
waypoint followed by a DO item is never announced).

Run by hand (Ctrl-C stops it)::

    python -m testsupport.mavsdk_autopilot --companion udpout://127.0.0.1:14550 \
        --gcs udpin://127.0.0.1:14551 [--personality px4]

MAVSDK connection URLs: ``udpin://HOST:PORT`` (listen), ``udpout://HOST:PORT`` (send to),
``tcpout://HOST:PORT``, ``serial:///dev/ttyUSB0:57600``.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import select
import signal
import socket
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from mavsdk import ComponentType, Configuration, ForwardingOption, Mavsdk
from mavsdk.plugins.action_server import ActionServer, AllowableFlightModes, FlightMode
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
from pymavlink.dialects.v20 import ardupilotmega as mav

from estimation.base_accel import specific_force_from_accel_ned
from estimation.frames import quat_wxyz_to_matrix
from mavlink_bridge.autopilot import (
    MSG_ID_ATTITUDE_QUATERNION,
    MSG_ID_HIGHRES_IMU,
    MSG_ID_MISSION_CURRENT,
)
from mavlink_bridge.commands import MAV_CMD_REQUEST_MESSAGE, MAV_CMD_SET_MESSAGE_INTERVAL
from mavlink_bridge.mission import is_nav_command
from payload_app.sim.mock_px4 import (
    FIRST_RESEND_S,
    LANDING_COMMANDS,
    ONBOARD_DEFAULT_STREAMS_S,
    PX4_BASE_MODE,
    REFUSED_ITEMS,
    RESEND_PERIOD_S,
    RESEND_RETRIES,
    RESENT_COMMANDS,
    TEXT_ARMED,
    TEXT_DISARMED,
    TEXT_EXECUTING,
    TEXT_LANDING_DETECTED,
    TEXT_MISSION_FINISHED,
    TEXT_TAKEOFF_DETECTED,
    text_climb,
)
from testsupport.wait import for_duration

MAV_CMD_MISSION_START: int = mav.MAV_CMD_MISSION_START
STREAMABLE = frozenset({MSG_ID_ATTITUDE_QUATERNION, MSG_ID_MISSION_CURRENT})
#: the streams of the PX4 personality (MISSION_CURRENT at PX4's fixed 1 Hz: a request for it
#: is ACKed FAILED and changes nothing, as on PX4)
PX4_STREAMABLE = frozenset({MSG_ID_ATTITUDE_QUATERNION, MSG_ID_HIGHRES_IMU})
MAV_RESULT_ACCEPTED: int = mav.MAV_RESULT_ACCEPTED
MAV_RESULT_DENIED: int = mav.MAV_RESULT_DENIED
MAV_RESULT_UNSUPPORTED: int = mav.MAV_RESULT_UNSUPPORTED
MAV_RESULT_FAILED: int = mav.MAV_RESULT_FAILED
PERSONALITIES = ("mavsdk", "px4")
#: PX4's DO items take no time (one navigator cycle, ~20 ms on PX4 SITL)
PX4_DO_ITEM_S = 0.02
#: PX4 HEARTBEAT: MAV_TYPE_QUADROTOR (the SIH quad), system_status standby / active (armed)
PX4_MAV_TYPE = mav.MAV_TYPE_QUADROTOR
PX4_STANDBY, PX4_ACTIVE = mav.MAV_STATE_STANDBY, mav.MAV_STATE_ACTIVE
#: MAVSDK's MavlinkDirectServer takes a message's fields as JSON, which has no NaN (its parser
#: refuses the message): a NaN parameter goes to MAVSDK as this, and the companion link turns
#: it back into NaN (the GCS links get it as it is)
NAN_MARKER = -(2.0**127)  # exact in float32
#: MISSION_STATE as PX4 reports it in MISSION_CURRENT
MISSION_NONE, MISSION_NOT_STARTED, MISSION_ACTIVE, MISSION_COMPLETE = 1, 2, 3, 5
NO_MISSION_TOTAL = 0xFFFF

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
        return is_nav_command(self.command)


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


class _RawUdpLink:
    """One UDP link whose bytes MAVSDK's raw connection (``raw://``) produces and parses:
    ``udpin://HOST:PORT`` listens there and answers the last sender, ``udpout://HOST:PORT``
    sends there from a port of its own (what MAVSDK's own UDP connections do)."""

    def __init__(self, url: str, receive: Any) -> None:
        scheme, _, where = url.partition("://")
        host, _, port = where.rpartition(":")
        if scheme not in ("udpin", "udpout") or not host or not port.isdigit():
            raise PeerError(f"the PX4 companion link takes udpin:// or udpout:// URLs, "
                            f"not {url!r}")
        self._receive = receive
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._peer: tuple[str, int] | None = None
        if scheme == "udpin":
            self._sock.bind((host, int(port)))
        else:
            self._sock.bind((host, 0))
            self._peer = (host, int(port))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavsdk-raw-link", daemon=True)

    @property
    def port(self) -> int:
        return int(self._sock.getsockname()[1])

    def start(self) -> None:
        self._thread.start()

    def send(self, data: bytes) -> None:
        peer = self._peer
        if peer is None:
            return  # udpin: nobody has spoken yet
        try:
            self._sock.sendto(data, peer)
        except OSError:  # the peer gone (ICMP refused), or closed: MAVSDK's thread goes on
            return

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self._sock], [], [], 0.1)
            if not ready:
                continue
            try:
                data, addr = self._sock.recvfrom(4096)
            except OSError:
                continue
            if self._peer is None or self._peer != addr:
                self._peer = (addr[0], int(addr[1]))
            self._receive(data)

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._sock.close()


def _frame_ids(data: bytes) -> tuple[int, int, int, int] | None:
    """(msgid, sysid, compid, seq) of one MAVLink 2 (or 1) frame, from its header."""
    if len(data) >= 10 and data[0] == 0xFD:
        return data[7] | data[8] << 8 | data[9] << 16, data[5], data[6], data[4]
    if len(data) >= 6 and data[0] == 0xFE:
        return data[5], data[3], data[4], data[2]
    return None


def _params(m: Any) -> list[float]:
    """A COMMAND_LONG's param1..param7."""
    return [float(getattr(m, f"param{i}")) for i in range(1, 8)]


@dataclass
class _Resend:
    """A DO item PX4 re-sends as COMMAND_LONG until someone ACKs it."""

    item: PeerItem
    confirmation: int
    due_s: float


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
    # --- the PX4 personality
    armed: bool = False
    in_mission_mode: bool = False
    mission_complete: bool = False
    #: the mission holds items PX4 refuses (MAVSDK stored and ACKed it): not flown
    refused: bool = False
    refused_uploads: int = 0
    mission_current_now: bool = False  # an upload: PX4 sends MISSION_CURRENT at once
    do_run_seq: int | None = None  # the DO item whose action has run
    last_reached: int | None = None
    resends: list[_Resend] = field(default_factory=list)
    #: what PX4's flight texts have said so far (armed, flying, the take-off items)
    said_armed: bool = False
    said_flying: bool = False
    said_climb_seq: int | None = None
    said_takeoff_seq: int | None = None
    #: the companion's SET_MESSAGE_INTERVALs not ACKed yet, in order: for MISSION_CURRENT?
    interval_requests: deque[bool] = field(default_factory=deque)


class MavsdkAutopilot:
    """An autopilot component made of MAVSDK server plugins, serving a mission.

    ``companion``: MAVSDK URL of the link to the payload app; ``gcs``: further links (GCSs,
    observers). :meth:`start` connects and starts the vehicle thread; :meth:`stop` tears it all
    down (also as a context manager). ``streams``: the message ids whose SET_MESSAGE_INTERVAL
    requests are honoured (ATTITUDE_QUATERNION, MISSION_CURRENT); ``frozenset()`` gives the
    behaviour of a bare MAVSDK autopilot, which ACKs such requests but streams nothing.
    ``personality="px4"``: PX4's behaviour towards a companion (module docstring); its
    streams are PX4's defaults and ``streams`` is not used; ``do_item_s`` defaults to 20 ms.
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
        do_item_s: float | None = None,
        streams: frozenset[int] = STREAMABLE,
        personality: str = "mavsdk",
    ) -> None:
        if personality not in PERSONALITIES:
            raise PeerError(f"personality {personality!r}: one of {', '.join(PERSONALITIES)}")
        self.personality = personality
        self.px4 = personality == "px4"
        self.companion_url = companion
        self.gcs_urls = tuple(gcs)
        self.params = dict(DEFAULT_PARAMS if params is None else params)
        self.hover = hover or Hover()
        self.position_period_s = 1.0 / position_rate_hz
        self.euler_period_s = 1.0 / euler_rate_hz
        self.nav_leg_s = nav_leg_s
        self.do_item_s = do_item_s if do_item_s is not None else \
            PX4_DO_ITEM_S if self.px4 else 0.2
        self.streams = PX4_STREAMABLE if self.px4 else streams & STREAMABLE
        self._lock = threading.Condition()
        self._state = _State()
        if self.px4:  # PX4's Onboard-link defaults, unasked
            self._state.intervals_s = dict(ONBOARD_DEFAULT_STREAMS_S)
        self._raw: _RawUdpLink | None = None
        self._codec = mav.MAVLink(None)  # re-packs the companion link's corrected messages
        self._codec_lock = threading.Lock()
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
        urls = [self.companion_url, *self.gcs_urls]
        if self.px4:  # the companion link over MAVSDK's raw connection (module docstring)
            try:
                self._raw = _RawUdpLink(self.companion_url, self._from_companion)
            except (OSError, PeerError) as exc:
                self.stop()
                raise PeerError(f"companion link {self.companion_url!r}: {exc}") from exc
            urls[0] = "raw://"
        for url in urls:
            result = self._mavsdk.add_any_connection_with_forwarding(url, ForwardingOption.ON)
            if result.name != "SUCCESS":
                self.stop()
                raise PeerError(f"MAVSDK could not open {url!r}: {result.name}")
        if self._raw is not None:
            self._mavsdk.subscribe_raw_bytes_to_be_sent(self._to_companion)
            self._raw.start()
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
        commands = [MAV_CMD_SET_MESSAGE_INTERVAL, MAV_CMD_MISSION_START]
        if self.px4:
            # PX4's modes through MAVSDK's own PX4 mode handling; on the ground: AUTO.LOITER
            p["action"].set_allowable_flight_modes(AllowableFlightModes(
                can_auto_mode=True, can_guided_mode=True, can_stabilize_mode=True,
                can_auto_rtl_mode=True, can_auto_takeoff_mode=True, can_auto_land_mode=True,
                can_auto_loiter_mode=True))
            p["action"].set_flight_mode(FlightMode.HOLD)
            p["action"].subscribe_flight_mode_change(self._on_flight_mode)
            p["action"].subscribe_arm_disarm(self._on_arm_disarm)
            p["direct"].subscribe_message("COMMAND_ACK", self._on_command_ack)
            commands.append(MAV_CMD_REQUEST_MESSAGE)
        for cmd in commands:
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
        if self._raw is not None:  # first: nothing more is passed to a MAVSDK going away
            self._raw.close()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None
        self._raw = None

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

    @property
    def companion_port(self) -> int:
        """The local UDP port of the PX4 personality's companion link (its raw link)."""
        if self._raw is None:
            raise PeerError("only the PX4 personality carries the companion link itself")
        return self._raw.port

    @property
    def refused_uploads(self) -> int:
        """PX4 personality: uploads PX4 would have refused (MAV_MISSION_UNSUPPORTED) that
        MAVSDK's mission server stored and ACKed."""
        with self._lock:
            return self._state.refused_uploads

    def wait_for_mission(self, count: int, timeout_s: float) -> list[PeerItem]:
        """Block until a mission of ``count`` items was uploaded to us."""
        with self._lock:
            if not self._lock.wait_for(lambda: len(self._state.mission) == count, timeout_s):
                raise PeerError(f"no {count}-item mission uploaded within {timeout_s:g} s "
                                f"(have {len(self._state.mission)})")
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
        with self._lock:
            if not self._lock.wait_for(lambda: self._state.current_changes != before,
                                       timeout_s):
                raise PeerError(f"MAVSDK did not move past item {seq} in {timeout_s:g} s")
            assert self._state.current_seq is not None
            return self._state.current_seq

    def advance_to(self, seq: int, timeout_s: float = 5.0) -> None:
        """Complete items until ``seq`` is current."""
        for left in for_duration(timeout_s):
            if (self.current_seq or 0) >= seq:
                return
            self.complete_current_item(max(0.1, left))
        if (self.current_seq or 0) < seq:
            raise PeerError(f"mission did not reach item {seq} in {timeout_s:g} s")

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
        refused = any(i.command in REFUSED_ITEMS for i in items)
        with self._lock:
            st = self._state
            st.mission = items
            st.missions_received += 1
            st.auto_run = False
            st.advancing = False
            st.mission_complete = False
            st.refused = self.px4 and refused
            st.refused_uploads += int(st.refused)
            st.mission_current_now = True
            st.do_run_seq = None
            st.last_reached = None
            st.resends = []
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
            self._state.mission_complete = False
            self._state.mission_current_now = True
            self._lock.notify_all()

    def _on_command(self, msg: MavlinkMessage, _ud: Any) -> None:
        self._work.put(msg)

    def _on_flight_mode(self, result: Any, mode: Any, _ud: Any) -> None:
        if result.name == "SUCCESS":
            with self._lock:
                self._state.in_mission_mode = mode == FlightMode.MISSION

    def _on_arm_disarm(self, result: Any, arm: Any, _ud: Any) -> None:
        if result.name == "SUCCESS":
            with self._lock:
                self._state.armed = bool(arm.arm)

    def _on_command_ack(self, msg: MavlinkMessage, _ud: Any) -> None:
        """Someone ACKed a command PX4 re-sends: it stops re-sending it."""
        try:
            command = int(json.loads(msg.fields_json).get("command", -1))
        except ValueError:
            return
        with self._lock:
            self._state.resends = [r for r in self._state.resends
                                   if r.item.command != command]

    # --- the PX4 personality's companion link (MAVSDK's raw connection) -------------------
    def _from_companion(self, data: bytes) -> None:
        """Bytes from the companion into MAVSDK; note a SET_MESSAGE_INTERVAL for
        MISSION_CURRENT, whose ACK PX4 sends FAILED."""
        ids = _frame_ids(data)
        if ids is not None and ids[0] == mav.MAVLINK_MSG_ID_COMMAND_LONG:
            m = self._decode(data)
            # the ones MAVSDK answers (to us: system 1 or all, component 1 or all)
            if m is not None and m.command == MAV_CMD_SET_MESSAGE_INTERVAL \
                    and m.target_system in (0, 1) and m.target_component in (0, 1):
                with self._lock:
                    self._state.interval_requests.append(
                        math.isfinite(m.param1) and int(m.param1) == MSG_ID_MISSION_CURRENT)
        mavsdk = self._mavsdk
        if mavsdk is not None:
            mavsdk.pass_received_raw_bytes(data)

    def _to_companion(self, data: bytes) -> None:
        """MAVSDK's bytes for the companion link, with its HEARTBEAT, MISSION_CURRENT and one
        COMMAND_ACK put right as PX4 sends them (module docstring)."""
        raw = self._raw
        if raw is None:
            return
        ids = _frame_ids(data)
        if ids is not None and ids[1:3] == (1, 1) and ids[0] == mav.MAVLINK_MSG_ID_STATUSTEXT:
            return  # PX4's Onboard link carries no STATUSTEXT
        if ids is None or ids[1:3] != (1, 1) or ids[0] not in (
                mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_MISSION_CURRENT,
                mav.MAVLINK_MSG_ID_COMMAND_ACK, mav.MAVLINK_MSG_ID_COMMAND_LONG):
            raw.send(data)
            return
        m = self._decode(data)
        if m is None:
            raw.send(data)
            return
        kind = m.get_type()
        if kind == "MISSION_CURRENT" and m.total == 0 and m.mission_state == 0:
            return  # MissionRawServer's own (PX4's never have total 0): the stand-in sends PX4's
        if kind == "HEARTBEAT":
            armed = m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
            m.type, m.autopilot = PX4_MAV_TYPE, mav.MAV_AUTOPILOT_PX4
            m.base_mode = PX4_BASE_MODE | armed
            m.system_status = PX4_ACTIVE if armed else PX4_STANDBY
        elif kind == "COMMAND_ACK" and m.command == MAV_CMD_SET_MESSAGE_INTERVAL:
            with self._lock:
                pending = self._state.interval_requests
                for_mission_current = pending.popleft() if pending else False
            if not for_mission_current:
                raw.send(data)
                return
            m.result = MAV_RESULT_FAILED
        elif kind == "COMMAND_LONG" and NAN_MARKER in _params(m):
            for i, v in enumerate(_params(m), start=1):
                if v == NAN_MARKER:
                    setattr(m, f"param{i}", math.nan)
        else:
            raw.send(data)
            return
        with self._codec_lock:
            self._codec.seq, self._codec.srcSystem, self._codec.srcComponent = ids[3], 1, 1
            raw.send(bytes(m.pack(self._codec)))

    def _decode(self, data: bytes) -> Any:
        with self._codec_lock:
            try:
                return self._codec.decode(bytearray(data))
            except Exception:  # not one whole frame: passed on as it is
                return None

    # --- the vehicle thread ---------------------------------------------------------------
    def _run(self) -> None:
        next_position = next_euler = 0.0
        next_stream: dict[int, float] = {}
        next_step: float | None = None
        publish = {MSG_ID_ATTITUDE_QUATERNION: self._publish_attitude,
                   MSG_ID_MISSION_CURRENT: self._publish_mission_current,
                   MSG_ID_HIGHRES_IMU: self._publish_highres_imu}
        while not self._stop.is_set():
            now = time.monotonic()
            while True:
                try:
                    self._handle_command(self._work.get_nowait())
                except queue.Empty:
                    break
            if self.px4:
                self._px4_tick(now)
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

    def _flying(self) -> bool:
        """Walking the mission: asked to (MISSION_START), or PX4 armed in AUTO.MISSION with a
        mission it would have stored, not yet complete. Call with the lock held."""
        st = self._state
        if st.current_seq is None:
            return False
        if not self.px4:
            return st.auto_run
        return (st.auto_run or (st.armed and st.in_mission_mode)) and not st.refused \
            and not st.mission_complete

    def _auto_step(self, now: float, next_step: float | None) -> float | None:
        with self._lock:
            running = self._flying() and not self._state.advancing
            mission = self._state.mission
            seq = self._state.current_seq
        if not running or seq is None:
            return None
        item = mission[seq] if seq < len(mission) else None
        if self.px4 and item is not None and not item.is_nav:
            self._px4_run_do(item, now)  # PX4 runs a DO item as the mission reaches it
        dwell = self.nav_leg_s if item is None or item.is_nav else self.do_item_s
        if next_step is None:
            return now + dwell
        if now < next_step:
            return next_step
        if seq + 1 >= len(mission):
            self._complete_current(last=True)
            with self._lock:
                self._state.auto_run = False
            if self.px4:
                self._px4_finish(mission[seq])
            return None
        self._complete_current(last=False)
        if self.px4:
            with self._lock:
                self._state.last_reached = seq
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
        if command == MAV_CMD_REQUEST_MESSAGE:
            if int(fields.get("param1", 0)) != MSG_ID_MISSION_CURRENT:
                return  # TelemetryServer answers HOME_POSITION; PX4's others are not here
            result = MAV_RESULT_DENIED  # PX4 (its MISSION_CURRENT streams at 1 Hz anyway)
        elif command == MAV_CMD_MISSION_START:
            if self.current_seq is None:
                result = MAV_RESULT_DENIED
            else:
                self.start_mission()
                result = MAV_RESULT_ACCEPTED
        else:
            result = MAV_RESULT_UNSUPPORTED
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
        and MAVSDK's messages never disagree; in PX4's with the PX4 personality."""
        if self.px4:
            self._publish_px4_mission_current()
            return
        with self._lock:
            seq = None if self._state.advancing else self._state.current_seq
        if seq is not None:
            self._send("MISSION_CURRENT", {"seq": seq, "total": 0, "mission_state": 0,
                                           "mission_mode": 0})

    # --- the PX4 personality's vehicle side -----------------------------------------------
    def _px4_tick(self, now: float) -> None:
        """PX4's MISSION_CURRENT right after an upload, and its COMMAND_LONG re-sends."""
        with self._lock:
            st = self._state
            now_mc, st.mission_current_now = st.mission_current_now, False
            due = [r for r in st.resends if now >= r.due_s]
            for r in due:
                r.confirmation += 1
                r.due_s = now + RESEND_PERIOD_S
            st.resends = [r for r in st.resends if r.confirmation <= RESEND_RETRIES]
        if now_mc:
            self._publish_px4_mission_current()
        for r in due:
            self._send_command_long(r.item, r.confirmation - 1)
        for text in self._px4_flight_texts():
            self.status_text(text)

    def _px4_flight_texts(self) -> list[str]:
        """PX4's texts for what changed since the last tick: armed, the mission executing, a
        take-off item started and done (the landing's come with it, :meth:`_px4_finish`)."""
        texts = []
        with self._lock:
            st = self._state
            if st.armed and not st.said_armed:
                texts.append(TEXT_ARMED)
            st.said_armed = st.armed
            flying = self._flying()
            if flying and not st.said_flying:
                texts.append(TEXT_EXECUTING)
            st.said_flying = flying
            seq, reached, mission = st.current_seq, st.last_reached, st.mission
            if flying and seq is not None and seq < len(mission) and \
                    mission[seq].command == mav.MAV_CMD_NAV_TAKEOFF and st.said_climb_seq != seq:
                texts.append(text_climb(mission[seq].z))
                st.said_climb_seq = seq
            if reached is not None and reached < len(mission) and \
                    mission[reached].command == mav.MAV_CMD_NAV_TAKEOFF and \
                    st.said_takeoff_seq != reached:
                texts.append(TEXT_TAKEOFF_DETECTED)
                st.said_takeoff_seq = reached
        return texts

    def _px4_run_do(self, item: PeerItem, now: float) -> None:
        """Once per DO item as it becomes current: what PX4 re-sends goes out to (1, 0)."""
        with self._lock:
            st = self._state
            if st.do_run_seq == item.seq:
                return
            st.do_run_seq = item.seq
        if item.command in RESENT_COMMANDS:
            self._px4_resend(item, now)

    def _px4_resend(self, item: PeerItem, now: float) -> None:
        """Send ``item`` as COMMAND_LONG to (1, 0) now, and again until ACKed (1..3)."""
        with self._lock:
            st = self._state
            st.resends = [r for r in st.resends if r.item.command != item.command]
            st.resends.append(_Resend(item, 1, now + FIRST_RESEND_S))
        self._send_command_long(item, 0)

    def _send_command_long(self, item: PeerItem, confirmation: int) -> None:
        params = [item.param1, item.param2, item.param3, item.param4, float(item.x),
                  float(item.y), item.z]
        fields: dict[str, Any] = {
            "target_system": 1, "target_component": 0, "command": item.command,
            "confirmation": confirmation}
        for i, v in enumerate(params, start=1):
            fields[f"param{i}"] = v if math.isfinite(v) else NAN_MARKER
        self._send("COMMAND_LONG", fields, target=(1, 0))

    def _px4_finish(self, last: PeerItem) -> None:
        """The last item reached: complete; a landing disarms, with PX4's texts; the mode
        stays AUTO.MISSION."""
        with self._lock:
            self._state.mission_complete = True
            self._state.last_reached = last.seq
        if last.command == mav.MAV_CMD_NAV_LAND:
            self.status_text(TEXT_LANDING_DETECTED)
            for command in LANDING_COMMANDS:  # camera triggering off (p1 0), as PX4
                self._px4_resend(PeerItem(-1, 0, command, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0),
                                 time.monotonic())
            self.status_text(TEXT_MISSION_FINISHED)
            self._plugins["action"].set_armed_state(False)
            with self._lock:
                self._state.armed = False
            self.status_text(TEXT_DISARMED)

    def _publish_px4_mission_current(self) -> None:
        with self._lock:
            st = self._state
            n = len(st.mission)
            seq = min(st.current_seq or 0, max(n - 1, 0))
            state = MISSION_NONE if n == 0 else MISSION_COMPLETE if st.mission_complete \
                else MISSION_ACTIVE if self._flying() else MISSION_NOT_STARTED
            mode = 1 if st.in_mission_mode else 2
            reached = st.last_reached
        self._send("MISSION_CURRENT", {"seq": seq, "total": n or NO_MISSION_TOTAL,
                                       "mission_state": state, "mission_mode": mode})
        if reached is not None:  # PX4 repeats the last one reached with it
            self._send("MISSION_ITEM_REACHED", {"seq": reached})

    def _publish_highres_imu(self) -> None:
        """HIGHRES_IMU of the hover: specific force (m/s², body FRD), gyros 0."""
        f = specific_force_from_accel_ned(quat_wxyz_to_matrix(
            np.asarray(self.hover.q_wxyz_ned_body)), np.zeros(3))
        self._send("HIGHRES_IMU", {
            "time_usec": self._time_boot_ms() * 1000, "xacc": float(f[0]),
            "yacc": float(f[1]), "zacc": float(f[2]), "xgyro": 0.0, "ygyro": 0.0,
            "zgyro": 0.0, "xmag": 0.0, "ymag": 0.0, "zmag": 0.0, "abs_pressure": 0.0,
            "diff_pressure": 0.0, "pressure_alt": 0.0, "temperature": 0.0,
            "fields_updated": 0x3F, "id": 0})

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
    ap.add_argument("--personality", choices=PERSONALITIES, default="mavsdk",
                    help="px4: behave as PX4 does towards a companion (module docstring)")
    args = ap.parse_args(argv)
    done = threading.Event()
    signal.signal(signal.SIGINT, lambda *_a: done.set())
    signal.signal(signal.SIGTERM, lambda *_a: done.set())
    with MavsdkAutopilot(args.companion, args.gcs, nav_leg_s=args.nav_leg_s,
                         personality=args.personality):
        done.wait()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
