"""The command protocol over real UDP loopback, pymavlink as the commander."""

from __future__ import annotations

import math
import time

from hypothesis import given, settings
from hypothesis import strategies as st

from mavlink_bridge.api import (
    CommandOutcome,
    CommandResult,
    DenyReason,
    DriveMode,
    ModeRequest,
    PerchAction,
    PerchRequest,
    SetConfigurationRequest,
    SetTipPositionRequest,
    TareRequest,
)
from mavlink_bridge.commands import (
    CMD_ARM_CONTROL,
    CMD_ARM_MODE,
    CMD_ARM_PERCH,
    CMD_ARM_SET_CONFIGURATION,
    CMD_ARM_SET_TIP_POSITION,
    CMD_ARM_TARE,
    MAV_CMD_DO_GRIPPER,
    MAV_CMD_REQUEST_MESSAGE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    CommandIn,
    CommandLimits,
    Denial,
    parse_request,
)
from testsupport.peer import m

LIMITS = CommandLimits(theta_max_deg=90.0, move_time_max_s=30.0, arm_length_m=0.222)


def cmd(command: int, *params: float) -> CommandIn:
    p = (*params, *[0.0] * (7 - len(params)))
    return CommandIn((255, 190), (1, 191), command, p)  # type: ignore[arg-type]


def acks(gcs, command: int, duration_s: float = 0.3):
    return [a for a in gcs.collect(duration_s, {"COMMAND_ACK"}) if a.command == command]


# --- parsing (pure) -----------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(theta=st.floats(allow_nan=True, allow_infinity=True, width=32))
def test_set_configuration_accepts_exactly_theta_in_zero_to_theta_max(theta: float) -> None:
    result = parse_request(cmd(CMD_ARM_SET_CONFIGURATION, theta, 10.0, 2.0), LIMITS)
    if math.isfinite(theta) and 0.0 <= theta <= 90.0:
        assert result == SetConfigurationRequest(theta, 10.0, 2.0)
    else:
        assert isinstance(result, Denial)
        assert result.reason in (DenyReason.THETA_RANGE, DenyReason.NOT_A_NUMBER)


@settings(max_examples=40, deadline=None)
@given(t=st.floats(allow_nan=True, allow_infinity=True, width=32))
def test_move_time_must_be_positive_and_bounded(t: float) -> None:
    result = parse_request(cmd(CMD_ARM_SET_CONFIGURATION, 10.0, 0.0, t), LIMITS)
    assert isinstance(result, SetConfigurationRequest) == (math.isfinite(t) and 0 < t <= 30)


def test_delta_is_wrapped_to_plus_minus_180() -> None:
    result = parse_request(cmd(CMD_ARM_SET_CONFIGURATION, 10.0, 270.0, 1.0), LIMITS)
    assert isinstance(result, SetConfigurationRequest) and result.delta_deg == -90.0


def test_tip_position_beyond_arm_length_is_denied_as_out_of_workspace() -> None:
    result = parse_request(cmd(CMD_ARM_SET_TIP_POSITION, 0.0, 0.0, 230.0, 1.0), LIMITS)
    assert isinstance(result, Denial) and result.reason is DenyReason.WORKSPACE
    ok = parse_request(cmd(CMD_ARM_SET_TIP_POSITION, 50.0, 0.0, 200.0, 1.0), LIMITS)
    assert isinstance(ok, SetTipPositionRequest) and ok.p_base_m == (0.05, 0.0, 0.2)


