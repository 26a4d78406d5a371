"""Properties of the command protocol state machine (no sockets): exactly one ACK per
attempt, whatever the commands, and no execution without a valid request."""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from mavlink_bridge.api import CommandOutcome, CommandResult
from mavlink_bridge.commands import (
    CMD_ARM_SET_CONFIGURATION,
    DIALECT_COMMANDS,
    SUPPORTED_COMMANDS,
    CommandIn,
    CommandLimits,
    CommandProcessor,
    Denial,
    parse_request,
)
from testsupport.fakes import FakeHandler
from testsupport.peer import m

COMMANDS = [*sorted(SUPPORTED_COMMANDS), 400, 176]  # plus two the payload does not support
PARAM = st.one_of(st.floats(width=32, allow_nan=True, allow_infinity=True),
                  st.sampled_from([0.0, 1.0, 2.0, 30.0, 250.0, CMD_ARM_SET_CONFIGURATION, -1.0]))


@st.composite
def command_messages(draw: Any) -> Any:
    command = draw(st.sampled_from(COMMANDS))
    target = draw(st.sampled_from([(1, 191), (1, 0), (0, 0), (1, 1), (2, 191)]))
    params = [draw(PARAM) for _ in range(7)]
    msg = m.MAVLink_command_long_message(target[0], target[1], command,
                                         draw(st.integers(0, 3)), *params)
    msg._header.srcSystem = draw(st.sampled_from([255, 254]))
    msg._header.srcComponent = 190
    return msg


def addressed(msg: Any) -> bool:
    if msg.target_system not in (0, 1):
        return False
    return msg.target_component == 191 or (msg.target_component == 0
                                           and msg.command in DIALECT_COMMANDS)


@settings(max_examples=150, deadline=None)
@given(msgs=st.lists(command_messages(), min_size=1, max_size=25),
       long_actions=st.booleans())
def test_every_addressed_command_gets_exactly_one_ack_and_others_none(
        msgs: list[Any], long_actions: bool) -> None:
    handler = FakeHandler()
    if long_actions:
        handler.outcome = CommandOutcome.in_progress(0)
    acks: list[tuple[tuple[int, int], int, CommandResult]] = []
    processor = CommandProcessor(
        handler, lambda to, cmd, res, _p, _r: acks.append((to, cmd, res)), lambda fn: fn(),
        our_ids=lambda: (1, 191), limits=CommandLimits, authorized=lambda _m: True,
        lock_take=lambda _s, _t: True, bridge_command=lambda _c, _t: None,
    )
    for i, msg in enumerate(msgs):
        before = len(acks)
        processor.handle_command(msg, float(i))
        sent = acks[before:]
        if addressed(msg):
            assert len(sent) == 1
            to, command, _result = sent[0]
            assert (to, command) == ((msg.get_srcSystem(), 190), msg.command)
        else:
            assert sent == []
    # nothing was executed that does not parse into a valid request
    for request in handler.commands:
        assert not isinstance(request, Denial)


@settings(max_examples=100, deadline=None)
@given(params=st.lists(PARAM, min_size=7, max_size=7), command=st.sampled_from(COMMANDS))
def test_a_request_is_only_built_from_finite_parameters_it_uses(params: list[float],
                                                                command: int) -> None:
    cmd = CommandIn((255, 190), (1, 191), command, tuple(params))  # type: ignore[arg-type]
    result = parse_request(cmd, CommandLimits())
    if not isinstance(result, Denial):
        values = [getattr(result, f.name) for f in fields(result)]
        assert all(math.isfinite(v) for v in values if isinstance(v, float))
