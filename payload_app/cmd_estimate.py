"""``continuum-payload estimate LOG``: replay a recorded log (THE CSV sample log of
``estimation.replay`` or a pymavlink tlog) through an estimator and write forces as CSV."""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "estimate",
        help="replay a recorded log through an estimator",
        description="Replay a sample log (CSV, see estimation.replay) or a telemetry log "
                    "(.tlog) through a force estimator.",
    )
    p.add_argument("log", help="CSV sample log or pymavlink .tlog")
    p.add_argument("--estimator", default="paper",
                   help="paper | directional (needs --prior or dir_base_* columns) | observer "
                   "(default paper)")
    p.add_argument("--out", default="-", help="output CSV (default: standard output)")
    p.add_argument("--tare-s", type=float, default=0.0,
                   help="tare on the first S seconds of the log (arm unloaded); default 0")
    p.add_argument("--prior", default=None,
                   help="direction prior: gravity, base:X,Y,Z or world:X,Y,Z")
    p.add_argument("--pretension-n", type=float, default=0.0,
                   help="tendon pretension the controller held, N (used when the log has no "
                        "q_act columns)")
    p.set_defaults(func=main)


def _parse_prior(text: str | None) -> Any:
    if text is None or text == "none":
        return None
    if text == "gravity":
        return "gravity"
    frame, _, rest = text.partition(":")
    if frame not in ("base", "world") or not rest:
        raise ValueError(f"--prior must be gravity, base:X,Y,Z or world:X,Y,Z; got {text!r}")
    vec = [float(x) for x in rest.split(",")]
    if len(vec) != 3:
        raise ValueError(f"--prior direction needs 3 components, got {rest!r}")
    return (frame, vec)


def _unusable_log(path: str) -> str:
    """Why ``path`` cannot be a log file at all ("" if it may be one)."""
    if not os.path.exists(path):
        return "no such log file"
    if os.path.isdir(path):
        return "is a folder; give a log file (a CSV sample log or a .tlog) in it"
    if not os.access(path, os.R_OK):
        return "cannot be read (permission denied)"
    return ""


def main(args: argparse.Namespace) -> int:
    from arm import ArmParams
    from estimation import ForceEstimator
    from estimation.force_errors import EstimationError
    from estimation.replay import (
        is_tlog,
        read_sample_log,
        read_tlog,
        replay,
        samples_from_tlog,
        write_estimates_csv,
    )

    try:
        prior = _parse_prior(args.prior)
        if args.tare_s < 0:
            raise ValueError("--tare-s must be ≥ 0")
        options: dict[str, Any] = {"pretension_n": args.pretension_n}
        if prior is not None:
            if args.estimator == "paper":
                raise ValueError("the paper estimator takes no --prior; use directional or "
                                 "observer")
            options["prior"] = prior
        est = ForceEstimator.create(args.estimator, ArmParams(), **options)
    except (ValueError, EstimationError) as exc:
        print(f"estimate: {exc}", file=sys.stderr)
        return 2
    bad = _unusable_log(args.log)
    if bad:
        print(f"estimate: {args.log}: {bad}", file=sys.stderr)
        return 2
    try:
        if is_tlog(args.log):
            samples = samples_from_tlog(read_tlog(args.log), tare_s=max(args.tare_s, 1.0))
        else:
            samples = read_sample_log(args.log)
    except (OSError, EstimationError, ValueError) as exc:
        # every way a log can be bad: one message naming the file once, exit 2
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        print(f"estimate: {args.log}: {why}", file=sys.stderr)
        return 2
    if (args.estimator == "directional" and prior is None
            and not any(s.direction_base is not None or s.direction_world is not None
                        for s in samples)):
        print("estimate: the directional estimator needs the force's direction, and none was "
              "given: add --prior gravity (a hanging load), --prior base:X,Y,Z or "
              "--prior world:X,Y,Z (e.g. a surface normal), or dir_base_x/_y/_z columns in the "
              "log; or use --estimator observer, which reports what it can see without one",
              file=sys.stderr)
        return 2
    try:
        estimates = replay(samples, est, tare_s=args.tare_s)
    except (EstimationError, ValueError) as exc:
        print(f"estimate: {args.log}: cannot replay: {exc}", file=sys.stderr)
        return 2
    try:
        if args.out == "-":
            n = write_estimates_csv(sys.stdout, estimates)
        else:
            n = write_estimates_csv(args.out, estimates)
    except OSError as exc:
        print(f"estimate: cannot write {args.out}: {exc}", file=sys.stderr)
        return 1
    if args.out != "-":
        print(f"wrote {n} estimates to {args.out}", file=sys.stderr)
    return 0
