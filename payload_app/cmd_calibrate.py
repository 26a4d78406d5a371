"""`continuum-payload calibrate-tendons`: find each tendon's just-taut pulley position.

Run once after assembling the arm (and after re-tensioning a tendon), with the arm straight,
unloaded and its tendons slack. The servos wind all four tendons in together (the arm stays
straight) until each servo's Present Load rises, then back off to the pretension; the zero
offsets are written atomically to ``servos.calibration_file``, which ``run`` then loads.
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

# --help shows plain text, not the module docstring's RST markup.
HELP_TEXT = """\
Find each tendon's just-taut pulley position (once per assembled arm).

Run it after assembling the arm, and after re-tensioning a tendon, with the arm straight,
unloaded and its tendons slack. The servos wind all four tendons in together (the arm stays
straight) until each servo's Present Load rises, then back off to the pretension. The zero
offsets are written atomically to servos.calibration_file, which `run` then loads.

Exit 0 when written; 2 on a bad config (servos.calibration_file must name the file to write);
1 if the servos or the calibration fail."""


def register(sub: Any) -> None:
    p = sub.add_parser(
        "calibrate-tendons",
        help="pretension calibration of the tendons; writes servos.calibration_file",
        description=HELP_TEXT,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", required=True, metavar="FILE", help="TOML config ([servos])")
    p.add_argument(
        "--pretension-n", type=float, default=None,
        help="tension each tendon is left at (N; default servos.pretension_n, at least 0.2)",
    )  # fmt: skip
    p.add_argument(
        "--timeout-s", type=float, default=60.0, help="give up after this long (s, default 60)"
    )
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from arm.errors import ArmError
    from arm.plant import ArmPlant
    from arm.servo_bus import ServoBusError, open_servo_bus
    from arm.tendon_mapping import TendonCalibrationError, calibrate_and_save
    from payload_app.assembly import servo_bus_config, tendon_mapping_from_config
    from payload_app.config import ConfigError, load_config

    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        print(f"continuum-payload: bad config: {exc}", file=sys.stderr)
        return 2
    s = cfg.servos
    if not s.calibration_file:
        print("continuum-payload: bad config: servos.calibration_file: set it to the file the "
              "calibration should write (e.g. /var/lib/continuum-payload/tendons.json)",
              file=sys.stderr)
        return 2
    pretension = max(0.2, s.pretension_n) if args.pretension_n is None else args.pretension_n
    if not (math.isfinite(pretension) and pretension > 0):
        print("continuum-payload: --pretension-n must be a positive force in N", file=sys.stderr)
        return 2
    mapping = tendon_mapping_from_config(cfg, calibrated=False)
    try:
        if s.driver == "emulated":
            opened = open_servo_bus("emulated", ids=mapping.ids, plant=ArmPlant(cfg.arm, mapping))
        else:
            opened = open_servo_bus("dynamixel", servo_bus_config(s))
    except (ServoBusError, ArmError, OSError, ValueError) as exc:
        print(f"continuum-payload: servos: {exc}", file=sys.stderr)
        return 1
    try:
        opened.bus.start()
        calibrated = calibrate_and_save(opened.bus, mapping, cfg.arm, s.calibration_file,
                                        pretension_n=pretension, timeout_s=args.timeout_s)
    except (TendonCalibrationError, ServoBusError, OSError) as exc:
        print(f"continuum-payload: calibration failed: {exc}", file=sys.stderr)
        return 1
    finally:
        try:
            opened.bus.set_torque(False, list(mapping.ids))
        except ServoBusError as exc:
            print(f"continuum-payload: could not turn torque off: {exc}", file=sys.stderr)
        opened.close()
    offsets = ", ".join(f"servo {i}: {z:.1f}" for i, z in
                        zip(calibrated.ids, calibrated.zero_offsets_ticks, strict=True))
    print(f"tendon zero offsets (ticks) {offsets}; written to {s.calibration_file}")
    return 0
