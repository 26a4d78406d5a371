"""`continuum-payload plan`: write a perching mission for a bar as a QGroundControl ``.plan``
and a Mission Planner ``.waypoints``, in the encoding that survives the autopilot's storage
(:func:`payload_app.mission_plans.perching_mission`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from payload_app.mission_plans import (
    APPROACH_SPEED_M_S,
    AUTOPILOTS,
    DEFAULT_STANDOFF_M,
    DEPLOY_HOVER_S,
    PlanError,
    payload_actions,
    perching_mission,
    to_qgc_plan,
    to_waypoints,
)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "plan", help="write a perching mission (.plan and .waypoints) for a bar",
        description="Write a perching mission for a bar at LAT/LON, ALT m above home: take "
        "off, fly to a point --standoff-m before the bar (the bar ahead along --heading-deg), "
        "on to --above-bar-m over it, perch for --perch-time-s, leave, land. ArduPilot: the "
        "arm deploys in a hover at the approach point, the vehicle flies the last leg onto the "
        "bar at --approach-speed-m-s and stops at the perch point, a NAV_SCRIPT_TIME perch "
        "item (action 36) holds it there; it backs off to the approach point and lands. PX4: "
        "DO_GRIPPER grab/release around a waypoint hold (the payload's PERCH_* parameters "
        "give the threshold and θ), leaving past the bar. Exit 2 for values the autopilot "
        "cannot store.")
    p.add_argument("--bar-lat", type=float, required=True, metavar="DEG",
                   help="bar latitude, deg")
    p.add_argument("--bar-lon", type=float, required=True, metavar="DEG",
                   help="bar longitude, deg")
    p.add_argument("--bar-alt-m", type=float, required=True, metavar="M",
                   help="bar height above home (take-off point), m")
    p.add_argument("--heading-deg", type=float, required=True, metavar="DEG",
                   help="approach heading (the direction flown into the bar), deg from north")
    p.add_argument("--perch-time-s", type=float, default=20.0, metavar="S",
                   help="time at the bar, s (ArduPilot: whole seconds 1..255; default 20)")
    p.add_argument("--threshold-n", type=float, default=0.3, metavar="N",
                   help="contact threshold, N (ArduPilot plans; default 0.3)")
    p.add_argument("--approach-theta-deg", type=float, default=0.0, metavar="DEG",
                   help="approach θ, deg (ArduPilot plans; 0 = the payload's PERCH_APPR_TH)")
    p.add_argument("--autopilot", choices=AUTOPILOTS, default="ardupilot")
    p.add_argument("--standoff-m", type=float, default=DEFAULT_STANDOFF_M, metavar="M",
                   help="approach (and PX4's departure) point this far from the bar; "
                   f"ArduPilot flies it slowly (default {DEFAULT_STANDOFF_M:g})")
    p.add_argument("--approach-speed-m-s", type=float, default=APPROACH_SPEED_M_S,
                   metavar="M/S", help="ArduPilot: the final leg's speed (DO_CHANGE_SPEED; "
                   f"default {APPROACH_SPEED_M_S:g})")
    p.add_argument("--deploy-hover-s", type=float, default=DEPLOY_HOVER_S, metavar="S",
                   help="ArduPilot: hover at the approach point while the arm deploys "
                   f"(NAV_DELAY, whole s; default {DEPLOY_HOVER_S:g})")
    p.add_argument("--above-bar-m", type=float, default=0.3, metavar="M",
                   help="the vehicle holds this high above the bar (default 0.3)")
    p.add_argument("--release-time-s", type=float, default=6.0, metavar="S",
                   help="PX4: hold after the release before leaving (default 6)")
    p.add_argument("--home-alt-amsl-m", type=float, default=0.0, metavar="M",
                   help="planned home altitude above sea level (shown by the GCS; default 0)")
    p.add_argument("--out", required=True, metavar="PATH",
                   help="writes PATH.plan and PATH.waypoints")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from payload_app.cmd_check_plan import format_action

    try:
        items = perching_mission(
            bar_lat_deg=args.bar_lat, bar_lon_deg=args.bar_lon, bar_alt_m=args.bar_alt_m,
            heading_deg=args.heading_deg, perch_time_s=args.perch_time_s,
            threshold_n=args.threshold_n, autopilot=args.autopilot,
            approach_theta_deg=args.approach_theta_deg, standoff_m=args.standoff_m,
            above_bar_m=args.above_bar_m, release_time_s=args.release_time_s,
            home_alt_amsl_m=args.home_alt_amsl_m, approach_speed_m_s=args.approach_speed_m_s,
            deploy_hover_s=args.deploy_hover_s)
    except PlanError as exc:
        print(f"continuum-payload plan: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    plan, waypoints = out.with_name(out.name + ".plan"), out.with_name(out.name + ".waypoints")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        plan.write_text(to_qgc_plan(items, autopilot=args.autopilot), encoding="utf-8")
        waypoints.write_text(to_waypoints(items), encoding="utf-8")
    except OSError as exc:
        print(f"continuum-payload plan: cannot write {out}: {exc.strerror}", file=sys.stderr)
        return 1
    print(f"wrote {plan} and {waypoints}: {len(items) - 1} items for {args.autopilot}; "
          "payload actions:")
    for c in payload_actions(items, theta_max_deg=90.0):
        print(format_action(c))
    if args.autopilot == "px4":
        print("PX4: DO_GRIPPER carries no threshold or θ; set them on the payload, e.g. "
              f"`continuum-payload gcs param set PERCH_CONT_THR {args.threshold_n:g}`")
    return 0
