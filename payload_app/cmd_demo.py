"""`continuum-payload demo`: the whole app on simulated hardware with a mocked autopilot.

Emulated servos (Dynamixel Protocol 2.0 on a pty, the arm plant behind them) and IMU (BNO08x
UART-RVC on a pty, fed from the plant and the vehicle attitude), the payload service, and a
mocked ArduPilot on loopback that the service talks to over TCP (like SITL's SERIAL1) and that
routes a GCS link (default ``udpout:127.0.0.1:14550``: MAVProxy or QGroundControl on this
machine see and command the arm).

Scenario ``perch``: the vehicle takes off, flies to the bar and runs a NAV_SCRIPT_TIME item for
the payload (command 31012 = ARM_PERCH): the service follows MISSION_CURRENT, deploys the arm,
the vehicle approaches the bar, contact is detected, the arm grips (PERCHED), and before the
item's timeout ends it releases and stows; the vehicle then leaves and lands. Scenario ``idle``
flies nothing and waits for GCS commands.

The world has physics a flight brings: the arm carries a 40 g tip mass (``arm.tip_mass_kg``),
whose weight the plant applies in the tilting base from the mocked autopilot's own scripted
motion, and the vehicle leans nose-down by :data:`APPROACH_LEAN_DEG` as it flies to the bar
(leaning into a headwind: the tilt changes the direction of gravity in the arm's base), then
levels again as it backs off. The estimate removes the self-load from the attitude it
receives, so the contact is still detected on the bar's force alone.

Threads: the demo follows the service's thread rule (:mod:`payload_app.thread_guard`). A thread
of the simulated world that dies (mocked autopilot, servo or IMU emulator, sim world) is not
restarted: the demo says so, stops and exits 70.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import signal
import sys
import tempfile
import threading
import time
import tomllib
from importlib import resources
from types import FrameType
from typing import Any

import numpy as np

from payload_app.config import Config, ConfigError, parse_config

#: The demo's config: the packaged ``payload_app/demo.toml`` (``configs/demo.toml`` links to it).
DEMO_CONFIG_TOML = "demo.toml"
DEMO_CONFIG: dict[str, dict[str, Any]] = tomllib.loads(
    resources.files("payload_app").joinpath(DEMO_CONFIG_TOML).read_text("utf-8"))

PERCH_ITEM_TIMEOUT_S = 16.0
#: how long the perch scenario runs on once its mission is complete and the arm stowed (s)
SCENARIO_TAIL_S = 1.0
#: how far the vehicle pitches nose-down on its way to the bar (deg)
APPROACH_LEAN_DEG = 12.0


def lean_into_approach(autopilot: Any, cfg: Config) -> Any:
    """A perch-state listener that flies the mocked autopilot's scripted motion with the
    emulated world's approach leg (same distance, duration and cosine profile as
    :meth:`payload_app.sim.world.SimWorld.fly_to`), leaning by :data:`APPROACH_LEAN_DEG` at
    the bar and levelling again on the way back."""
    import dataclasses

    base = autopilot.motion
    yaw = math.radians(base.heading_deg)
    span = cfg.sim.approach_time_s

    def on_state(state: Any) -> None:
        name = getattr(state, "name", str(state))
        if name not in ("APPROACH", "RELEASE", "ABORT"):
            return
        t = autopilot.now()
        now = autopilot.motion.state(t)
        lean_now = -math.degrees(now.roll_pitch_yaw_rad[1] - base.state(t).roll_pitch_yaw_rad[1])
        start = np.asarray(now.position_ned_m, dtype=float)
        if name == "APPROACH":
            d = cfg.sim.approach_distance_m
            target = np.asarray(base.hover_ned_m) + np.array([d * math.cos(yaw),
                                                              d * math.sin(yaw), 0.0])
            lean = APPROACH_LEAN_DEG
        else:
            target, lean = np.asarray(base.hover_ned_m, dtype=float), 0.0
        autopilot.motion = dataclasses.replace(
            base, hover_ned_m=tuple(float(x) for x in start),
            approach=(t, t + span, tuple(float(x) for x in target - start)),
            approach_lean_deg=(lean_now, lean))  # one reference swap: the mock reads it per message

    return on_state


def perch_mission(contact_threshold_n: float) -> list[Any]:
    """Take off, fly to the bar, perch there (NAV_SCRIPT_TIME action 36), leave, land."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from payload_app.mission_plans import MissionItem, perch_script_time_item

    return [
        MissionItem(command=mav.MAV_CMD_NAV_TAKEOFF, z=5.0),
        MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT, x=-353632000, y=1491652000, z=5.0),
        perch_script_time_item(PERCH_ITEM_TIMEOUT_S, contact_threshold_n),
        MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT, x=-353633000, y=1491653000, z=5.0),
        MissionItem(command=mav.MAV_CMD_NAV_LAND),
    ]


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "demo",
        help="the whole app on simulated hardware with a mocked autopilot",
        description="Run emulated servos and IMU, the arm plant, the payload service and a "
        "built-in mocked ArduPilot, with a live terminal view. MAVLink is routed to --mavlink "
        "(default udpout:127.0.0.1:14550) so MAVProxy/QGroundControl can watch and command.",
    )
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="end after S seconds at the latest (default: 40 for perch, 120 for "
                   "idle; 0 = run until Ctrl-C, as for `run`); the perch scenario ends by "
                   "itself once its mission is complete and the arm stowed")
    p.add_argument("--mavlink", default="udpout:127.0.0.1:14550", metavar="URL",
                   help="GCS-side link of the mocked autopilot (udpout:/udpin:/tcpin:HOST:PORT)")
    p.add_argument("--scenario", choices=["perch", "idle"], default="perch",
                   help="perch (default): the mocked autopilot flies a mission whose payload "
                   "item perches on the simulated bar (deploy, contact, grip, release, stow); "
                   "idle: it flies nothing and the arm waits for GCS commands")
    p.add_argument("--sitl", default=None, metavar="PATH",
                   help="fly the perch scenario with a real ArduCopter SITL binary at PATH "
                   "instead of the mocked autopilot: the demo starts and stops it in a "
                   "temporary folder and ends once the vehicle has landed (default duration "
                   "240 s); your GCS can connect to SITL's SERIAL2, tcp:127.0.0.1:5763")
    p.add_argument("--plain", action="store_true", help="plain lines even on a terminal")
    p.add_argument("--log-dir", default=None, metavar="DIR",
                   help="where the tlog and sample log go (default: a temporary directory)")
    p.set_defaults(func=run)


