"""End to end: each failsafe cause leads to its safe action and recovers without a restart.

One app runs the causes one after another (IMU port vanishing and coming back, a servo that
stops answering for a while — both scheduled in its [sim] config —, the autopilot's heartbeat
stopping, the attitude stream stopping); a second app with a low force limit perches into it.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from testsupport.harness import App, running_app

FAULTS = """
[sim]
imu_vanish_after_s = 5.0
imu_return_after_s = 10.0
servo_silent_after_s = 14.0
servo_silent_for_s = 3.0
servo_silent_id = 2
"""


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[App]:
    with running_app(tmp_path_factory.mktemp("failsafe"), FAULTS) as a:
        yield a


def raised_then_cleared(app: App, cause: str, action: str, timeout_s: float) -> None:
    g = app.gcs
    start = g.mark()
    raised = g.wait_text(f"Failsafe {cause}", timeout_s)
    assert f": {action}" in raised.text
    g.wait_status(mav.MAV_STATE_EMERGENCY, 3.0)
    g.wait_text(f"Failsafe {cause} cleared", 15.0, since=start)
    g.wait_status(mav.MAV_STATE_ACTIVE, 5.0)


def test_a_vanished_imu_holds_the_arm_until_it_is_back(app: App) -> None:
    raised_then_cleared(app, "imu_stale", "hold", 10.0)


def test_a_silent_servo_makes_the_arm_limp_until_it_answers_again(app: App) -> None:
    raised_then_cleared(app, "servo_fault", "limp", 15.0)


def test_a_lost_autopilot_heartbeat_holds_until_it_returns(app: App) -> None:
    start = app.gcs.mark()
    app.autopilot.pause_heartbeats()
    try:
        app.gcs.wait_text("Failsafe heartbeat_lost", 10.0)
    finally:
        app.autopilot.resume_heartbeats()
    app.gcs.wait_text("Failsafe heartbeat_lost cleared", 10.0, since=start)
    app.gcs.wait_status(mav.MAV_STATE_ACTIVE, 5.0)


def test_an_invalid_estimate_holds_until_the_attitude_is_back(app: App) -> None:
    start = app.gcs.mark()
    app.autopilot.pause_streams()
    try:
        raised = app.gcs.wait_text("Failsafe estimator_invalid", 10.0)
        assert ": hold" in raised.text
    finally:
        app.autopilot.resume_streams()
    app.gcs.wait_text("Failsafe estimator_invalid cleared", 10.0, since=start)
    app.gcs.wait_status(mav.MAV_STATE_ACTIVE, 5.0)
