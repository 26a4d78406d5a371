"""`continuum-payload calibrate-mass LOG`: the tip mass (end disk, IMU, gripper) of an arm
nobody weighed, from a sample log of the unloaded arm at several tilts or poses
(:func:`estimation.mass_calibration.calibrate_tip_mass`). Prints the ``[arm] tip_mass_kg``
line to put in the config."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

HELP_TEXT = """\
Estimate the arm's tip mass (end disk, IMU, gripper) from a sample log of the unloaded arm.

Record the log with `continuum-payload run` (log.samples_csv = true) and nothing touching the
arm: tilt the airframe by hand about ±15-20 deg in pitch and roll, a few seconds at each tilt,
and/or move the arm through bent poses (theta 20-60 deg, several delta) with
ARM_SET_CONFIGURATION. The tip mass is the one whose weight explains how the tip's rotation
changes across the log; a constant IMU mounting error is fitted with it (a tare removes that
one in flight). The backbone mass is taken from [arm] backbone_mass_kg of --config.

Prints the estimate with its 1-sigma (the noise's share; the constant-curvature model adds a
few %) and the config line. Exit 0 with an estimate; 2 for a bad config or log, or a log that
cannot show the mass (one tilt and one pose: the message says what to record)."""


def register(sub: Any) -> None:
    what = "estimate arm.tip_mass_kg from a log of the unloaded arm at several tilts/poses"
    p = sub.add_parser("calibrate-mass", help=what, description=HELP_TEXT,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", help="CSV sample log (the service's continuum-samples-*.csv)")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="TOML config of the arm ([arm], servos.pretension_n); default: the "
                        "defaults")
    p.add_argument("--from-s", type=float, default=-math.inf,
                   help="use samples from this log time on (s, the log's t_s)")
    p.add_argument("--to-s", type=float, default=math.inf,
                   help="use samples up to this log time (s)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from estimation.force_errors import EstimationError
    from estimation.mass_calibration import calibrate_tip_mass
    from estimation.replay import is_tlog, read_sample_log
    from payload_app.cmd_estimate import _unusable_log
    from payload_app.config import Config, ConfigError, load_config

    def fail(why: str) -> int:
        print(f"calibrate-mass: {why}", file=sys.stderr)
        return 2

    try:
        cfg = load_config(args.config) if args.config else Config()
    except ConfigError as exc:
        return fail(f"bad config: {exc}")
    bad = _unusable_log(args.log)
    if bad:
        return fail(f"{args.log}: {bad}")
    if is_tlog(args.log):
        return fail(f"{args.log}: a tlog holds no raw tip orientation; give the service's CSV "
                    "sample log (continuum-samples-*.csv)")
    try:
        samples = [s for s in read_sample_log(args.log) if args.from_s <= s.t_s <= args.to_s]
        cal = calibrate_tip_mass(samples, cfg.arm, pretension_n=cfg.servos.pretension_n)
    except (OSError, EstimationError, ValueError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        return fail(f"{args.log}: {why}")
    g, sg = cal.tip_mass_kg * 1e3, cal.tip_mass_sigma_kg * 1e3
    if cal.tip_mass_kg < -2.0 * cal.tip_mass_sigma_kg - 0.002:
        return fail(f"{args.log}: the fitted tip mass is negative ({g:.1f} g ± {sg:.1f} g): the "
                    "log holds a load other than the arm's own (a contact?) or the arm "
                    "parameters do not match it")
    if args.json:
        print(json.dumps({"tip_mass_kg": cal.tip_mass_kg,
                          "tip_mass_sigma_kg": cal.tip_mass_sigma_kg,
                          "bias_rotvec_rad": [float(v) for v in cal.bias_rotvec_rad],
                          "rms_residual_deg": cal.rms_residual_deg,
                          "signal_deg_per_10g": cal.signal_deg_per_10g,
                          "n_samples": cal.n_samples}))
        return 0
    print(f"tip mass {g:.1f} g ± {sg:.1f} g (1σ, noise only; the model adds a few %), from "
          f"{cal.n_samples} samples")
    print(f"residual {cal.rms_residual_deg:.3f}° RMS; 10 g change the tip rotation by "
          f"{cal.signal_deg_per_10g:.2f}° RMS across the log")
    if cal.rms_residual_deg > 0.5:
        print("warning: the residual is large for an unloaded arm: check that nothing touched "
              "it and that the IMU is tight on the end disk", file=sys.stderr)
    print("put in the config:\n[arm]")
    print(f"tip_mass_kg = {max(cal.tip_mass_kg, 0.0):.4f}")
    return 0
