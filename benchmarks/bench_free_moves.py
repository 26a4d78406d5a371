"""Free moves at top speed: the force the estimate shows while the true force is 0.

Runs the app (``continuum-payload run``) against the mocked autopilot with emulated servos,
IMU and arm plant (the e2e harness, no perch bar), flies random ARM_SET_CONFIGURATION moves at
the arm's top speed and prints JSON: the largest and p99 |ARM_FORCE| (DEBUG_VECT at 50 Hz and
ARM_FMAG), the true force's largest value (SIM_FTRU), ARM_CONT = 1 samples, failsafes raised
and the final COMMAND_ACK results. No pass/fail here.

Usage: ``python benchmarks/bench_free_moves.py [--moves N] [--seed S] [--estimator KIND]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl_tests.free_moves import FREE_MOVE_CONFIG, fly_free_moves
from sitl_tests.harness import running_app


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--moves", type=int, default=30)
    ap.add_argument("--seed", type=int, default=12)
    ap.add_argument("--estimator", default="observer", choices=("observer", "paper"))
    ap.add_argument("--theta-max-deg", type=float, default=40.0)
    args = ap.parse_args()
    extra = FREE_MOVE_CONFIG + f'\n[estimator]\nkind = "{args.estimator}"\n'
    with tempfile.TemporaryDirectory() as tmp, running_app(Path(tmp), extra) as app:
        fig = fly_free_moves(app, args.moves, seed=args.seed, theta_max_deg=args.theta_max_deg)
    out = {"benchmark": "free_moves", "estimator": args.estimator, "seed": args.seed,
           **fig.as_dict()}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
