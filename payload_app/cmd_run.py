"""`continuum-payload run --config FILE`: the service on the companion computer."""

from __future__ import annotations

import argparse
import faulthandler
import logging
import math
import signal
import sys
import threading
from types import FrameType

from payload_app.cli import (
    EXIT_FAILURE,
    EXIT_NO_AUTOPILOT,
    EXIT_OK,
    EXIT_THREAD_DIED,
    EXIT_USAGE,
)
from payload_app.config import ConfigError, config_warnings, effective_mapping, load_config


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "run",
        help="run the payload service (real or emulated hardware, per config)",
        description="Run the payload service from a TOML config until SIGINT/SIGTERM (or for "
        "--duration S), then stop cleanly: abort a perch, stow or limp per "
        "failsafe.shutdown_action, torque off, flush the logs, exit 0. Exit 2 on a bad config, "
        "1 if a part fails to start, 3 if --duration S ends without any autopilot heard.",
    )
    p.add_argument("--config", required=True, metavar="FILE", help="the TOML config file")
    p.add_argument("--duration", type=float, default=0.0, metavar="S",
                   help="stop by itself after S seconds; exit 3 if no autopilot was heard "
                   "in that time (default 0 = run until SIGINT/SIGTERM)")
    p.add_argument("--log-level", default="INFO",
                   choices=["DEBUG", "INFO", "WARNING", "ERROR"], help="console log level")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not (math.isfinite(args.duration) and args.duration >= 0):
        print("continuum-payload: --duration must be a time >= 0 s (0 = until signalled), "
              f"got {args.duration:g}", file=sys.stderr)
        return EXIT_USAGE
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        print(f"continuum-payload: bad config: {exc}", file=sys.stderr)
        return EXIT_USAGE
    log = logging.getLogger("payload_app")
    log.debug("config %s loaded: %s", cfg.source, effective_mapping(cfg))
    for warning in config_warnings(cfg):
        log.warning("%s", warning)
    from payload_app.realtime import apply as apply_realtime

    apply_realtime(cfg.realtime)  # before any thread starts: they all inherit it
    from payload_app.assembly import WORLD_DRIVERS, StartupError

    if cfg.servos.driver in WORLD_DRIVERS:
        import payload_app.sim  # noqa: F401  (registers the world emulated servos run against)
    from payload_app.runtime import PayloadService
    from payload_app.thread_guard import ThreadGuard

    stop = threading.Event()
    # a thread that dies and is not restarted ends the run (safe stop, exit 70)
    guard = ThreadGuard(on_fatal=lambda _fault: stop.set()).install()
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1` dumps the stacks

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        logging.getLogger("payload_app").info("signal %d: stopping", signum)
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        service = PayloadService(cfg, guard=guard)
        service.start()
    except StartupError as exc:
        print(f"continuum-payload: {exc}", file=sys.stderr)
        for s, h in previous.items():
            signal.signal(s, h)
        guard.uninstall()
        return EXIT_FAILURE
    try:
        signalled = stop.wait(args.duration if args.duration > 0 else None)
    finally:
        service.stop()
        for s, h in previous.items():
            signal.signal(s, h)
        guard.uninstall()
    if guard.fatal_fault is not None:
        print(f"continuum-payload: thread {guard.fatal_fault.text}; stopped safely, exiting "
              f"{EXIT_THREAD_DIED}", file=sys.stderr)
        return EXIT_THREAD_DIED
    if not signalled and not service.autopilot_ever_heard:
        link = service.link_summary()
        why = (f"the link never opened ({link['last_error']})" if not link["ever_opened"]
               else "the link opened, but no autopilot heartbeat arrived")
        print(f"continuum-payload: mavlink: no autopilot heard on {link['url']} in "
              f"{args.duration:g} s: {why}", file=sys.stderr)
        return EXIT_NO_AUTOPILOT
    return EXIT_OK
