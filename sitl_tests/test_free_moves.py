"""End to end: free moves at top speed and tilts raise no false contact; a tilted perch still
detects the bar (issue 12).

The app runs against the mocked autopilot with emulated servos, IMU and arm plant. The arm
carries a 40 g tip mass, which the plant weighs in the attitude the autopilot reports, while the
vehicle leans in random gusts (roll and pitch up to 15°). Each move asks for less time than the
servos need, so the controller flies it at its top speed. Without the bar the true force
(SIM_FTRU) is 0 throughout, so any contact would be false. What is asserted is what the app
decides, never a time or a force level a starved machine could miss: ARM_CONT stays 0 (the
product's own contact threshold, 0.3 N for 0.15 s, decides) and no failsafe fires, every move
completes. The magnitudes (ARM_FMAG max, p99) are the figures of
``benchmarks/bench_free_moves.py``; on the virtual clock (``bench_free_move_alignment.py``)
the estimate peaks at 0.07 N. On a machine at a load average of 7–13 (four times its cores)
the harness's own lower threshold (0.2 N) was crossed in about one run in three.

The app runs as the README recommends for a busy companion (``[realtime]`` SCHED_FIFO), and
the mocked autopilot's thread above it, as the flight controller's own processor would be:
with a CPU hog per core and neither, 24 moves gave 6 false contacts (see ``REALTIME_CONFIG``).
"""

from __future__ import annotations

import os
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.commands import CMD_ARM_PERCH
from payload_app.perch import PerchState
from payload_app.sim.vehicle_motion import HoverMotion
from testsupport.contact_pushes import push_contacts
from testsupport.free_moves import (
    AUTOPILOT_RT_PRIORITY,
    FREE_MOVE_CONFIG,
    REALTIME_CONFIG,
    TIP_MASS_CONFIG,
    fly_free_moves,
    run_figures,
    tilting_autopilot,
)
from testsupport.harness import running_app

N_MOVES = 24  # ≈ 25 s of flying
FORCE_TOLERANCE = 0.2  # relative, estimated vs the plant's true force (as the perch tests)


def test_random_free_moves_and_tilts_raise_no_false_contact(tmp_path: Path) -> None:
    ap = tilting_autopilot(600.0, 15.0, seed=2024)
    try:
        with running_app(tmp_path, FREE_MOVE_CONFIG + TIP_MASS_CONFIG + REALTIME_CONFIG,
                         autopilot=ap) as app:
            if os.geteuid() == 0:  # privileged: the recommended deployment is in force
                assert os.sched_getscheduler(app.proc.pid) == os.SCHED_FIFO
                assert ap.realtime == f"fifo {AUTOPILOT_RT_PRIORITY}", ap.realtime
            fig = fly_free_moves(app, N_MOVES, seed=2024)
    finally:
        ap.stop()
    assert fig.moves_done == N_MOVES, fig.results
    assert fig.true_force_max_n == 0.0
    assert fig.contacts == 0, (fig.as_dict(), run_figures(app.log_dir))
    assert fig.failsafes == [], fig.failsafes


def test_a_perch_while_leaning_with_a_tip_mass_detects_the_bar(tmp_path: Path) -> None:
    ap = tilting_autopilot(0.0, 0.0)
    try:
        with running_app(tmp_path, TIP_MASS_CONFIG + REALTIME_CONFIG, autopilot=ap) as app:
            g = app.gcs
            # lean nose-down (to 12°, and roll 5°) while the arm deploys, approaches, perches
            ap.motion = HoverMotion(wobble_deg=1.0, leans=((ap.now(), 12.0, 5.0, -12.0),))
            g.command(CMD_ARM_PERCH, 1, 0.25, 30.0, 0.0)
            g.wait_text("contact detected", 30.0)
            final = g.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == CMD_ARM_PERCH
                           and m.result != mav.MAV_RESULT_IN_PROGRESS, 15.0, "final ACK")
            assert final.result == mav.MAV_RESULT_ACCEPTED
            g.wait_value("ARM_STATE", lambda v: v == PerchState.PERCHED, 5.0)
            g.pump(1.0)
            estimated = g.latest_value("ARM_FMAG")
            true = g.latest_value("SIM_FTRU")
            assert estimated is not None and true is not None and true > 0.3
            assert abs(estimated - true) <= FORCE_TOLERANCE * true
    finally:
        ap.stop()


def test_a_half_newton_push_on_the_arm_at_rest_is_a_contact_and_ends_with_it(
        tmp_path: Path) -> None:
    """The contact the latency benchmark times (``bench_free_moves.py --contacts``): the app
    on its real drivers against the rig, the arm carrying its 40 g tip mass at rest at random
    bent poses, the world pushing the tip to 0.5 N. Every push is marked in contact by the
    product's own thresholds while it lasts, and the contact ends once it is let go."""
    fig = push_contacts(tmp_path, 3, seed=5, realtime=True)
    assert fig.detected == 3, fig.as_dict()
    assert fig.released == 3, fig.as_dict()
