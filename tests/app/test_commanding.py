"""Commanding (payload_app.commanding) on its own: when a command is refused, what a move,
a mode and a tare command do, what a parameter change applies. A stand-in controller, no
service, no sockets."""

from __future__ import annotations

from typing import Any

from estimation.contact import ContactDetector
from mavlink_bridge.api import (
    CommandResult,
    DenyReason,
    DriveMode,
    ModeRequest,
    SetConfigurationRequest,
    TareRequest,
)
from mavlink_bridge.commands import CMD_ARM_PERCH, CMD_ARM_SET_CONFIGURATION, CommandLimits
from payload_app.cmd_demo import demo_config
from payload_app.commanding import MISSION_RETRY_S, Commanding
from payload_app.failsafe import Cause, FailsafeManager, FailsafeSettings
from payload_app.mission_follow import PayloadCommand
from payload_app.motion_actions import NullReporter
from payload_app.perch import PerchState
from tests.app.arm_fakes import Reporter, actions


class World:
    def __init__(self, tmp_path: Any, *, ready: bool = True) -> None:
        acts, self.ctl, self.said, _sim = actions(tmp_path)
        self.perch = acts.perch
        cfg = demo_config(str(tmp_path))
        self.ready = ready
        self.tares: list[Any] = []
        self.kinds: list[str] = []
        self.cutoffs: list[float] = []
        self.failsafe = FailsafeManager(FailsafeSettings.from_config(cfg))
        self.contact = ContactDetector(0.3, 0.15)
        self.commanding = Commanding(
            cfg, acts.perch, self.failsafe, acts, self.contact,
            ready=lambda: self.ready, stopping=lambda: False,
            command_limits=lambda: CommandLimits(theta_max_deg=90.0, move_time_max_s=30.0),
            request_tare=self.tares.append,
            swap_estimator=lambda kind: self.kinds.append(kind) is None,
            set_filter_cutoff=self.cutoffs.append,
            say=lambda text, _sev: self.said.append(text), now=lambda: 2.0)


def test_commands_wait_for_ready_and_are_denied_in_a_failsafe(tmp_path) -> None:
    w = World(tmp_path, ready=False)
    out = w.commanding.execute(SetConfigurationRequest(20.0, 0.0, 1.0), Reporter())
    assert out.result is CommandResult.TEMPORARILY_REJECTED and out.message == "starting up"
    w.ready = True
    w.failsafe.raise_fault(Cause.INTERNAL_FAULT, "a test", 1.0)
    out = w.commanding.execute(SetConfigurationRequest(20.0, 0.0, 1.0), Reporter())
    assert out.result is CommandResult.DENIED and out.reason is DenyReason.FAILSAFE
    # a mode command is still obeyed: limp is how an operator makes the arm safe
    out = w.commanding.execute(ModeRequest(DriveMode.LIMP), Reporter())
    assert out.result is CommandResult.ACCEPTED and w.ctl.calls[-1][0] == "limp"


def test_a_move_runs_as_an_action_and_a_tare_is_handed_on(tmp_path) -> None:
    w = World(tmp_path)
    reporter = Reporter()
    out = w.commanding.execute(SetConfigurationRequest(20.0, 0.0, 1.0), reporter)
    assert out.result is CommandResult.IN_PROGRESS
    assert w.ctl.calls[-1][0] == "set_configuration"
    assert w.commanding.actions.motion_action is not None
    assert w.commanding.actions.motion_action.reporter is reporter
    out = w.commanding.execute(TareRequest(), None)  # type: ignore[arg-type]
    assert out.result is CommandResult.IN_PROGRESS
    assert len(w.tares) == 1 and isinstance(w.tares[0], NullReporter)


def test_parameter_changes_reach_the_parts_or_are_refused(tmp_path) -> None:
    w = World(tmp_path)
    c = w.commanding
    assert not c.param_changed("EST_CONT_THR", 0.1)  # at or below the release threshold
    assert c.param_changed("EST_CONT_THR", 0.5) and w.contact.on_threshold_n == 0.5
    assert c.param_changed("EST_FILT_HZ", 4.0) and w.cutoffs == [4.0]
    assert c.param_changed("EST_KIND", 1) and w.kinds == ["directional"]
    assert c.param_changed("PERCH_TIMEOUT", 12.0)
    assert c.perch.settings.approach_timeout_s == 12.0
    assert c.param_changed("LINK_TIMEOUT", 4.0)
    assert w.failsafe.settings.heartbeat_timeout_s == 4.0
    limit = w.failsafe.settings.force_limit_n
    assert not c.param_changed("PERCH_CONT_THR", limit)  # the force limit must stay above


