"""``continuum-payload estimate LOG``: replay a recorded log (THE CSV sample log of
``estimation.replay`` or a pymavlink tlog) through an estimator and write forces as CSV."""

from __future__ import annotations

import argparse
import math
import os
import sys
from typing import Any

from continuum_payload.errors import PayloadInitError


class EstimateArgumentError(PayloadInitError, ValueError):
    """An ``estimate`` option out of its range or malformed (the message names it)."""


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
    p.add_argument("--pretension-n", type=float, default=None,
                   help="tendon pretension the controller held, N (used when the log has no "
                        "q_act columns; default: the config's servos.pretension_n with "
                        "--config, else 0)")
    p.add_argument("--config", default=None,
                   help="the app config the log was flown with: its [arm] (geometry, tip and "
                        "backbone mass) and servos.pretension_n. Default: the arm in the run "
                        "record of the log's run (continuum-run-*.json beside it), else the "
                        "default arm")
    p.add_argument("--tip-mass-g", type=float, default=None,
                   help="mass at the tip, g (overrides the arm's tip_mass_kg): its weight in "
                        "the tilting base is removed from the estimate")
    p.set_defaults(func=main)


def _arm_and_pretension(args: argparse.Namespace) -> tuple[Any, float, str]:
    """The arm parameters and pretension to replay with, and where they came from ("" = the
    defaults). Raises :class:`EstimateArgumentError` / ConfigError with a message for the user."""
    import dataclasses
    import json
    from pathlib import Path

    from arm import ArmParams

    arm, pretension, source = ArmParams(), 0.0, ""
    if args.config is not None:
        from payload_app.config import load_config

        cfg = load_config(args.config)
        arm, pretension, source = cfg.arm, cfg.servos.pretension_n, args.config
    elif not os.path.isdir(args.log):
        from payload_app.flight_log import run_record_of

        record = run_record_of(Path(args.log))
        if record is not None:
            try:
                flown = json.loads(record.read_text(encoding="utf-8"))["config"]
                arm = ArmParams.from_mapping(flown["arm"])
                pretension = float(flown.get("servos", {}).get("pretension_n", 0.0))
                source = str(record)
            except (OSError, ValueError, KeyError, TypeError):
                pass  # an unreadable record: the default arm, as without one
    if args.pretension_n is not None:
        pretension = args.pretension_n
    if args.tip_mass_g is not None:
        if not (math.isfinite(args.tip_mass_g) and args.tip_mass_g >= 0.0):
            raise EstimateArgumentError(f"--tip-mass-g must be ≥ 0 g, got {args.tip_mass_g:g}")
        arm = dataclasses.replace(arm, tip_mass_kg=args.tip_mass_g * 1e-3)
    return arm, pretension, source


def _parse_prior(text: str | None) -> Any:
    if text is None or text == "none":
        return None
    if text == "gravity":
        return "gravity"
    frame, _, rest = text.partition(":")
    if frame not in ("base", "world") or not rest:
        raise EstimateArgumentError(
            f"--prior must be gravity, base:X,Y,Z or world:X,Y,Z; got {text!r}")
    vec = [float(x) for x in rest.split(",")]
    if len(vec) != 3:
        raise EstimateArgumentError(f"--prior direction needs 3 components, got {rest!r}")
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
            raise EstimateArgumentError("--tare-s must be ≥ 0")
        arm, pretension_n, source = _arm_and_pretension(args)
        options: dict[str, Any] = {"pretension_n": pretension_n}
        if prior is not None:
            if args.estimator == "paper":
                raise EstimateArgumentError("the paper estimator takes no --prior; use "
                                            "directional or observer")
            options["prior"] = prior
        est = ForceEstimator.create(args.estimator, arm, **options)
    except (ValueError, EstimationError) as exc:  # a ConfigError is a ValueError
        print(f"estimate: {exc}", file=sys.stderr)
        return 2
    if source and arm.tip_mass_kg > 0.0:
        print(f"estimate: the arm as flown, from {source}: tip mass "
              f"{arm.tip_mass_kg * 1e3:g} g (its weight is removed; --tip-mass-g 0 to keep it)",
              file=sys.stderr)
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
