"""The ground side of the command protocol and the telemetry decoding, as pure logic: when a
commander sends, polls and gives up; chunked STATUSTEXT; when a snapshot is complete."""

from __future__ import annotations

from typing import Any

from mavlink_bridge.api import CommandResult, TelemetryState
from mavlink_bridge.commands import CMD_ARM_PERCH, CMD_ARM_SET_CONFIGURATION, DUPLICATE_WINDOW_S
from mavlink_bridge.telemetry import Stream, encode_stream
from payload_app.ground_protocol import CommandExchange, StatusTexts, TelemetryDecoder
from payload_app.perch import PerchState
from testsupport.peer import m


def on_the_wire(msg: Any) -> Any:
    """``msg`` as a receiver decodes it (packed by the payload, 1:191)."""
    mav = m.MAVLink(None, 1, 191)
    return mav.decode(bytearray(msg.pack(mav)))


def sends(ex: CommandExchange, until_s: float, step_s: float = 0.05) -> list[tuple[float, int]]:
    out = []
    for k in range(round(until_s / step_s) + 1):
        t = round(k * step_s, 6)
        if ex.step(t):
            out.append((t, ex.confirmation))
    return out


def test_an_unanswered_command_is_sent_retries_plus_one_times_then_times_out() -> None:
    ex = CommandExchange(CMD_ARM_SET_CONFIGURATION, (30.0, 0.0, 2.0), timeout_s=60.0, now_s=0.0,
                         ack_timeout_s=1.0, retries=3)
    assert sends(ex, 10.0) == [(0.0, 0), (1.0, 1), (2.0, 2), (3.0, 3)]
    assert ex.timed_out and ex.result is None and ex.attempts == 4


def test_a_silent_running_action_is_polled_only_inside_the_duplicate_window() -> None:
    ex = CommandExchange(CMD_ARM_PERCH, (1.0, 0.3, 30.0, 0.0), timeout_s=100.0, now_s=0.0,
                         poll_s=2.0)
    assert ex.step(0.0)
    ex.on_ack(CommandResult.IN_PROGRESS, 10, 0, 0.0)
    polls = [t for t, _c in sends(ex, 30.0)]
    assert polls and max(polls) < DUPLICATE_WINDOW_S - 2.0 + 1e-9
    assert polls == [2.0, 4.0, 6.0]
    assert not ex.done and ex.wake_s(30.0) == ex.deadline_s


def test_after_the_final_ack_a_late_re_ack_changes_nothing_and_nothing_is_sent() -> None:
    ex = CommandExchange(CMD_ARM_SET_CONFIGURATION, (30.0,), timeout_s=10.0, now_s=0.0)
    ex.step(0.0)
    ex.on_ack(CommandResult.DENIED, 0, 2, 0.1)
    ex.on_ack(CommandResult.ACCEPTED, 100, 0, 0.2)
    assert ex.result is CommandResult.DENIED and ex.reason == 2
    assert sends(ex, 5.0) == []


def test_chunked_statustext_is_reassembled() -> None:
    texts = StatusTexts()
    texts.add(1.0, 4, "x" * 50, 7, 0)
    texts.add(1.0, 4, "tail", 7, 1)
    texts.add(1.1, 6, "short", 0, 0)
    assert [t for _s, _v, t in texts.since(0)] == ["x" * 50 + "tail", "short"]
    assert texts.since(1) == [(1.1, 6, "short")]


def test_a_snapshot_is_complete_once_every_stream_was_heard() -> None:
    dec = TelemetryDecoder()
    state = TelemetryState(force_base_n=(0.1, 0.2, 0.3), theta_deg=30.0, delta_deg=-90.0,
                           fmag_n=0.37, contact=True, perch_state=PerchState.PERCHED)
    for stream in (Stream.FORCE, Stream.ANGLES):
        for msg in encode_stream(m, stream, state, 1, 1):
            dec.feed(on_the_wire(msg), 1.0)
    assert not dec.snapshot(1.0, (1, 191)).complete
    for msg in encode_stream(m, Stream.STATE, state, 1, 1):
        dec.feed(on_the_wire(msg), 1.0)
    snap = dec.snapshot(1.5, (1, 191))
    assert snap.complete and snap.perch_state_name == "PERCHED" and snap.contact
    assert snap.theta_deg == 30.0 and snap.telemetry_age_s == 0.5
