"""Mission-borne commands go through the bridge's command codec: the same finiteness and range
checks as a COMMAND_LONG (issue 18). NaN means "not given" only where the mapping says so."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from mavlink_bridge.api import PerchRequest, SetConfigurationRequest
from mavlink_bridge.commands import (
    CMD_ARM_MODE,
    CMD_ARM_PERCH,
    CMD_ARM_SET_CONFIGURATION,
    CommandLimits,
    Denial,
    DenyReason,
)
from payload_app.cmd_demo import demo_config
from payload_app.commanding import mission_request
from payload_app.mission_follow import MissionEntry, PayloadCommand, payload_command_for_item

NAN = math.nan
SCRIPT_MESSAGE, SET_ACTUATOR = 217, 187


def mission_request_of(tmp_path, cmd: PayloadCommand):
    """The request of a mission item's command, with θ = 20°, δ = 90° commanded now."""
    perch = SimpleNamespace(approach_theta_rad=math.radians(30.0), approach_delta_rad=0.0)
    return mission_request(
        cmd, demo_config(str(tmp_path)),
        commanded_psi=lambda: (math.radians(20.0), math.radians(90.0)),
        perch=perch,  # type: ignore[arg-type]
        limits=CommandLimits(theta_max_deg=90.0, move_time_max_s=30.0))


def request_for(tmp_path, item: MissionEntry):
    cmd = payload_command_for_item(item, theta_max_deg=90.0)
    assert cmd is not None
    return mission_request_of(tmp_path, cmd)


@pytest.mark.parametrize(("params", "reason"), [
    ((CMD_ARM_SET_CONFIGURATION, 500.0, 0.0, 1.0), DenyReason.THETA_RANGE),
    ((CMD_ARM_SET_CONFIGURATION, 20.0, 0.0, -1.0), DenyReason.MOVE_TIME_RANGE),
    ((CMD_ARM_SET_CONFIGURATION, NAN, 0.0, 1.0), DenyReason.NOT_A_NUMBER),
    ((CMD_ARM_SET_CONFIGURATION, 20.0, math.inf, 1.0), DenyReason.NOT_A_NUMBER),
    ((CMD_ARM_PERCH, 1.0, 99.0, 30.0), DenyReason.THRESHOLD_RANGE),
    ((CMD_ARM_MODE, 7.0, 0.0, 0.0), DenyReason.BAD_ENUM),
])
def test_a_script_message_item_gets_a_command_long_s_checks(tmp_path, params, reason) -> None:
    out = request_for(tmp_path, MissionEntry(3, SCRIPT_MESSAGE, *params))
    assert isinstance(out, Denial) and out.reason is reason, out


def test_nan_where_the_mapping_allows_it_is_the_current_value(tmp_path) -> None:
    out = request_for(tmp_path, MissionEntry(2, SET_ACTUATOR, 0.5, NAN))  # δ unchanged
    assert isinstance(out, SetConfigurationRequest)
    assert out.theta_deg == pytest.approx(45.0) and out.delta_deg == pytest.approx(90.0)


def test_a_perch_item_without_arguments_keeps_the_configured_defaults(tmp_path) -> None:
    cmd = PayloadCommand(CMD_ARM_PERCH, (1.0, NAN, NAN, NAN), "mission item 4", 4)
    out = mission_request_of(tmp_path, cmd)
    assert out == PerchRequest(out.action, None, None, None)  # type: ignore[union-attr]
    cmd = PayloadCommand(CMD_ARM_PERCH, (1.0, 0.4, 500.0, NAN), "mission item 4", 4)
    bad = mission_request_of(tmp_path, cmd)
    assert isinstance(bad, Denial) and bad.reason is DenyReason.THETA_RANGE


def test_a_valid_item_becomes_the_same_request_as_its_command_long(tmp_path) -> None:
    out = request_for(tmp_path, MissionEntry(3, SCRIPT_MESSAGE, CMD_ARM_SET_CONFIGURATION,
                                             25.0, 370.0, 1.5))
    assert out == SetConfigurationRequest(25.0, 10.0, 1.5)  # δ wrapped as the codec wraps it
