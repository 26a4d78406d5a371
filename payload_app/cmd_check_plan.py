"""`continuum-payload check-plan FILE`: the payload actions of a mission plan, as the app will
read them after ArduPilot's storage, and anything that would not survive it."""

from __future__ import annotations

import argparse
import math
import sys

from mavlink_bridge.commands import COMMAND_NAMES
from payload_app.mission_follow import PayloadCommand
from payload_app.mission_plans import PlanError, check_plan, load_plan, payload_actions


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "check-plan",
        help="list a mission plan's payload actions and what ArduPilot's storage would break",
        description="Read a QGroundControl .plan or Mission Planner .waypoints file, store "
        "every item as ArduPilot does, and print the payload action each item stands for "
        "after that storage, then any problem (a refused item, a NAV_SCRIPT_TIME timeout over "
        "255 s, an argument float16 cannot hold). Exit 0 if none, 2 if any or unreadable.",
    )
    p.add_argument("file", metavar="FILE", help="the .plan or .waypoints file")
    p.add_argument("--theta-max-deg", type=float, default=90.0,
                   help="θ max for PX4's DO_SET_ACTUATOR scaling (default 90)")
    p.set_defaults(func=run)


def format_action(c: PayloadCommand) -> str:
    params = ", ".join("default" if math.isnan(v) else f"{v:g}" for v in c.params)
    hold = f"; item time {c.hold_s:g} s (released and stowed before it ends)" \
        if c.hold_s is not None else ""
    return f"item {c.seq}: {COMMAND_NAMES.get(c.command, str(c.command))} ({params}){hold}"


def run(args: argparse.Namespace) -> int:
    from payload_app.ardupilot_storage import store

    try:
        items = load_plan(args.file)
    except (OSError, PlanError) as exc:
        print(f"continuum-payload: cannot read the plan: {exc}", file=sys.stderr)
        return 2
    stored = [items[0], *(s for s in (store(it) for it in items[1:]) if not isinstance(s, int))]
    actions = payload_actions(stored, theta_max_deg=args.theta_max_deg) \
        if len(stored) == len(items) else []
    print(f"# {args.file}: {len(items) - 1} items; payload actions after ArduPilot's storage:")
    for c in actions:
        print(format_action(c))
    problems = check_plan(items, theta_max_deg=args.theta_max_deg)
    for line in problems:
        print(f"problem: {line}")
    return 2 if problems else 0
