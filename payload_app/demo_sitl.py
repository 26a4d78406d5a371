"""`continuum-payload demo --sitl PATH`: the perching demo with a real ArduCopter SITL as the
autopilot instead of the mocked one.

The demo starts SITL itself in a temporary folder (ArduPilot's ``copter.parm`` next to the
binary as defaults, plus ours: AUTO_OPTIONS 7 so it arms and takes off in AUTO without an RC
transmitter), connects its own GCS peer to SERIAL0 (SITL opens nothing else before that),
runs the payload service on SERIAL1 with the emulated servos, IMU and bar, uploads the perching
mission the product plans (:func:`payload_app.mission_plans.perching_mission`: the perch point
10 m north of home, the approach point 1.5 m before it, the arm deployed there, the slow leg
onto the bar, NAV_SCRIPT_TIME action 36 = perch for 20 s, back, land), arms in AUTO and shows
the live view until the vehicle has landed and disarmed. Then it stops
the service and SITL, removes the folder and prints its summary. SERIAL2 (TCP 5763 + 10·I) is
free for the user's own GCS (MAVProxy: ``mavproxy.py --master tcp:127.0.0.1:5763``).

The bar is fixed in the world at the perch waypoint (:func:`perch_bar`, placed once SITL has
its EKF origin and has armed): the demo's GCS peer asks SITL for LOCAL_POSITION_NED at
:data:`POSITION_RATE_HZ` and GPS_GLOBAL_ORIGIN (to put the waypoint into that local frame), and
the emulated world computes the bar in the arm's base frame from that position and the
attitude the payload receives (ATTITUDE_QUATERNION). The arm meets the bar only because
SITL flew the vehicle onto it, on the mission's slow final leg; the summary says where the
vehicle was at the contact.
"""

from __future__ import annotations

import contextlib
import math
import shutil
import signal
import tempfile
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from payload_app.config import Config
from payload_app.mission_plans import MissionItem, north_east_m
from payload_app.sim.perch_bar import WorldBar

PERCH_ITEM_S = 20
TAKEOFF_ALT_M = 5.0
WAYPOINT_NORTH_M = 10.0
APPROACH_HEADING_DEG = 0.0
#: LOCAL_POSITION_NED on the demo's GCS link (SERIAL0), for the world's bar
POSITION_RATE_HZ = 20.0
#: the bar fixed at the waypoint: its face across the approach, wide and tall enough for the
#: vehicle's hover error (a few cm), 5 cm deep; its spring is the base-frame bar's
BAR_WIDTH_M = 1.0
BAR_HEIGHT_M = 0.2
BAR_DEPTH_M = 0.1
#: where ArduCopter stops after the slow final leg (APPROACH_SPEED_M_S): 0.06 m past the perch
#: point, ±0.02 m through NAV_SCRIPT_TIME (SITL, 0.2 m/s)
STOP_PAST_PERCH_POINT_M = 0.06
#: how far the deployed arm's tip is meant to end inside the bar's face there (m): the
#: compliant approach gives way by a few centimetres before the force builds (with 0.03 m the
#: contact came only from the vehicle's wobble in the hold, 17 s late, at 0.20 N; SITL), and
#: the contact (the threshold) comes on the way in
PRESS_M = 0.05
#: how near the waypoint the vehicle must be at the contact for the summary to say "at the
#: waypoint" (m)
AT_WAYPOINT_M = 0.5
#: time the vehicle gets to be ready to arm (GPS/EKF: 20–30 s at speedup 1) and to fly the plan
ARM_TIMEOUT_S = 120.0
DEFAULT_DURATION_S = 240.0


def sitl_perch_mission(cfg: Config) -> list[MissionItem]:
    """The product's ArduPilot perching mission (:func:`perching_mission`) for a perch point
    :data:`WAYPOINT_NORTH_M` north of SITL's home at :data:`TAKEOFF_ALT_M`, approached
    northwards: the bar's height there is the deployed tip's."""
    from payload_app.mission_plans import offset_deg, perching_mission
    from payload_app.sitl import HOME

    lat, lon = offset_deg(HOME[0], HOME[1], 0.0, WAYPOINT_NORTH_M)
    below = float(_tip_base_m(cfg)[2])  # the deployed tip below the base
    return perching_mission(bar_lat_deg=lat, bar_lon_deg=lon, bar_alt_m=TAKEOFF_ALT_M - below,
                            above_bar_m=below, heading_deg=APPROACH_HEADING_DEG,
                            perch_time_s=PERCH_ITEM_S,
                            threshold_n=cfg.perch.contact_threshold_n, autopilot="ardupilot",
                            approach_theta_deg=cfg.perch.approach_theta_deg)


