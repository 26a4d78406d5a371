"""The service's MAVLink callbacks (payload_app.mavlink_handler) on their own: each message
reaches its part. Stand-in controller and reporters, the real commanding, follower, force
estimation and supervision; no service, no bridge, no sockets."""

from __future__ import annotations

import threading
from types import SimpleNamespace
from typing import Any

import numpy as np

from estimation.contact import ContactDetector
from mavlink_bridge import dialect
from mavlink_bridge.api import (
    AttitudeSample,
    AutopilotState,
    CommandResult,
    Mission,
    MissionItem,
    PeerKind,
    SetConfigurationRequest,
)
from mavlink_bridge.commands import CMD_ARM_PERCH, CommandLimits
from payload_app.cmd_demo import demo_config
from payload_app.commanding import Commanding
from payload_app.failsafe import FailsafeManager, FailsafeSettings
from payload_app.force_estimate import ForceEstimation, LowPass3
from payload_app.mavlink_handler import MAV_AUTOPILOT_PX4, ServiceHandler
from payload_app.mission_follow import MissionFollower
from payload_app.perch import PerchState
from payload_app.supervision import Supervision
from payload_app.telemetry import SampleLogRows
from payload_app.vehicle_inputs import VehicleInputs
from tests.app.arm_fakes import Reporter, actions

MAV_CMD_NAV_WAYPOINT: int = dialect.load().MAV_CMD_NAV_WAYPOINT


class Parts:
    """The handler and the parts it hands the callbacks to (ready unless told)."""

    def __init__(self, tmp_path: Any, *, ready: bool = True) -> None:
        cfg = demo_config(str(tmp_path))
        self.acts, self.ctl, self.said, _sim = actions(tmp_path)
        self.ready = ready
        failsafe = FailsafeManager(FailsafeSettings.from_config(cfg))
        contact = ContactDetector(0.3, 0.15)
        say = self.said.append

        def say2(text: str, _sev: int) -> None:
            say(text)

        self.commanding = Commanding(
            cfg, self.acts.perch, failsafe, self.acts, contact, ready=lambda: self.ready,
            stopping=lambda: False,
            command_limits=lambda: CommandLimits(theta_max_deg=90.0, move_time_max_s=30.0),
            request_tare=lambda _a: None, swap_estimator=lambda _k: True,
            set_filter_cutoff=lambda _hz: None, say=say2, now=lambda: 2.0)
        self.follower = MissionFollower(theta_max_deg=cfg.arm.theta_max_deg,
                                        release_time_s=5.0, refresh_s=30.0)
        self.inputs = VehicleInputs(accel_stale_s=0.2, uses_accel=False)
        estimation = ForceEstimation(
            cfg.arm, attitude=self.inputs.attitude, calibration=SimpleNamespace(),  # type: ignore[arg-type]
            accel=self.inputs.accel, uses_accel=False, lowpass=LowPass3(2.0), contact=contact,
            controller=lambda: None, estimator=lambda: None, control_rate_hz=50.0,
            tare_samples=4, sample_rows=SampleLogRows(4), logging=lambda: False,
            perch_state=lambda: PerchState.IDLE, on_estimate=lambda: None,
            latency_probe=lambda: None, say=say2)
        supervision = Supervision(
            failsafe, self.acts.perch, self.acts,
            controller=lambda: self.ctl,  # type: ignore[arg-type,return-value]
            restart_estimate=lambda: None, say=say2,
            servo_fault_after_failures=3, connection="udpout:127.0.0.1:14560",
            link_timeout_s=5.0)
        self.handler = ServiceHandler(
            lock=threading.Lock(), commanding=self.commanding, follower=self.follower,
            actions=self.acts, estimation=estimation, inputs=self.inputs,
            supervision=supervision, bridge=lambda: None,
            telemetry=lambda: None,  # type: ignore[arg-type,return-value]
            started=lambda: True, say=say2, now=lambda: 2.0)


def item(seq: int, command: int, p1: float = 0.0) -> MissionItem:
    return MissionItem(seq, 0, command, 0, 1, p1, 0.0, 0.0, 0.0, 0, 0, 0.0)


def test_a_downloaded_mission_goes_to_the_follower_and_is_announced(tmp_path) -> None:
    p = Parts(tmp_path)
    p.handler.on_mission(Mission((item(0, MAV_CMD_NAV_WAYPOINT), item(1, CMD_ARM_PERCH, 1.0))))
    assert p.follower.mission is not None and len(p.follower.mission) == 2
    assert p.said[-1] == "Mission: 2 items downloaded"


def test_a_px4_autopilot_runs_do_items_when_reached(tmp_path) -> None:
    p = Parts(tmp_path)
    state = AutopilotState(False, "", 0, 0, 3, MAV_AUTOPILOT_PX4, 2)
    p.handler.on_autopilot_state(state)
    assert p.follower.do_items_when_reached
    p.handler.on_autopilot_state(AutopilotState(False, "", 0, 0, 3, 3, 2))  # ArduPilot
    assert not p.follower.do_items_when_reached


def test_a_command_goes_to_commanding_and_its_cancel_holds_the_arm(tmp_path) -> None:
    p = Parts(tmp_path)
    reporter = Reporter()
    out = p.handler.on_command(SetConfigurationRequest(20.0, 0.0, 1.0), reporter)  # type: ignore[arg-type]
    assert out.result is CommandResult.IN_PROGRESS and p.ctl.calls[-1][0] == "set_configuration"
    assert not p.handler.on_cancel(Reporter())  # type: ignore[arg-type]  # not a running one
    assert p.handler.on_cancel(reporter)  # type: ignore[arg-type]
    assert p.ctl.calls[-1][0] == "hold" and p.acts.motion_action is None


def test_a_command_before_ready_is_rejected_for_now(tmp_path) -> None:
    p = Parts(tmp_path, ready=False)
    out = p.handler.on_command(SetConfigurationRequest(20.0, 0.0, 1.0), Reporter())  # type: ignore[arg-type]
    assert out.result is CommandResult.TEMPORARILY_REJECTED and p.ctl.calls == []


def test_losing_the_gcs_holds_a_commanded_move_and_the_link_back_is_noted(tmp_path) -> None:
    p = Parts(tmp_path)
    reporter = Reporter()
    p.handler.on_command(SetConfigurationRequest(20.0, 0.0, 1.0), reporter)  # type: ignore[arg-type]
    p.handler.on_link_lost(PeerKind.GCS)
    assert p.handler.gcs_link_down and p.ctl.calls[-1][0] == "hold"
    assert reporter.result is not None and reporter.result[0] is CommandResult.CANCELLED
    assert p.said[-1] == "GCS link lost: holding the arm"
    p.handler.on_link_restored(PeerKind.GCS)
    assert not p.handler.gcs_link_down


def test_an_attitude_reaches_the_vehicle_inputs(tmp_path) -> None:
    p = Parts(tmp_path)
    assert p.inputs.latest_attitude() is None
    p.handler.on_attitude(AttitudeSample(5.0, (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1000))
    q = p.inputs.latest_attitude()
    assert q is not None and np.allclose(q, (0.0, 1.0, 0.0, 0.0))
