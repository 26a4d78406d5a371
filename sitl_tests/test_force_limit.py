"""End to end: a force over the hard limit makes the arm go limp; it recovers by itself."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.commands import CMD_ARM_PERCH
from payload_app.perch import PerchState
from testsupport.harness import running_app


def test_a_force_over_the_hard_limit_goes_limp_and_recovers(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    extra = "[failsafe]\nforce_limit_n = 0.6\nforce_limit_action = \"limp\"\n"
    with running_app(tmp_path_factory.mktemp("force"), extra) as a:
        start = a.gcs.mark()
        a.gcs.command(CMD_ARM_PERCH, 1, 0.25, 30.0, 0.0)
        raised = a.gcs.wait_text("Failsafe force_limit", 25.0)
        assert ": limp" in raised.text
        a.gcs.wait_status(mav.MAV_STATE_EMERGENCY, 3.0)
        a.gcs.wait_value("ARM_STATE", lambda v: v == PerchState.IDLE, 5.0)
        a.gcs.wait_text("Failsafe force_limit cleared", 10.0, since=start)
        a.gcs.wait_status(mav.MAV_STATE_ACTIVE, 5.0)