def demo_config(log_dir: str) -> Config:
    data = {k: dict(v) for k, v in DEMO_CONFIG.items()}
    data["log"]["directory"] = log_dir
    return parse_config(data)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    from mavlink_bridge.link import LinkUrlError
    from payload_app.assembly import StartupError
    from payload_app.cli import EXIT_THREAD_DIED
    from payload_app.live_view import LiveView, demo_summary
    from payload_app.runtime import PayloadService
    from payload_app.sim.mock_autopilot import MockAutopilot
    from payload_app.sim.vehicle_motion import HoverMotion
    from payload_app.thread_guard import ThreadGuard

    duration = args.duration if args.duration is not None else (
        40.0 if args.scenario == "perch" else 120.0)
    if not (math.isfinite(duration) and duration >= 0):
        print(f"continuum-payload: --duration must be a time >= 0 s (0 = until Ctrl-C), got "
              f"{duration:g}", file=sys.stderr)
        return 2
    if duration == 0:
        duration = math.inf  # 0 = until signalled, the same meaning as `run --duration 0`
    log_dir = args.log_dir or tempfile.mkdtemp(prefix="continuum-demo-")

    def forget_log_dir() -> None:  # a demo that never ran leaves no empty folder of ours
        if args.log_dir is None:
            with contextlib.suppress(OSError):
                os.rmdir(log_dir)
    try:
        cfg = demo_config(log_dir)
    except ConfigError as exc:
        forget_log_dir()
        print(f"continuum-payload: bad demo config: {exc}", file=sys.stderr)
        return 2
    if args.sitl is not None:
        if args.scenario != "perch":
            forget_log_dir()
            print("continuum-payload: --sitl flies the perch scenario only", file=sys.stderr)
            return 2
        from payload_app.demo_sitl import run_sitl_demo

        code = run_sitl_demo(args.sitl, cfg, args.duration, log_dir, args.plain)
        if code == 2:
            forget_log_dir()
        return code
    try:
        autopilot = MockAutopilot(companion="tcpin:127.0.0.1:0", gcs=(args.mavlink,),
                                  motion=HoverMotion(wobble_deg=cfg.sim.wobble_deg),
                                  nav_leg_s=3.0)
    except (LinkUrlError, OSError) as exc:
        forget_log_dir()
        print(f"continuum-payload: --mavlink {args.mavlink}: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    guard = ThreadGuard(on_fatal=lambda _fault: stop.set()).install()
    autopilot.start()
    def vehicle_now() -> tuple[Any, Any]:
        state = autopilot.motion.state(autopilot.now())
        return state.q_ned_body_wxyz, state.accel_ned_mps2

    service = PayloadService(cfg, connection=autopilot.companion_url, guard=guard,
                             vehicle_for_sim=vehicle_now)
    service.on_perch_state.append(lean_into_approach(autopilot, cfg))
    mission_started = False
    try:
        service.start()
    except StartupError as exc:
        autopilot.stop()
        forget_log_dir()
        guard.uninstall()
        print(f"continuum-payload: {exc}", file=sys.stderr)
        return 1
    view = LiveView(force_plain=args.plain)
    length = "until Ctrl-C" if math.isinf(duration) else f"{duration:g} s"
    view.message(f"demo: scenario {args.scenario}, {length}; GCS link {args.mavlink}; "
                 f"logs in {log_dir}")
    t0 = time.monotonic()
    scenario_over = ScenarioEnd()
    ended: str | None = None
    try:
        with view:
            while not stop.is_set() and time.monotonic() - t0 < duration:
                st = service.status()
                if args.scenario == "perch" and not mission_started and st.ready:
                    autopilot.load_mission(perch_mission(cfg.perch.contact_threshold_n))
                    autopilot.start_mission()
                    mission_started = True
                if mission_started and scenario_over(autopilot, st, time.monotonic()):
                    ended = "mission complete, arm stowed"
                    break
                extra = {"vehicle": _vehicle_text(autopilot, service)}
                view.update(st, extra)
                stop.wait(0.25)
    finally:
        if ended is None and stop.is_set():
            ended = "signalled" if guard.fatal_fault is None else "a thread died"
        elif ended is None and time.monotonic() - t0 >= duration:
            ended = f"--duration {duration:g} s reached"
        summary = demo_summary(service, autopilot, time.monotonic() - t0, ended)
        service.stop()
        autopilot.stop()
        for s, h in previous.items():
            signal.signal(s, h)
        guard.uninstall()
    print(summary)
    if guard.fatal_fault is not None:
        print(f"continuum-payload: demo ended early: thread {guard.fatal_fault.text}",
              file=sys.stderr)
        return EXIT_THREAD_DIED
    return 0


class ScenarioEnd:
    """The perch scenario is over once the mission is complete (the vehicle has landed) and
    the perch is back in IDLE, for :data:`SCENARIO_TAIL_S` (the summary's force after stow):
    the demo then ends before ``--duration``, which caps it. A fixed length alone cut a
    scenario that ran late on a busy machine in the middle of its release (issue 15)."""

    def __init__(self) -> None:
        self._since: float | None = None

    def __call__(self, autopilot: Any, status: Any, now: float) -> bool:
        from payload_app.perch import PerchState

        if not (autopilot.mission_complete and status.perch_state is PerchState.IDLE):
            self._since = None
            return False
        if self._since is None:
            self._since = now
        return now - self._since >= SCENARIO_TAIL_S


def _vehicle_text(ap: Any, service: Any) -> str:
    seq = ap.current_seq
    mode = {3: "AUTO", 4: "GUIDED", 5: "LOITER"}.get(ap.mode, str(ap.mode))
    off = service.sim.vehicle_offset_m if service.sim is not None else 0.0
    return f"{mode} item {seq}, {off * 100:.0f} cm towards the bar"
