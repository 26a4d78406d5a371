"""Free moves at top speed, e2e: the force the estimate shows while the true force is 0.

Runs the app (``continuum-payload run``) against the mocked autopilot with emulated servos,
IMU and arm plant (the e2e harness, no perch bar), flies random ARM_SET_CONFIGURATION moves at
the arm's top speed and prints JSON: the largest and p99 |ARM_FORCE| (DEBUG_VECT at 50 Hz and
ARM_FMAG), the true force's largest value (SIM_FTRU), ARM_CONT = 1 samples and false contacts
(ARM_CONT going 0 → 1), failsafes raised and the final COMMAND_ACK results, beside issue 12's
targets. With ``--tilt-deg`` the vehicle leans in random gusts meanwhile and the arm carries a
40 g tip mass. No pass/fail here. The same moves on a virtual clock, cause by cause:
``bench_free_move_alignment.py``.

With ``--contacts N`` it measures contacts instead (``testsupport/contact_pushes.py``): the app
against the emulated rig, the arm at rest at N random poses, the world pushing the tip to
0.5 N in 20 ms; it prints when the app decided "contact" after the push's onset and after the
true force crossed the contact threshold (p50 / p95 / max), beside issue 12's target (0.5 N
detected after the onset, p95 ≤ 50 ms). Both modes run with ``estimator.contact_debounce_s``
(the contact's on-debounce; the release has its own, ``contact_release_debounce_s``) and the
confident path's ``contact_fast_sigma`` as configured (the product's defaults) or
``--debounce-s`` / ``--fast-sigma`` / ``--fast-debounce-s``.

Usage: ``python benchmarks/bench_free_moves.py [--moves N] [--seed S] [--estimator KIND]
[--tilt-deg D] [--realtime] [--contacts N] [--debounce-s S] [--fast-sigma K]
[--fast-debounce-s S]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from testsupport.contact_pushes import push_contacts
from testsupport.free_moves import (
    FREE_MOVE_CONFIG,
    REALTIME_CONFIG,
    TIP_MASS_CONFIG,
    fly_free_moves,
    tilting_autopilot,
)
from testsupport.harness import running_app

#: issue 12's targets for these figures
TARGETS = {"fmag_max_n": 0.1, "false_contacts": 0}
CONTACT_P95_TARGET_MS = 50.0  # a 0.5 N contact detected after onset (issue 12)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--moves", type=int, default=200)
    ap.add_argument("--seed", type=int, default=12)
    ap.add_argument("--estimator", default="observer", choices=("observer", "paper"))
    ap.add_argument("--theta-max-deg", type=float, default=40.0)
    ap.add_argument("--tilt-deg", type=float, default=0.0,
                    help="random leans up to this roll and pitch, with a 40 g tip mass")
    ap.add_argument("--realtime", action="store_true",
                    help="run the app at SCHED_FIFO (the README's deployment for a busy "
                         "companion, as the e2e test does): the physics, not a starved "
                         "machine's timing")
    ap.add_argument("--contacts", type=int, default=0,
                    help="measure N pushes of 0.5 N on the arm at rest instead of free moves")
    ap.add_argument("--debounce-s", type=float, default=None,
                    help="estimator.contact_debounce_s, the on-debounce (default: the "
                         "product's)")
    ap.add_argument("--fast-sigma", type=float, default=None,
                    help="estimator.contact_fast_sigma, the confident path's margin in σ "
                         "(0 = off; default: the product's)")
    ap.add_argument("--fast-debounce-s", type=float, default=None,
                    help="estimator.contact_fast_debounce_s (default: the product's)")
    args = ap.parse_args()
    overrides = {key: value for key, value in (
        ("contact_debounce_s", args.debounce_s), ("contact_fast_sigma", args.fast_sigma),
        ("contact_fast_debounce_s", args.fast_debounce_s)) if value is not None}
    if args.contacts > 0:
        with tempfile.TemporaryDirectory() as tmp:
            pushes = push_contacts(Path(tmp), args.contacts, seed=args.seed,
                                   realtime=args.realtime, estimator=overrides)
        d = pushes.as_dict()
        p95 = (d["from_onset_ms"] or {}).get("p95")
        print(json.dumps({"benchmark": "contact_latency", "seed": args.seed,
                          "realtime": args.realtime, **d,
                          "target": {"contact_n": 0.5, "p95_ms": CONTACT_P95_TARGET_MS},
                          "meets_target": pushes.detected == pushes.pushes and p95 is not None
                          and p95 <= CONTACT_P95_TARGET_MS}, indent=2))
        return
    extra = FREE_MOVE_CONFIG + f'\n[estimator]\nkind = "{args.estimator}"\n'
    extra += "".join(f"{key} = {value}\n" for key, value in overrides.items())
    if args.realtime:
        extra += REALTIME_CONFIG
    autopilot = None
    if args.tilt_deg > 0:
        extra += TIP_MASS_CONFIG
        autopilot = tilting_autopilot(2.0 * args.moves + 60.0, args.tilt_deg, seed=args.seed)
    try:
        with tempfile.TemporaryDirectory() as tmp, \
                running_app(Path(tmp), extra, autopilot=autopilot) as app:
            fig = fly_free_moves(app, args.moves, seed=args.seed,
                                 theta_max_deg=args.theta_max_deg)
    finally:
        if autopilot is not None:
            autopilot.stop()
    out = {"benchmark": "free_moves", "estimator": args.estimator, "seed": args.seed,
           "tilt_deg": args.tilt_deg, "realtime": args.realtime,
           "estimator_overrides": overrides, **fig.as_dict(),
           "targets": TARGETS,
           "meets_targets": fig.fmag_max_n <= TARGETS["fmag_max_n"]
           and fig.false_contacts == TARGETS["false_contacts"]}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
