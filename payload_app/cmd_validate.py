"""``continuum-payload validate``: run the estimators against the rod twin and write the
report (Markdown tables like the paper's, plus a PNG when matplotlib is installed).
``--scenario flight`` runs the flight study instead (:mod:`estimation.validate_flight`) and
also writes its figures as JSON."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from typing import Any


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "validate",
        help="run the estimators against the validation twin, write tables and plots",
        description="Re-create the paper's force-estimation experiment on a Kirchhoff-rod "
                    "twin and report every estimator's errors. --scenario flight: the same "
                    "twin in flight conditions (a tip mass, tilts to ±20°, accelerations to "
                    "±3 m/s² per axis, free moves at top speed, the paper's rows under tilt): "
                    "phantom forces with no contact and the rows' errors.",
    )
    p.add_argument("--scenario", choices=("paper", "flight"), default="paper",
                   help="paper: the paper's experiment (default); flight: flight conditions")
    p.add_argument("--out", default=None,
                   help="report file (Markdown; default validation.md, or validation-flight.md "
                        "with --scenario flight, in the current folder)")
    p.add_argument("--png", default=None,
                   help="figure file (default: the report's name with .png)")
    p.add_argument("--json", default=None,
                   help="flight: the figures as JSON (default: the report's name with .json)")
    p.add_argument("--tip-mass-g", type=float, default=40.0,
                   help="flight: the tip mass the arm carries, g (default 40)")
    p.add_argument("--moves", type=int, default=4,
                   help="flight: free moves at top speed (default 4)")
    p.add_argument("--seed", type=int, default=1, help="noise seed (default 1)")
    p.add_argument("--pretension-n", type=float, default=5.0,
                   help="tendon pretension held by the servos, N (default 5)")
    p.add_argument("--no-sensitivity", action="store_true",
                   help="skip the zero-pretension and out-of-plane (3-D twin) studies")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from estimation.twin import TwinSolveError
    from estimation.validate import (
        out_of_plane_study,
        render_plot,
        render_report,
        run_validation,
    )

    if not (args.pretension_n >= 0.0):
        print("validate: --pretension-n must be ≥ 0", file=sys.stderr)
        return 2
    if args.scenario == "flight":
        return _flight(args)
    out = args.out or "validation.md"
    png = args.png or (os.path.splitext(out)[0] + ".png")
    try:
        result = run_validation(pretension_n=args.pretension_n, seed=args.seed,
                                progress=lambda m: print(m, file=sys.stderr))
        extra = [] if args.no_sensitivity else [
            run_validation(pretension_n=0.0, seed=args.seed)]
        oop = [] if args.no_sensitivity else out_of_plane_study(pretension_n=args.pretension_n)
    except TwinSolveError as exc:
        return _failed("the rod twin failed", exc)
    return _write(out, png, lambda: render_plot(result, png),
                  lambda png_name, _here: render_report(result, png_name=png_name, extra=extra,
                                                        out_of_plane=oop))


def _flight(args: argparse.Namespace) -> int:
    from estimation.twin import TwinSolveError
    from estimation.validate_flight import (
        render_flight_plot,
        render_flight_report,
        run_flight_validation,
        write_flight_json,
    )

    if not (0.0 <= args.tip_mass_g <= 500.0):
        print("validate: --tip-mass-g must be within 0..500", file=sys.stderr)
        return 2
    if args.moves < 0:
        print("validate: --moves must be ≥ 0", file=sys.stderr)
        return 2
    out = args.out or "validation-flight.md"
    stem = os.path.splitext(out)[0]
    png = args.png or stem + ".png"
    js = args.json or stem + ".json"
    try:
        result = run_flight_validation(tip_mass_kg=args.tip_mass_g * 1e-3,
                                       pretension_n=args.pretension_n, seed=args.seed,
                                       n_moves=args.moves,
                                       progress=lambda m: print(m, file=sys.stderr))
    except TwinSolveError as exc:
        return _failed("the rod twin failed", exc)
    def text(png_name: str | None, here: str) -> str:
        write_flight_json(result, js)
        return render_flight_report(result, png_name=png_name,
                                    json_name=os.path.relpath(js, here))

    return _write(out, png, lambda: render_flight_plot(result, png), text, also=js)


def _write(out: str, png: str, draw: Callable[[], bool],
           text_of: Callable[[str | None, str], str], also: str | None = None) -> int:
    """Draw the figure (False: no matplotlib), then write the report ``text_of(png name
    relative to the report or None, the report's folder)``."""
    try:
        wrote_png = draw()
        if not wrote_png:
            print("validate: matplotlib is not installed (pip install "
                  "'continuum-payload[plot]'); writing the report without the figure",
                  file=sys.stderr)
        here = os.path.dirname(os.path.abspath(out)) or "."
        text = text_of(os.path.relpath(png, here) if wrote_png else None, here)
        with open(out, "w", encoding="utf-8") as f:
            f.write(text)
    except OSError as exc:
        return _failed("cannot write the report", exc)
    print(f"wrote {out}" + (f", {also}" if also else "") + (f" and {png}" if wrote_png else ""))
    return 0


def _failed(what: str, exc: Exception) -> int:
    print(f"validate: {what}: {exc}", file=sys.stderr)
    return 1
