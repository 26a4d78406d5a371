"""The arm's running actions (payload_app.motion_actions) on their own: a perch command moves
the arm and reports progress, a commanded move is ACKed when it ends. A stand-in controller,
no service, no sockets."""

from __future__ import annotations

from arm.controller import MotionState
from mavlink_bridge.api import CommandResult, PerchAction, PerchRequest
from payload_app.perch import PerchState
from payload_app.telemetry import EstimateState
from tests.app.arm_fakes import Reporter, actions, snapshot


def test_a_perch_command_deploys_the_arm_and_tells_every_listener(tmp_path) -> None:
    acts, ctl, said, sim_saw = actions(tmp_path)
    heard: list[PerchState] = []
    acts.listeners.append(heard.append)
    reporter = Reporter()
    out = acts.perch_command(PerchRequest(PerchAction.START, None, None, None),
                             reporter, 1.0)  # type: ignore[arg-type]
    assert out.result is CommandResult.IN_PROGRESS
    assert ctl.calls[0][0] == "set_configuration"  # DEPLOY moves to the approach pose
    assert acts.perch_state is PerchState.DEPLOY and sim_saw == heard == [PerchState.DEPLOY]
    assert acts.perch_log == [(1.5, "IDLE", "DEPLOY")] and said
    out = acts.perch_command(PerchRequest(PerchAction.ABORT), None, 2.0)
    assert out.result is CommandResult.ACCEPTED
    assert reporter.result is not None and reporter.result[0] is CommandResult.CANCELLED


def test_a_commanded_move_reports_progress_then_its_end(tmp_path) -> None:
    acts, _ctl, _said, _sim = actions(tmp_path)
    reporter = Reporter()
    acts.start_motion_action(reporter, 7)  # type: ignore[arg-type]
    acts.report_motion_action(snapshot(7, MotionState.ACTIVE, 0.35))
    assert reporter.progress_pct == [35] and reporter.result is None
    acts.report_motion_action(snapshot(7, MotionState.DONE, 1.0))
    assert reporter.result == (CommandResult.ACCEPTED, "") and acts.motion_action is None


def test_a_newer_move_supersedes_the_running_one(tmp_path) -> None:
    acts, ctl, _said, _sim = actions(tmp_path)
    first, second = Reporter(), Reporter()
    acts.start_motion_action(first, 3)  # type: ignore[arg-type]
    acts.start_motion_action(second, 4)  # type: ignore[arg-type]
    assert first.result == (CommandResult.CANCELLED, "superseded")
    assert acts.cancel(second, 0.0)  # type: ignore[arg-type]
    assert ctl.calls[-1][0] == "hold" and acts.motion_action is None


def test_the_tick_publishes_the_perch_state_and_the_peak_force(tmp_path) -> None:
    acts, _ctl, _said, _sim = actions(tmp_path)
    free = EstimateState(1.0, (0.9, 0.0, 0.0), 0.9, True, "", (0.0, 0.0), False)
    acts.tick(1.0, snapshot(0, MotionState.DONE, 1.0), free, failsafe_active=False)
    assert acts.perch_state is PerchState.IDLE and acts.peak_force_n == 0.0  # ARM_CONT 0
    touch = EstimateState(1.02, (0.5, 0.0, 0.0), 0.5, True, "", (0.0, 0.0), True)
    acts.tick(1.02, snapshot(0, MotionState.DONE, 1.02), touch, failsafe_active=False)
    # the flight report's meaning: the peak while ARM_CONT is 1, whatever the perch state
    assert acts.peak_force_n == 0.5