def test_perch_actions_and_their_checks() -> None:
    assert parse_request(cmd(CMD_ARM_PERCH, 0), LIMITS) == PerchRequest(PerchAction.ABORT)
    assert parse_request(cmd(CMD_ARM_PERCH, 2, math.nan), LIMITS) == PerchRequest(
        PerchAction.RELEASE)
    assert parse_request(cmd(CMD_ARM_PERCH, 1, 1.5, 30, 90), LIMITS) == PerchRequest(
        PerchAction.START, 1.5, 30.0, 90.0)
    for bad, reason in [((3,), DenyReason.BAD_ENUM), ((1.5,), DenyReason.BAD_ENUM),
                        ((1, 0.0, 30, 0), DenyReason.THRESHOLD_RANGE),
                        ((1, 1.0, 120, 0), DenyReason.THETA_RANGE),
                        ((1, math.nan, 30, 0), DenyReason.NOT_A_NUMBER)]:
        result = parse_request(cmd(CMD_ARM_PERCH, *bad), LIMITS)
        assert isinstance(result, Denial) and result.reason is reason, bad


def test_mode_tare_and_gripper_requests() -> None:
    assert parse_request(cmd(CMD_ARM_MODE, 2), LIMITS) == ModeRequest(DriveMode.STOW)
    assert isinstance(parse_request(cmd(CMD_ARM_MODE, 7), LIMITS), Denial)
    assert parse_request(cmd(CMD_ARM_TARE), LIMITS) == TareRequest()
    assert parse_request(cmd(MAV_CMD_DO_GRIPPER, 1, 1), LIMITS) == PerchRequest(
        PerchAction.START, via_gripper=True)
    assert parse_request(cmd(MAV_CMD_DO_GRIPPER, 1, 0), LIMITS) == PerchRequest(
        PerchAction.RELEASE, via_gripper=True)


# --- protocol over UDP ----------------------------------------------------------------------
def test_every_command_is_acked_exactly_once_to_its_sender(bridge, gcs, handler) -> None:
    sent = [(CMD_ARM_SET_CONFIGURATION, (30, 45, 2)), (CMD_ARM_SET_TIP_POSITION, (0, 0, 200, 1)),
            (CMD_ARM_PERCH, (0,)), (CMD_ARM_TARE, ()), (CMD_ARM_MODE, (1,)),
            (MAV_CMD_DO_GRIPPER, (1, 1)),
            (MAV_CMD_REQUEST_MESSAGE, (m.MAVLINK_MSG_ID_ARM_STATUS,)),
            (MAV_CMD_SET_MESSAGE_INTERVAL, (m.MAVLINK_MSG_ID_DEBUG_VECT, 200000))]
    for command, params in sent:
        gcs.command(command, *params)
    got = gcs.collect(0.5, {"COMMAND_ACK"})
    assert sorted(a.command for a in got) == sorted(c for c, _ in sent)
    assert all(a.result == CommandResult.ACCEPTED for a in got)
    assert all((a.target_system, a.target_component) == (255, 190) for a in got)
    assert len(handler.commands) == 6


def test_command_int_is_handled_like_command_long(bridge, gcs, handler) -> None:
    gcs.send(m.MAVLink_command_int_message(1, 191, 0, CMD_ARM_SET_CONFIGURATION, 0, 0,
                                           20, -30, 1.5, 0, 0, 0, 0))
    ack = gcs.wait_type("COMMAND_ACK")
    assert ack.result == CommandResult.ACCEPTED
    assert handler.commands == [SetConfigurationRequest(20.0, -30.0, 1.5)]


def test_command_int_tip_position_travels_in_x_y_z(bridge, gcs, handler) -> None:
    gcs.send(m.MAVLink_command_int_message(1, 191, 0, CMD_ARM_SET_TIP_POSITION, 0, 0,
                                           0, 0, 0, 2.5, 40, -30, 180.0))
    assert gcs.wait_type("COMMAND_ACK").result == CommandResult.ACCEPTED
    assert handler.commands == [SetTipPositionRequest(40.0, -30.0, 180.0, 2.5)]


def test_retransmitted_command_is_reacked_not_executed_twice(bridge, gcs, handler) -> None:
    gcs.command(CMD_ARM_TARE, confirmation=0)
    gcs.command(CMD_ARM_TARE, confirmation=1)
    gcs.command(CMD_ARM_TARE, confirmation=2)
    got = acks(gcs, CMD_ARM_TARE, 0.5)
    assert len(got) == 3 and all(a.result == CommandResult.ACCEPTED for a in got)
    assert handler.commands == [TareRequest()]
    assert bridge.status().commands["duplicates"] == 2