def perch_point_seq(mission: list[MissionItem]) -> int:
    """The perch point: the waypoint just before the NAV_SCRIPT_TIME perch item."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    perch = next(i for i, it in enumerate(mission) if it.command == mav.MAV_CMD_NAV_SCRIPT_TIME)
    return max(i for i in range(perch) if mission[i].command == mav.MAV_CMD_NAV_WAYPOINT)


def _tip_base_m(cfg: Config) -> NDArray[np.float64]:
    """The tip at the approach configuration, in the arm's base frame (m)."""
    from arm.kinematics import tip_position

    return np.asarray(tip_position(np.radians([cfg.perch.approach_theta_deg,
                                               cfg.perch.approach_delta_deg]), cfg.arm))


def waypoint_ned_m(item: MissionItem, origin_e7: tuple[int, int],
                   home_down_m: float) -> NDArray[np.float64]:
    """A relative-altitude waypoint in the autopilot's local NED frame (m): north/east from
    its EKF origin (GPS_GLOBAL_ORIGIN), down from home's local down (where it armed)."""
    north, east = north_east_m(origin_e7[0] * 1e-7, origin_e7[1] * 1e-7, item.x * 1e-7,
                               item.y * 1e-7)
    return np.array([north, east, home_down_m - item.z])


def bar_past_perch_point_m(cfg: Config) -> float:
    """How far past the perch point the bar's face lies: where the deployed tip is
    :data:`PRESS_M` inside it once ArduCopter has stopped (:data:`STOP_PAST_PERCH_POINT_M`)."""
    return float(_tip_base_m(cfg)[0]) + STOP_PAST_PERCH_POINT_M - PRESS_M


def perch_bar(cfg: Config, waypoint_ned: NDArray[np.float64],
              heading_deg: float = APPROACH_HEADING_DEG) -> WorldBar:
    """The bar at the perch point, for a vehicle flying to it at ``heading_deg``: its face
    :func:`bar_past_perch_point_m` past the point across the approach, centred at the height
    of the arm's tip at the approach configuration, with the base-frame bar's stiffness."""
    s = cfg.sim
    tip = _tip_base_m(cfg)
    b = math.radians(heading_deg)
    ahead = bar_past_perch_point_m(cfg)
    face = np.asarray(waypoint_ned, dtype=float) + np.array(
        [ahead * math.cos(b), ahead * math.sin(b), float(tip[2])])
    return WorldBar(face_ned_m=(float(face[0]), float(face[1]), float(face[2])),
                    approach_bearing_deg=heading_deg, width_m=BAR_WIDTH_M,
                    height_m=BAR_HEIGHT_M, depth_m=BAR_DEPTH_M,
                    stiffness_n_per_m=s.bar_stiffness_n_per_m)


def _ned_text(p: NDArray[np.float64]) -> str:
    return f"N {p[0]:.2f} E {p[1]:.2f} D {p[2]:.2f} m"


class _Vehicle:
    """What the demo's GCS peer last heard of the vehicle (for the live view, the world's bar
    and the end). :meth:`observe` runs for every message as it arrives."""

    def __init__(self) -> None:
        self.armed = False
        self.was_armed = False
        self.mode = 0
        self.seq = 0
        self.alt_m = 0.0
        self.messages = 0
        self.origin_e7: tuple[int, int] | None = None  # GPS_GLOBAL_ORIGIN lat, lon
        self.home_down_m: float | None = None  # local down when it armed (home)
        self._position: NDArray[np.float64] | None = None  # LOCAL_POSITION_NED, m

    def observe(self, m: Any) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mav

        if (m.get_srcSystem(), m.get_srcComponent()) != (1, 1):
            return
        self.messages += 1
        kind = m.get_type()
        if kind == "HEARTBEAT":
            self.armed = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            if self.armed and not self.was_armed and self._position is not None:
                self.home_down_m = float(self._position[2])
            self.was_armed = self.was_armed or self.armed
            self.mode = int(m.custom_mode)
        elif kind == "MISSION_CURRENT":
            self.seq = int(m.seq)
        elif kind == "GLOBAL_POSITION_INT":
            self.alt_m = m.relative_alt / 1000.0
        elif kind == "LOCAL_POSITION_NED":
            self._position = np.array([m.x, m.y, m.z], dtype=float)  # one reference swap
        elif kind == "GPS_GLOBAL_ORIGIN":
            self.origin_e7 = (int(m.latitude), int(m.longitude))

    def position_ned_m(self) -> NDArray[np.float64] | None:
        """The vehicle's latest LOCAL_POSITION_NED (m; None before the first)."""
        return self._position

    @property
    def landed(self) -> bool:
        return self.was_armed and not self.armed

    def text(self) -> str:
        mode = {3: "AUTO", 4: "GUIDED", 5: "LOITER", 9: "LAND"}.get(self.mode, str(self.mode))
        state = "armed" if self.armed else "landed" if self.was_armed else "on the ground"
        return f"SITL {mode} item {self.seq}, {self.alt_m:.1f} m, {state}"


