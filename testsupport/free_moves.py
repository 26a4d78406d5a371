"""Random free moves at the arm's top speed, flown through a running app (the e2e harness).

Shared by ``sitl_tests/test_free_moves.py`` (asserts: no false contact, no force-limit
failsafe) and ``benchmarks/bench_free_moves.py`` (prints the figures as JSON). Each move is an
ARM_SET_CONFIGURATION with a move time shorter than the servos can follow, so the controller
stretches it to its top-speed minimum duration (``servos.speed_fraction`` of the XL430's
no-load speed) and the servos lag the goal as much as they ever do. The vehicle may tilt
meanwhile (:func:`tilting_autopilot`), with a tip mass whose weight the estimate must remove.
"""

from __future__ import annotations

import json
import math
import random
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.commands import CMD_ARM_SET_CONFIGURATION
from payload_app.sim.mock_autopilot import MockAutopilot
from payload_app.sim.vehicle_motion import HoverMotion
from testsupport.harness import NAV_LEG_S, App

#: Free-move telemetry: the force at 50 Hz (DEBUG_VECT ARM_FORCE), the rest at 20 Hz; the
#: product's default contact thresholds (0.3 N on, 0.15 N off, 0.15 s debounce).
FREE_MOVE_CONFIG = """
[mavlink]
force_rate_hz = 50.0
angles_rate_hz = 20.0
state_rate_hz = 20.0

[estimator]
# the product's own contact thresholds decide (the harness lowers them for its perch tests)
contact_threshold_n = 0.3
release_threshold_n = 0.15

[sim]
bar = false
"""
#: An arm with the demo's 40 g tip mass: its weight changes with every tilt, and the estimate
#: must remove it (the plant carries it in the attitude the app receives).
TIP_MASS_CONFIG = """
[arm]
tip_mass_kg = 0.04
"""


def tilting_motion(duration_s: float, max_tilt_deg: float, *, seed: int = 12,
                   every_s: float = 2.5) -> HoverMotion:
    """Hover wobble plus a random lean (roll and pitch each up to ``max_tilt_deg``, raised
    cosine over ``every_s``) one after another for ``duration_s``: a vehicle in gusts."""
    rng = random.Random(seed)
    leans = tuple((k * every_s, every_s, rng.uniform(-max_tilt_deg, max_tilt_deg),
                   rng.uniform(-max_tilt_deg, max_tilt_deg))
                  for k in range(int(duration_s / every_s) + 1))
    return HoverMotion(wobble_deg=1.0, leans=leans)


#: The deployment the README recommends for a busy companion (Deployment, ``[realtime]``): the
#: app, and with it its emulated servos and IMU (they stand for hardware), at SCHED_FIFO, so
#: that a CPU hog per core starves neither. Without CAP_SYS_NICE the app says so and runs on as
#: started. Under such a hog, at normal priority, 24 free moves gave 6 false contacts
#: (|F| up to 0.78 N) and a tilted perch's app did not get ready in time.
REALTIME_CONFIG = """
[realtime]
sched_policy = "fifo"
sched_priority = 10
"""
#: The mocked autopilot's thread above the app: it stands for the flight controller's own
#: processor, whose attitude stream a busy companion does not delay.
AUTOPILOT_RT_PRIORITY = 20


def run_figures(log_dir: Path) -> dict[str, Any]:
    """What the app's run record says of its loops and pairing (for a failure's message):
    deadline misses, IMU samples skipped unpaired and why. Empty if there is no record."""
    records = sorted(log_dir.glob("continuum-run-*.json"))
    if not records:
        return {}
    summary = json.loads(records[-1].read_text()).get("summary") or {}
    keep = ("loops", "imu_samples", "estimates", "imu_samples_unpaired",
            "imu_samples_unpaired_by_reason")
    return {k: summary[k] for k in keep if k in summary}


