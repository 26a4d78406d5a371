"""End to end: random free moves at the arm's top speed raise no failsafe (issue 12).

The app runs against the mocked autopilot with emulated servos, IMU and arm plant, without the
perch bar, so the true force (SIM_FTRU) is 0 throughout. Each move asks for less time than the
servos need, so the controller flies it at its top speed and the servos lag the goal as much
as they ever do. Before the estimators took the held tendon displacements as their reference
(and numbered the tendons as the controller does), the first such move read 1–3.5 N and limped
the arm. The figures (ARM_FMAG max, p99) are printed by ``benchmarks/bench_free_moves.py``;
the test asserts what holds on any machine: no failsafe in free motion, every move done. (The
estimate still peaks at 0.2–0.4 N at top speed against the issue's 0.1 N target, more on a
loaded machine, where it also crosses the contact threshold: contacts and magnitudes are the
benchmark's figures until that target is met.)
"""

from __future__ import annotations

from pathlib import Path

from sitl_tests.free_moves import FREE_MOVE_CONFIG, fly_free_moves
from sitl_tests.harness import running_app

N_MOVES = 24  # ≈ 25 s of flying


def test_random_free_moves_at_top_speed_raise_no_failsafe(
        tmp_path: Path) -> None:
    with running_app(tmp_path, FREE_MOVE_CONFIG) as app:
        fig = fly_free_moves(app, N_MOVES, seed=2024)
    assert fig.moves_done == N_MOVES, fig.results
    assert fig.true_force_max_n == 0.0
    # No contact is a figure, not an assert: 0 on an idle machine, but under a CPU hog per core
    # the servo reading lags the IMU further and 24 moves gave 20 contact samples (|F| max
    # 0.58 N against the harness's 0.2 N threshold): issue 12's 0.1 N target is still open.
    # What must hold anywhere: no force-limit failsafe, nothing limps, every move done.
    assert fig.failsafes == [], fig.failsafes