def test_same_command_with_confirmation_zero_is_a_new_attempt(bridge, gcs, handler) -> None:
    gcs.command(CMD_ARM_TARE)
    gcs.wait_type("COMMAND_ACK")
    gcs.command(CMD_ARM_TARE)
    gcs.wait_type("COMMAND_ACK")
    assert handler.commands == [TareRequest(), TareRequest()]


def test_nan_parameter_is_denied_with_reason_and_no_motion(bridge, gcs, handler) -> None:
    gcs.command(CMD_ARM_SET_CONFIGURATION, math.nan, 0, 2)
    ack = gcs.wait_type("COMMAND_ACK")
    assert ack.result == CommandResult.DENIED
    assert ack.result_param2 == DenyReason.NOT_A_NUMBER
    assert handler.commands == []


def test_out_of_range_theta_is_denied_and_explained(bridge, gcs, handler) -> None:
    gcs.command(CMD_ARM_SET_CONFIGURATION, 120, 0, 2)
    ack = gcs.wait_type("COMMAND_ACK")
    assert (ack.result, ack.result_param2) == (CommandResult.DENIED, DenyReason.THETA_RANGE)
    text = gcs.wait_type("STATUSTEXT")
    assert "theta" in text.text and handler.commands == []


def test_theta_limit_follows_arm_theta_max_but_never_exceeds_the_arm_model(
        bridge, gcs, handler) -> None:
    gcs.send(m.MAVLink_param_set_message(1, 191, b"ARM_THETA_MAX", 60.0, 9))
    gcs.wait_type("PARAM_VALUE")
    gcs.command(CMD_ARM_SET_CONFIGURATION, 70, 0, 2)
    assert gcs.wait_type("COMMAND_ACK").result_param2 == DenyReason.THETA_RANGE
    gcs.send(m.MAVLink_param_set_message(1, 191, b"ARM_THETA_MAX", 120.0, 9))
    gcs.wait_type("PARAM_VALUE")
    gcs.command(CMD_ARM_SET_CONFIGURATION, 100, 0, 2)  # the arm model (ArmParams) says 90°
    assert gcs.wait_type("COMMAND_ACK").result_param2 == DenyReason.THETA_RANGE
    assert handler.commands == []


def test_long_action_reports_in_progress_then_final(bridge, gcs, handler) -> None:
    handler.outcome = CommandOutcome.in_progress(0)
    gcs.command(CMD_ARM_SET_CONFIGURATION, 30, 0, 2)
    first = gcs.wait_type("COMMAND_ACK")
    assert (first.result, first.progress) == (CommandResult.IN_PROGRESS, 0)
    action = handler.actions[0]
    action.progress(50)
    mid = gcs.wait_type("COMMAND_ACK")
    assert (mid.result, mid.progress) == (CommandResult.IN_PROGRESS, 50)
    action.finish(CommandResult.ACCEPTED)
    final = gcs.wait_type("COMMAND_ACK")
    assert (final.result, final.progress) == (CommandResult.ACCEPTED, 100)
    action.progress(70)  # after the end: ignored
    assert acks(gcs, CMD_ARM_SET_CONFIGURATION, 0.2) == []


def test_retransmission_during_a_long_action_gets_its_progress(bridge, gcs, handler) -> None:
    handler.outcome = CommandOutcome.in_progress(0)
    gcs.command(CMD_ARM_SET_CONFIGURATION, 30, 0, 2)
    gcs.wait_type("COMMAND_ACK")
    handler.actions[0].progress(40)
    gcs.wait_type("COMMAND_ACK")
    gcs.command(CMD_ARM_SET_CONFIGURATION, 30, 0, 2, confirmation=1)
    again = gcs.wait_type("COMMAND_ACK")
    assert (again.result, again.progress) == (CommandResult.IN_PROGRESS, 40)
    assert len(handler.commands) == 1