def tilting_autopilot(duration_s: float, max_tilt_deg: float, *, seed: int = 12
                      ) -> MockAutopilot:
    """A started mocked autopilot (as the harness makes it) flying :func:`tilting_motion`."""
    ap = MockAutopilot(companion="tcpin:127.0.0.1:0", gcs=("udpin:127.0.0.1:0",),
                       nav_leg_s=NAV_LEG_S,
                       motion=tilting_motion(duration_s, max_tilt_deg, seed=seed),
                       realtime_priority=AUTOPILOT_RT_PRIORITY)
    ap.start()
    return ap


@dataclass
class FreeMoveFigures:
    moves: int = 0
    moves_done: int = 0
    fmag_max_n: float = 0.0  # the largest |ARM_FORCE| (N) while the true force was 0
    fmag_p99_n: float = 0.0
    true_force_max_n: float = 0.0  # SIM_FTRU's largest value (N)
    contacts: int = 0  # samples of ARM_CONT = 1
    false_contacts: int = 0  # ARM_CONT going 0 → 1 (the true force is 0 throughout)
    failsafes: list[str] = field(default_factory=list)
    results: dict[str, int] = field(default_factory=dict)  # final COMMAND_ACK results

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def fly_free_moves(app: App, n_moves: int, *, seed: int = 12, theta_max_deg: float = 40.0,
                   move_time_s: float = 0.05, settle_s: float = 0.3,
                   move_timeout_s: float = 5.0) -> FreeMoveFigures:
    """Fly ``n_moves`` random configurations (θ ≤ ``theta_max_deg``, any δ) at top speed."""
    rng = random.Random(seed)
    gcs = app.gcs
    fig = FreeMoveFigures(moves=n_moves)
    start = gcs.mark()
    for _ in range(n_moves):
        theta = rng.uniform(0.0, theta_max_deg)
        delta = rng.uniform(-180.0, 180.0)
        gcs.command(CMD_ARM_SET_CONFIGURATION, theta, delta, move_time_s)
        try:
            ack = gcs.wait(lambda m: m.get_type() == "COMMAND_ACK" and gcs.from_app(m)
                           and m.command == CMD_ARM_SET_CONFIGURATION
                           and m.result != mav.MAV_RESULT_IN_PROGRESS, move_timeout_s,
                           "final COMMAND_ACK of ARM_SET_CONFIGURATION")
        except AssertionError:
            # counted, not raised: a lost ACK (a starved machine's full UDP buffer) is one
            # move not done (the test asserts every move done), not the end of the figures
            fig.results["NO_FINAL_ACK"] = fig.results.get("NO_FINAL_ACK", 0) + 1
            continue
        entry = mav.enums["MAV_RESULT"].get(ack.result)  # 6 CANCELLED is not in every dialect
        name = entry.name if entry is not None else f"MAV_RESULT_{ack.result}"
        fig.results[name] = fig.results.get(name, 0) + 1
        if ack.result == mav.MAV_RESULT_ACCEPTED:
            fig.moves_done += 1
        gcs.pump(settle_s)
    fmags: list[float] = []
    was_in_contact = False
    for m in gcs.seen[start:]:
        if not gcs.from_app(m):
            continue
        kind = m.get_type()
        if kind == "DEBUG_VECT" and m.name == "ARM_FORCE":
            fmags.append(math.sqrt(m.x * m.x + m.y * m.y + m.z * m.z))
        elif kind == "NAMED_VALUE_FLOAT" and m.name == "ARM_FMAG":
            fmags.append(float(m.value))
        elif kind == "NAMED_VALUE_FLOAT" and m.name == "SIM_FTRU":
            fig.true_force_max_n = max(fig.true_force_max_n, float(m.value))
        elif kind == "NAMED_VALUE_FLOAT" and m.name == "ARM_CONT":
            in_contact = m.value > 0.5
            fig.contacts += int(in_contact)
            fig.false_contacts += int(in_contact and not was_in_contact)
            was_in_contact = in_contact
        elif kind == "STATUSTEXT" and "Failsafe" in m.text:
            fig.failsafes.append(m.text)
    if fmags:
        fmags.sort()
        fig.fmag_max_n = fmags[-1]
        fig.fmag_p99_n = fmags[min(len(fmags) - 1, int(0.99 * len(fmags)))]
    return fig
