"""``continuum-payload validate``: run the estimators against the rod twin and write the
report (Markdown tables like the paper's, plus a PNG when matplotlib is installed)."""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "validate",
        help="run the estimators against the validation twin, write tables and plots",
        description="Re-create the paper's force-estimation experiment on a Kirchhoff-rod "
                    "twin and report every estimator's errors.",
    )
    p.add_argument("--out", default="validation.md",
                   help="report file (Markdown; default validation.md in the current folder)")
    p.add_argument("--png", default=None,
                   help="figure file (default: the report's name with .png)")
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
    out = args.out
    png = args.png or (os.path.splitext(out)[0] + ".png")
    try:
        result = run_validation(pretension_n=args.pretension_n, seed=args.seed,
                                progress=lambda m: print(m, file=sys.stderr))
        extra = [] if args.no_sensitivity else [
            run_validation(pretension_n=0.0, seed=args.seed)]
        oop = [] if args.no_sensitivity else out_of_plane_study(pretension_n=args.pretension_n)
    except TwinSolveError as exc:
        print(f"validate: the rod twin failed: {exc}", file=sys.stderr)
        return 1
    try:
        wrote_png = render_plot(result, png)
        if not wrote_png:
            print("validate: matplotlib is not installed (pip install "
                  "'continuum-payload[plot]'); writing the report without the figure",
                  file=sys.stderr)
        rel = os.path.relpath(png, os.path.dirname(os.path.abspath(out)) or ".")
        text = render_report(result, png_name=rel if wrote_png else None, extra=extra,
                             out_of_plane=oop)
        with open(out, "w", encoding="utf-8") as f:
            f.write(text)
    except OSError as exc:
        print(f"validate: cannot write the report: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {out}" + (f" and {png}" if wrote_png else ""))
    return 0