class _BarContact:
    """Where the vehicle was when the perch reached CONTACT (a perch-state listener)."""

    def __init__(self, vehicle: _Vehicle, world: Any) -> None:
        self._vehicle = vehicle
        self._world = world
        self.position_ned_m: NDArray[np.float64] | None = None
        self.true_force_n = 0.0
        self.mission_seq = 0

    def __call__(self, state: Any) -> None:
        if getattr(state, "name", "") == "CONTACT" and self.position_ned_m is None:
            self.position_ned_m = self._vehicle.position_ned_m()
            self.true_force_n = float(self._world.true_force_n)
            self.mission_seq = self._vehicle.seq

    def text(self, waypoint_ned: NDArray[np.float64] | None, bar: WorldBar | None) -> list[str]:
        if bar is None or waypoint_ned is None:
            return ["bar: never placed (SITL sent no GPS_GLOBAL_ORIGIN, or never armed)"]
        lines = [f"bar: fixed at {_ned_text(np.asarray(bar.face_ned_m))} (local NED, its face), "
                 f"at the perch waypoint {_ned_text(waypoint_ned)}"]
        p = self.position_ned_m
        if p is None:
            lines.append("bar contact: none")
        else:
            d = float(np.linalg.norm(p - waypoint_ned))
            where = "at the waypoint" if d <= AT_WAYPOINT_M else "away from the waypoint"
            lines.append(f"bar contact {where}: vehicle at {_ned_text(p)}, {d:.2f} m from "
                         f"the waypoint, during mission item {self.mission_seq}, true force "
                         f"{self.true_force_n:.2f} N")
        return lines