def _perch_item(seq: int) -> PayloadCommand:
    return PayloadCommand(CMD_ARM_PERCH, (1.0, float("nan"), float("nan"), float("nan")),
                          "mission", seq=seq, hold_s=5.0)


def test_a_mission_item_refused_in_a_failsafe_runs_once_it_clears(tmp_path) -> None:
    """A brief failsafe (a loaded demo's 1 s imu_stale) used to lose the perch item for good:
    it now waits while its mission item is still the current one, and runs once cleared."""
    w = World(tmp_path)
    clock = [10.0]
    w.commanding.now = lambda: clock[0]
    w.failsafe.raise_fault(Cause.IMU_STALE, "a test", 10.0)
    w.commanding.run_mission_command(_perch_item(3), current_seq=3)
    assert w.perch.state is PerchState.IDLE  # not started in the failsafe
    assert [d.cmd.seq for d in w.commanding.deferred] == [3]
    assert any(t.startswith("Mission item 3 waits: failsafe active") for t in w.said), w.said
    clock[0] = 11.0
    w.commanding.retry_deferred(3)  # still in the failsafe: still waiting
    assert w.perch.state is PerchState.IDLE and len(w.commanding.deferred) == 1
    w.failsafe.active.clear()
    clock[0] = 12.0
    w.commanding.retry_deferred(3)
    assert w.perch.state is PerchState.DEPLOY
    assert w.commanding.deferred == []
    assert "Mission item 3: perch" in w.said


def test_a_waiting_mission_item_is_dropped_when_the_mission_moves_on_or_too_late(
        tmp_path) -> None:
    w = World(tmp_path)
    clock = [10.0]
    w.commanding.now = lambda: clock[0]
    w.failsafe.raise_fault(Cause.IMU_STALE, "a test", 10.0)
    w.commanding.run_mission_command(_perch_item(3), current_seq=3)
    w.commanding.run_mission_command(_perch_item(5), current_seq=5)
    w.failsafe.active.clear()
    w.commanding.retry_deferred(5)  # item 3's NAV item is over: dropped; item 5 runs
    assert "Mission item 3 not run: the mission moved on" in w.said
    assert w.perch.state is PerchState.DEPLOY and w.commanding.deferred == []
    w2 = World(tmp_path)
    clock2 = [10.0]
    w2.commanding.now = lambda: clock2[0]
    w2.failsafe.raise_fault(Cause.IMU_STALE, "a test", 10.0)
    w2.commanding.run_mission_command(_perch_item(3), current_seq=3)
    w2.failsafe.active.clear()
    clock2[0] = 10.0 + MISSION_RETRY_S + 0.1
    w2.commanding.retry_deferred(3)
    assert f"Mission item 3 not run: still refused after {MISSION_RETRY_S:g} s" in w2.said
    assert w2.perch.state is PerchState.IDLE


def test_a_mission_item_out_of_range_is_refused_for_good(tmp_path) -> None:
    w = World(tmp_path)
    item = PayloadCommand(CMD_ARM_SET_CONFIGURATION, (500.0, 0.0, 1.0, float("nan")),
                          "mission", seq=2)
    w.commanding.run_mission_command(item, current_seq=2)
    assert w.commanding.deferred == []
    assert any(t.startswith("Mission item 2 refused: ") for t in w.said), w.said


def test_a_waiting_perch_abort_runs_in_a_failsafe_once_the_payload_is_ready(tmp_path) -> None:
    """An abort waits only for what refuses it: "starting up", not a failsafe (an abort is
    what a failsafe allows)."""
    w = World(tmp_path, ready=False)
    abort = PayloadCommand(CMD_ARM_PERCH, (0.0, float("nan"), float("nan"), float("nan")),
                           "mission", seq=4, hold_s=0.0)
    w.commanding.run_mission_command(abort, current_seq=4)
    assert [d.cmd.seq for d in w.commanding.deferred] == [4]
    assert any(t.startswith("Mission item 4 waits: starting up") for t in w.said), w.said
    w.ready = True
    w.failsafe.raise_fault(Cause.IMU_STALE, "a test", 2.0)
    w.commanding.retry_deferred(4)
    assert w.commanding.deferred == []
    assert "Mission item 4: perch" in w.said, w.said