def test_cancel_stops_a_running_action_with_final_cancelled(bridge, gcs, handler) -> None:
    handler.outcome = CommandOutcome.in_progress(0)
    gcs.command(CMD_ARM_PERCH, 1, 1.0, 30, 0)
    gcs.wait_type("COMMAND_ACK")
    gcs.send(m.MAVLink_command_cancel_message(1, 191, CMD_ARM_PERCH))
    final = gcs.wait_type("COMMAND_ACK")
    assert (final.command, final.result) == (CMD_ARM_PERCH, CommandResult.CANCELLED)
    assert handler.cancelled == [handler.actions[0]]
    handler.actions[0].finish(CommandResult.ACCEPTED)  # too late: ignored
    assert acks(gcs, CMD_ARM_PERCH, 0.2) == []


def test_a_newer_attempt_of_the_same_command_still_gets_the_running_ones_final_ack(
        bridge, gcs, handler) -> None:
    # through ArduPilot there is no COMMAND_CANCEL (it drops id 80): a perch is stopped with
    # ARM_PERCH abort, the same command id. The start's attempt still ends with its final ACK.
    handler.outcome = CommandOutcome.in_progress(10)
    gcs.command(CMD_ARM_PERCH, 1, 1.0, 30, 0)
    assert gcs.wait_type("COMMAND_ACK").result == CommandResult.IN_PROGRESS
    start = handler.actions[0]
    handler.outcome = CommandOutcome.accepted()

    def abort(request, action):  # the app ends the running start, then accepts the abort
        start.finish(CommandResult.CANCELLED)
        return CommandOutcome.accepted()
    handler.on_command = abort  # type: ignore[method-assign]
    gcs.command(CMD_ARM_PERCH, 0)
    got = sorted((a.result, a.progress) for a in acks(gcs, CMD_ARM_PERCH, 0.5))
    assert got == [(CommandResult.ACCEPTED, 0), (CommandResult.CANCELLED, 10)]
    start.finish(CommandResult.ACCEPTED)  # already finished: nothing more
    assert acks(gcs, CMD_ARM_PERCH, 0.2) == []


def test_cancel_refused_by_the_app_leaves_the_action_running(bridge, gcs, handler) -> None:
    handler.outcome = CommandOutcome.in_progress(0)
    handler.cancel_result = False
    gcs.command(CMD_ARM_SET_CONFIGURATION, 10, 0, 5)
    gcs.wait_type("COMMAND_ACK")
    gcs.send(m.MAVLink_command_cancel_message(1, 191, CMD_ARM_SET_CONFIGURATION))
    assert acks(gcs, CMD_ARM_SET_CONFIGURATION, 0.3) == []
    assert not handler.actions[0].finished


def test_app_exception_becomes_failed_ack(bridge, gcs, handler) -> None:
    def boom(request, action):
        raise RuntimeError("servo bus down")
    handler.on_command = boom  # type: ignore[method-assign]
    gcs.command(CMD_ARM_TARE)
    ack = gcs.wait_type("COMMAND_ACK")
    assert (ack.result, ack.result_param2) == (CommandResult.FAILED, DenyReason.INTERNAL)


def test_unknown_command_to_our_component_is_unsupported(bridge, gcs) -> None:
    gcs.command(400, 1)  # MAV_CMD_COMPONENT_ARM_DISARM
    ack = gcs.wait_type("COMMAND_ACK")
    assert (ack.command, ack.result) == (400, CommandResult.UNSUPPORTED)


def test_broadcast_handles_our_commands_and_ignores_others(bridge, gcs, handler) -> None:
    gcs.command(400, 1, target=(1, 0))
    gcs.command(MAV_CMD_DO_GRIPPER, 1, 1, target=(1, 0))
    gcs.command(CMD_ARM_TARE, target=(0, 0))
    got = gcs.collect(0.4, {"COMMAND_ACK"})
    assert [a.command for a in got] == [CMD_ARM_TARE]
    assert handler.commands == [TareRequest()]