def run_sitl_demo(binary: str, cfg: Config, duration_s: float | None, log_dir: str,
                  plain: bool) -> int:
    """The demo on SITL; returns the exit code (0 ok, 1 a part failed, 2 a bad --sitl path)."""
    import sys

    from pymavlink.dialects.v20 import ardupilotmega as mav

    import payload_app.sim  # noqa: F401  (registers the world the emulated servos run against)
    from payload_app.assembly import StartupError
    from payload_app.cli import EXIT_THREAD_DIED
    from payload_app.live_view import LiveView, demo_summary
    from payload_app.runtime import PayloadService
    from payload_app.sitl import (
        AUTO_WITHOUT_RC,
        SITL_PARAMS,
        SitlError,
        SitlTimeoutError,
        check_binary,
        connect_gcs,
        copter_defaults,
        send_auto_and_arm,
        start_sitl,
        upload,
        wait_companion_port,
    )
    from payload_app.thread_guard import ThreadGuard

    try:
        binary = check_binary(binary)
    except SitlError as exc:
        print(f"continuum-payload: --sitl {exc}", file=sys.stderr)
        return 2
    duration = DEFAULT_DURATION_S if duration_s is None else (
        math.inf if duration_s == 0 else duration_s)
    work = Path(tempfile.mkdtemp(prefix="continuum-sitl-"))
    stop = threading.Event()

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    guard = ThreadGuard(on_fatal=lambda _fault: stop.set()).install()
    sitl = gcs = service = None
    vehicle = _Vehicle()
    mission = sitl_perch_mission(cfg)
    bar: WorldBar | None = None
    waypoint: NDArray[np.float64] | None = None
    contact: _BarContact | None = None
    t0 = time.monotonic()
    code = 0
    summary = ""
    try:
        sitl = start_sitl(binary, work, params=SITL_PARAMS + AUTO_WITHOUT_RC,
                          defaults=copter_defaults(binary))
        gcs = connect_gcs(sitl)
        gcs.wait(lambda m: m.get_type() == "HEARTBEAT"
                 and (m.get_srcSystem(), m.get_srcComponent()) == (1, 1), 60.0, "HEARTBEAT")
        wait_companion_port(sitl)
        gcs.listeners.append(vehicle.observe)
        gcs.request_streams({mav.MAVLINK_MSG_ID_MISSION_CURRENT: 500_000,
                             mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 500_000,
                             mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                                 round(1e6 / POSITION_RATE_HZ)})
        service = PayloadService(cfg, connection=f"tcp:127.0.0.1:{sitl.companion_port}",
                                 guard=guard)
        service.start()
        contact = _BarContact(vehicle, service.sim)
        service.on_perch_state.append(contact)
        view = LiveView(force_plain=plain)
        length = "until landed" if math.isfinite(duration) else "until Ctrl-C"
        view.message(f"demo on ArduCopter SITL (instance {sitl.instance}, {length}); your GCS "
                     f"can connect to tcp:127.0.0.1:{sitl.user_gcs_port}; logs in {log_dir}")
        phase, next_arm, arm_deadline, next_origin = "starting", 0.0, math.inf, 0.0
        with view:
            while not stop.is_set() and time.monotonic() - t0 < duration:
                msgs = gcs.pump(0.25)
                st = service.status()
                now = time.monotonic()
                if vehicle.origin_e7 is None and now >= next_origin:
                    gcs.conn.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                                   mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
                                                   0, 0, 0, 0, 0, 0)
                    next_origin = now + 3.0
                if (bar is None and vehicle.origin_e7 is not None
                        and vehicle.home_down_m is not None):
                    waypoint = waypoint_ned_m(mission[perch_point_seq(mission)],
                                              vehicle.origin_e7, vehicle.home_down_m)
                    bar = perch_bar(cfg, waypoint)
                    service.sim.place_bar(bar, vehicle.position_ned_m)
                    view.message(f"bar fixed at {_ned_text(np.asarray(bar.face_ned_m))} "
                                 f"(local NED), at the perch waypoint {_ned_text(waypoint)}")
                if phase == "starting" and st.ready:
                    result = upload(gcs, mission)
                    if result != mav.MAV_MISSION_ACCEPTED:
                        raise SitlError(f"SITL refused the perching mission: "
                                        f"MAV_MISSION_RESULT {result}")
                    view.message("mission uploaded; arming in AUTO (SITL's GPS and EKF "
                                 "settle 20-30 s after start)")
                    phase, arm_deadline = "arming", now + ARM_TIMEOUT_S
                if phase == "arming":
                    if any(m.get_type() == "COMMAND_ACK"
                           and m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM
                           and m.result == mav.MAV_RESULT_ACCEPTED for m in msgs):
                        phase = "flying"
                        view.message("armed in AUTO: the mission flies")
                    elif now > arm_deadline:
                        texts = [m.text for m in gcs.seen if m.get_type() == "STATUSTEXT"]
                        raise SitlTimeoutError(f"SITL never armed in AUTO within "
                                               f"{ARM_TIMEOUT_S:g} s: {texts[-5:]}")
                    elif now >= next_arm:  # again until the pre-arm checks pass
                        send_auto_and_arm(gcs)
                        next_arm = now + 3.0
                view.update(st, {"vehicle": vehicle.text()})
                if vehicle.landed and math.isfinite(duration):
                    break
    except (SitlError, SitlTimeoutError, StartupError, OSError) as exc:
        print(f"continuum-payload: demo on SITL: {exc}", file=sys.stderr)
        code = 1
    finally:
        if service is not None:
            summary = demo_summary(service, vehicle, time.monotonic() - t0)
            service.stop()
        if gcs is not None:
            with contextlib.suppress(Exception):
                gcs.close()
        if sitl is not None:
            sitl.stop()
        for s, h in previous.items():
            signal.signal(s, h)
        guard.uninstall()
        shutil.rmtree(work, ignore_errors=True)
    if summary:
        lines = [summary, *(contact.text(waypoint, bar) if contact is not None else []),
                 f"vehicle: {vehicle.text()}"]
        if code == 0 and math.isfinite(duration) and not vehicle.landed:
            lines.append(f"the vehicle had not landed when the demo ended ({duration:g} s)")
        print("\n".join(lines))
    if guard.fatal_fault is not None:
        print(f"continuum-payload: demo ended early: thread {guard.fatal_fault.text}",
              file=sys.stderr)
        return EXIT_THREAD_DIED
    return code
