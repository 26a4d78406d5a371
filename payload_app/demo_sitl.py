"""`continuum-payload demo --sitl PATH`: the perching demo with a real ArduCopter SITL as the
autopilot instead of the mocked one.

The demo starts SITL itself in a temporary folder (ArduPilot's ``copter.parm`` next to the
binary as defaults, plus ours: AUTO_OPTIONS 7 so it arms and takes off in AUTO without an RC
transmitter), connects its own GCS peer to SERIAL0 (SITL opens nothing else before that),
runs the payload service on SERIAL1 with the emulated servos, IMU and bar, uploads the perching
mission (take-off, a waypoint 10 m north, NAV_SCRIPT_TIME action 36 = perch for 20 s, land),
arms in AUTO and shows the live view until the vehicle has landed and disarmed. Then it stops
the service and SITL, removes the folder and prints its summary. SERIAL2 (TCP 5763 + 10·I) is
free for the user's own GCS (MAVProxy: ``mavproxy.py --master tcp:127.0.0.1:5763``).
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

from payload_app.config import Config
from payload_app.mission_plans import MissionItem

PERCH_ITEM_S = 20.0
TAKEOFF_ALT_M = 5.0
WAYPOINT_NORTH_M = 10.0
#: time the vehicle gets to be ready to arm (GPS/EKF: 20–30 s at speedup 1) and to fly the plan
ARM_TIMEOUT_S = 120.0
DEFAULT_DURATION_S = 240.0


def sitl_perch_mission(contact_threshold_n: float) -> list[MissionItem]:
    """Home, take off, a waypoint north of home, perch there (NAV_SCRIPT_TIME action 36), land
    — the encoding that survives ArduPilot's mission storage (README, "Missions")."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from payload_app.mission_follow import CMD_ARM_PERCH, nav_script_time_code
    from payload_app.sitl import home_e7

    lat, lon = home_e7()
    north = round(WAYPOINT_NORTH_M / 111_111.0 * 1e7)
    rel = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    return [
        MissionItem(mav.MAV_CMD_NAV_WAYPOINT, x=lat, y=lon, frame=mav.MAV_FRAME_GLOBAL),
        MissionItem(mav.MAV_CMD_NAV_TAKEOFF, z=TAKEOFF_ALT_M, frame=rel),
        MissionItem(mav.MAV_CMD_NAV_WAYPOINT, x=lat + north, y=lon, z=TAKEOFF_ALT_M, frame=rel),
        MissionItem(mav.MAV_CMD_NAV_SCRIPT_TIME, nav_script_time_code(CMD_ARM_PERCH),
                    PERCH_ITEM_S, contact_threshold_n, 30.0, frame=mav.MAV_FRAME_MISSION),
        MissionItem(mav.MAV_CMD_NAV_LAND, x=lat + north, y=lon, frame=rel),
    ]


class _Vehicle:
    """What the demo's GCS peer last heard of the vehicle (for the live view and the end)."""

    def __init__(self) -> None:
        self.armed = False
        self.was_armed = False
        self.mode = 0
        self.seq = 0
        self.alt_m = 0.0
        self.messages = 0

    def update(self, msgs: list[Any]) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mav

        for m in msgs:
            if (m.get_srcSystem(), m.get_srcComponent()) != (1, 1):
                continue
            self.messages += 1
            kind = m.get_type()
            if kind == "HEARTBEAT":
                self.armed = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
                self.was_armed = self.was_armed or self.armed
                self.mode = int(m.custom_mode)
            elif kind == "MISSION_CURRENT":
                self.seq = int(m.seq)
            elif kind == "GLOBAL_POSITION_INT":
                self.alt_m = m.relative_alt / 1000.0

    @property
    def landed(self) -> bool:
        return self.was_armed and not self.armed

    def text(self) -> str:
        mode = {3: "AUTO", 4: "GUIDED", 5: "LOITER", 9: "LAND"}.get(self.mode, str(self.mode))
        state = "armed" if self.armed else "landed" if self.was_armed else "on the ground"
        return f"SITL {mode} item {self.seq}, {self.alt_m:.1f} m, {state}"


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
        gcs.request_streams({mav.MAVLINK_MSG_ID_MISSION_CURRENT: 500_000,
                             mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 500_000})
        service = PayloadService(cfg, connection=f"tcp:127.0.0.1:{sitl.companion_port}",
                                 guard=guard)
        service.start()
        view = LiveView(force_plain=plain)
        length = "until landed" if math.isfinite(duration) else "until Ctrl-C"
        view.message(f"demo on ArduCopter SITL (instance {sitl.instance}, {length}); your GCS "
                     f"can connect to tcp:127.0.0.1:{sitl.user_gcs_port}; logs in {log_dir}")
        phase, next_arm, arm_deadline = "starting", 0.0, math.inf
        with view:
            while not stop.is_set() and time.monotonic() - t0 < duration:
                msgs = gcs.pump(0.25)
                vehicle.update(msgs)
                st = service.status()
                now = time.monotonic()
                if phase == "starting" and st.ready:
                    result = upload(gcs, sitl_perch_mission(cfg.perch.contact_threshold_n))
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
        lines = [summary, f"vehicle: {vehicle.text()}"]
        if code == 0 and math.isfinite(duration) and not vehicle.landed:
            lines.append(f"the vehicle had not landed when the demo ended ({duration:g} s)")
        print("\n".join(lines))
    if guard.fatal_fault is not None:
        print(f"continuum-payload: demo ended early: thread {guard.fatal_fault.text}",
              file=sys.stderr)
        return EXIT_THREAD_DIED
    return code