def test_commands_for_other_components_or_systems_are_ignored(bridge, gcs, handler) -> None:
    gcs.command(CMD_ARM_TARE, target=(1, 1))
    gcs.command(CMD_ARM_TARE, target=(2, 191))
    assert gcs.collect(0.3, {"COMMAND_ACK"}) == []
    assert handler.commands == []


def as_sender(gcs, system_id: int):
    """The same socket, another commander (MAVLink routes by ids, not by address)."""
    gcs.mav.srcSystem = system_id
    return gcs


def test_second_commander_is_rejected_while_first_holds_the_lock(bridge, gcs, handler) -> None:
    gcs.command(CMD_ARM_TARE)
    assert gcs.wait_type("COMMAND_ACK").result == CommandResult.ACCEPTED
    as_sender(gcs, 254).command(CMD_ARM_TARE)
    ack = gcs.wait_type("COMMAND_ACK")
    assert (ack.result, ack.result_param2, ack.target_system) == (
        CommandResult.TEMPORARILY_REJECTED, DenyReason.LOCKED, 254)
    assert len(handler.commands) == 1


def test_the_status_already_says_what_a_command_did_when_its_ack_leaves(bridge, gcs,
                                                                        handler) -> None:
    seen: list[tuple[object, int]] = []
    send = bridge._send

    def send_and_look(msg):  # on the bridge's thread, as each message leaves
        if msg.get_type() == "COMMAND_ACK":
            st = bridge.status()
            seen.append((st.lock_holder, st.commands["acks_sent"]))
        send(msg)

    bridge._send = send_and_look
    gcs.command(CMD_ARM_CONTROL, 1)
    assert gcs.wait_type("COMMAND_ACK").result == CommandResult.ACCEPTED
    assert seen == [((255, 190), 1)]


def test_explicit_release_lets_another_commander_take_control(bridge, gcs, handler) -> None:
    gcs.command(CMD_ARM_CONTROL, 1)
    assert gcs.wait_type("COMMAND_ACK").result == CommandResult.ACCEPTED
    assert bridge.status().lock_holder == (255, 190)
    gcs.command(CMD_ARM_CONTROL, 0)
    assert gcs.wait_type("COMMAND_ACK").result == CommandResult.ACCEPTED
    as_sender(gcs, 254).command(CMD_ARM_TARE)
    assert gcs.wait_type("COMMAND_ACK").result == CommandResult.ACCEPTED
    assert bridge.status().lock_holder == (254, 190)


def test_lock_is_released_when_its_holder_goes_silent(gcs, handler, tmp_path) -> None:
    from mavlink_bridge.params import ParamStore
    from payload_app.config import PARAM_TABLE

    from .conftest import make_bridge
    params = ParamStore(PARAM_TABLE, config_values={"mavlink.link_timeout_s": 0.5})
    b = make_bridge(gcs, handler, tmp_path, params=params)
    b.start()
    try:
        gcs.wait_type("HEARTBEAT")
        gcs.command(CMD_ARM_TARE)
        gcs.wait_type("COMMAND_ACK")
        time.sleep(0.8)  # the holder (255) says nothing for longer than LINK_TIMEOUT
        gcs.wait_type("STATUSTEXT", pred=lambda t: "control released" in t.text)
        as_sender(gcs, 254).command(CMD_ARM_TARE)
        assert gcs.wait_type("COMMAND_ACK").result == CommandResult.ACCEPTED
    finally:
        b.stop()


def test_cancel_from_another_commander_does_not_stop_the_action(bridge, gcs, handler) -> None:
    handler.outcome = CommandOutcome.in_progress(0)
    gcs.command(CMD_ARM_SET_CONFIGURATION, 10, 0, 5)
    gcs.wait_type("COMMAND_ACK")
    as_sender(gcs, 254).send(m.MAVLink_command_cancel_message(1, 191, CMD_ARM_SET_CONFIGURATION))
    assert acks(gcs, CMD_ARM_SET_CONFIGURATION, 0.3) == []
    assert handler.cancelled == [] and not handler.actions[0].finished
