"""`continuum-payload model`: the arm model at one configuration."""

from __future__ import annotations

import argparse
import json
import math
import sys
import tomllib
from typing import Any

from arm import ArmError, ArmParams


def register(sub: Any) -> None:
    p = sub.add_parser(
        "model",
        help="the arm model at one configuration: tip pose, tendons, Jacobians, stiffness",
        description="Evaluate the constant-curvature arm model at (theta, delta).",
    )
    p.add_argument("--theta-deg", type=float, required=True, help="bending angle θ (deg, ≥ 0)")
    p.add_argument("--delta-deg", type=float, default=0.0, help="bending-plane angle δ (deg)")
    p.add_argument("--config", metavar="FILE", help="TOML config whose [arm] section to use")
    p.add_argument(
        "--pretension-n", type=float, default=0.0, help="tendon pretension floor (N, default 0)"
    )
    p.add_argument("--json", action="store_true", help="print JSON (SI units) for scripts")
    p.add_argument(
        "--plot",
        metavar="FILE.png",
        help="also draw task-space stiffness against θ for inward and outward loading",
    )
    p.set_defaults(func=main)


def _load_params(path: str | None) -> ArmParams:
    if path is None:
        return ArmParams()
    with open(path, "rb") as f:
        doc = tomllib.load(f)
    section = doc.get("arm", {})
    section = {k: v for k, v in section.items() if k != "segments"}
    return ArmParams.from_mapping(section)


def main(args: argparse.Namespace) -> int:
    from arm.report import (
        curve_shape,
        format_summary,
        loading_stiffness_curve,
        model_summary,
        plot_stiffness,
    )

    try:
        params = _load_params(args.config)
        if not (math.isfinite(args.theta_deg) and math.isfinite(args.delta_deg)):
            raise ArmError("--theta-deg and --delta-deg must be finite numbers")
        # checked here, in the flags' units: the model itself speaks radians
        theta_max_deg = math.degrees(params.theta_max_rad)
        if args.theta_deg < 0:
            raise ArmError(f"--theta-deg must be >= 0 deg (bend towards --delta-deg "
                           f"{args.delta_deg + 180:g} instead), got {args.theta_deg:g}")
        if args.theta_deg > theta_max_deg + 1e-9:
            raise ArmError(f"--theta-deg must be at most arm.theta_max_deg = "
                           f"{theta_max_deg:g} deg, got {args.theta_deg:g}")
        if not (math.isfinite(args.pretension_n) and args.pretension_n >= 0):
            raise ArmError("--pretension-n must be a finite tension >= 0 N")
        summary = model_summary(
            math.radians(args.theta_deg), math.radians(args.delta_deg), params, args.pretension_n
        )
    except (ArmError, OSError, tomllib.TOMLDecodeError) as exc:
        print(f"continuum-payload model: {exc}", file=sys.stderr)
        return 2
    if args.plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print(
                "continuum-payload model: --plot needs matplotlib: "
                "pip install 'continuum-payload[plot]'",
                file=sys.stderr,
            )
            return 2
        curves = [loading_stiffness_curve(params, pretension_n=args.pretension_n)]
        if args.pretension_n == 0.0:
            curves.append(loading_stiffness_curve(params, pretension_n=1.0))
        plot_stiffness(curves, args.plot)
        c0 = curves[0]
        shape = {"inward": curve_shape(c0.theta_deg, c0.inward_n_per_m),
                 "outward": curve_shape(c0.theta_deg, c0.outward_n_per_m)}
        rises = all(v == "rises with θ" for v in shape.values())
        summary["stiffness_plot"] = {
            "file": args.plot,
            "theta_deg": curves[0].theta_deg.tolist(),
            "inward_n_per_m": curves[0].inward_n_per_m.tolist(),
            "outward_n_per_m": curves[0].outward_n_per_m.tolist(),
            "rises_with_theta": rises,
            "shape": shape,
        }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(format_summary(summary))
        if args.plot:
            c = summary["stiffness_plot"]
            print(
                f"stiffness plot written to {args.plot}: inward {c['inward_n_per_m'][0]:.1f} → "
                f"{c['inward_n_per_m'][-1]:.1f} N/m, outward {c['outward_n_per_m'][0]:.1f} → "
                f"{c['outward_n_per_m'][-1]:.1f} N/m from θ = 0 to θ_max; inward "
                f"{c['shape']['inward']}, outward {c['shape']['outward']}"
            )
    return 0
