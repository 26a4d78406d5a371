"""Heartbeat, health and telemetry streams over UDP loopback; chunking and rate limits."""

from __future__ import annotations

from dataclasses import replace

import pytest

from mavlink_bridge.api import CommandResult, DenyReason, Health, PeerKind
from mavlink_bridge.commands import MAV_CMD_REQUEST_MESSAGE, MAV_CMD_SET_MESSAGE_INTERVAL
from mavlink_bridge.params import ParamStore
from mavlink_bridge.telemetry import (
    StatusTextQueue,
    Stream,
    StreamScheduler,
    chunk_statustext,
    default_byte_rate,
)
from payload_app.config import PARAM_TABLE
from payload_app.perch import PerchState
from testsupport.peer import m

from .conftest import make_bridge

DEFAULT_RATES = {s: ParamStore(PARAM_TABLE).get(s.param_name) for s in Stream}
RADIO_BUDGET_B_S = 0.2 * 57600 / 10  # 20 % of a 57,600-baud radio (10 bits per byte)


def names(msgs) -> list[str]:
    return [x.name for x in msgs]


def test_heartbeat_identifies_an_onboard_controller_at_one_hertz(bridge, gcs) -> None:
    # the rate is a benchmark figure; here: it repeats, and does not flood (2.2 s gave 2..3
    # until a loaded CI machine delayed one past the window)
    hbs = gcs.collect(4.5, {"HEARTBEAT"})
    assert 2 <= len(hbs) <= 7
    assert all((h.type, h.autopilot, h.system_status) == (18, 8, 4) for h in hbs)
    assert all((h.get_srcSystem(), h.get_srcComponent()) == (1, 191) for h in hbs)


@pytest.mark.parametrize("health, status", [(Health.CRITICAL, 5), (Health.EMERGENCY, 6)])
def test_heartbeat_status_follows_app_health(bridge, gcs, handler, health, status) -> None:
    handler.state = replace(handler.state, health=health)
    hb = gcs.wait_type("HEARTBEAT", pred=lambda h: h.system_status == status)
    assert hb.system_status == status


def test_force_and_named_values_carry_the_app_state(bridge, gcs) -> None:
    msgs = gcs.collect(1.1, {"DEBUG_VECT", "NAMED_VALUE_FLOAT", "ARM_STATUS"})
    force = [x for x in msgs if x.get_type() == "DEBUG_VECT"]
    assert force and (force[0].name, force[0].x, force[0].y, force[0].z) == (
        "ARM_FORCE", 1.0, -2.0, 3.0)
    values = {x.name: x.value for x in msgs if x.get_type() == "NAMED_VALUE_FLOAT"}
    assert values == pytest.approx({"ARM_THETA": 30.0, "ARM_DELTA": 45.0, "ARM_FMAG": 3.74,
                                    "ARM_CONT": 1.0, "ARM_STATE": float(PerchState.APPROACH)})
    status = [x for x in msgs if x.get_type() == "ARM_STATUS"]
    assert status and list(status[0].force) == [1.0, -2.0, 3.0]
    assert status[0].perch_state == PerchState.APPROACH


def test_set_message_interval_changes_and_disables_a_stream(bridge, gcs) -> None:
    gcs.command(MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_DEBUG_VECT, 20_000)  # 50 Hz
    assert gcs.wait_type("COMMAND_ACK").result == CommandResult.ACCEPTED
    fast = len(gcs.collect(1.0, {"DEBUG_VECT"}))
    # 50 Hz, not the default 10 Hz: a loaded machine sends fewer (33 at load 8), never more
    assert 15 < fast <= 60
    gcs.command(MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_DEBUG_VECT, -1)
    gcs.wait_type("COMMAND_ACK")
    gcs.collect(0.1)
    assert gcs.collect(0.5, {"DEBUG_VECT"}) == []
    # back to the TEL_FORCE_HZ default
    gcs.command(MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_DEBUG_VECT, 0)
    gcs.wait_type("COMMAND_ACK")
    assert 3 <= len(gcs.collect(0.6, {"DEBUG_VECT"})) <= 8


def test_set_message_interval_refuses_foreign_messages_and_silly_intervals(bridge, gcs) -> None:
    # the autopilot's message, not ours
    gcs.command(MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000)
    ack = gcs.wait_type("COMMAND_ACK")
    assert (ack.result, ack.result_param2) == (CommandResult.DENIED, DenyReason.UNKNOWN_MESSAGE)
    gcs.command(MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, 10)  # 100 kHz
    ack = gcs.wait_type("COMMAND_ACK")
    assert (ack.result, ack.result_param2) == (CommandResult.DENIED, DenyReason.INTERVAL_RANGE)


def test_request_message_sends_it_once_after_the_ack(bridge, gcs) -> None:
    gcs.command(MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_ARM_STATUS, -1)
    gcs.wait_type("COMMAND_ACK")
    gcs.collect(0.05)
    gcs.command(MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_ARM_STATUS)
    assert gcs.wait_type("COMMAND_ACK").result == CommandResult.ACCEPTED
    assert len(gcs.collect(0.4, {"ARM_STATUS"})) == 1


def test_request_message_interval_reports_the_current_interval(bridge, gcs) -> None:
    gcs.command(MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_MESSAGE_INTERVAL, 250)
    gcs.wait_type("COMMAND_ACK")
    reply = gcs.wait_type("MESSAGE_INTERVAL")
    assert (reply.message_id, reply.interval_us) == (250, 100_000)


def test_send_force_now_goes_out_even_with_the_stream_off(bridge, gcs, handler) -> None:
    gcs.command(MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_DEBUG_VECT, -1)
    gcs.wait_type("COMMAND_ACK")
    gcs.collect(0.1)
    bridge.send_force_now(replace(handler.state, force_base_n=(0.5, 0.25, -1.0)))
    got = gcs.wait_type("DEBUG_VECT")
    assert (got.x, got.y, got.z) == (0.5, 0.25, -1.0)


def test_force_and_status_carry_their_imu_sample_time_in_the_monotonic_clock() -> None:
    from mavlink_bridge.api import TelemetryState
    from mavlink_bridge.telemetry import encode_force, encode_stream

    state = TelemetryState(force_base_n=(0.1, 0.0, 0.0), sample_time_s=1234.5678)
    assert encode_force(m, state, 99).time_usec == 1_234_567_800
    (status,) = encode_stream(m, Stream.STATUS, state, 5, 99)
    assert status.time_usec == 1_234_567_800
    assert encode_force(m, TelemetryState(), 99).time_usec == 99  # no sample yet: now
    assert encode_force(m, replace(state, sample_time_s=float("nan")), 7).time_usec == 7


def test_bridge_timestamps_are_the_monotonic_clock(bridge, gcs) -> None:
    import time

    got = gcs.wait_type("NAMED_VALUE_FLOAT")
    assert abs(got.time_boot_ms - (int(time.monotonic() * 1e3) & 0xFFFFFFFF)) < 2000


def test_statustext_from_the_app_reaches_the_gcs(bridge, gcs) -> None:
    bridge.send_statustext("perch: contact", severity=5)
    text = gcs.wait_type("STATUSTEXT", pred=lambda t: t.text.startswith("perch"))
    assert (text.text, text.severity, text.id) == ("perch: contact", 5, 0)


def test_long_statustext_arrives_in_chunks_that_reassemble(bridge, gcs) -> None:
    long = "fault: servo 3 overload; torque off; arm limp; " * 3
    bridge.send_statustext(long, severity=3)
    chunks = [t for t in gcs.collect(2.5, {"STATUSTEXT"}) if t.id != 0]
    assert [c.chunk_seq for c in chunks] == list(range(len(chunks)))
    assert "".join(c.text for c in chunks) == long


def test_gcs_link_lost_after_its_heartbeats_stop(gcs, handler, tmp_path) -> None:
    params = ParamStore(PARAM_TABLE, config_values={"mavlink.link_timeout_s": 0.5})
    b = make_bridge(gcs, handler, tmp_path, params=params)
    b.start()
    try:
        gcs.wait_type("HEARTBEAT")
        gcs.heartbeat()
        text = gcs.wait_type("STATUSTEXT", pred=lambda t: "link lost" in t.text)
        assert text.text == "link lost: gcs"
        assert handler.events[:2] == [("restored", PeerKind.GCS), ("lost", PeerKind.GCS)]
    finally:
        b.stop()


# --- pure -----------------------------------------------------------------------------------
def test_default_telemetry_fits_twenty_percent_of_a_57600_baud_radio() -> None:
    rate = default_byte_rate(m, DEFAULT_RATES)
    statustext_worst = 2.0 * 66  # the rate limiter's sustained 2 full STATUSTEXT/s
    assert rate + statustext_worst <= RADIO_BUDGET_B_S
    assert default_byte_rate(m, DEFAULT_RATES, signed=True) + statustext_worst + 2 * 13 <= (
        RADIO_BUDGET_B_S)


def test_chunking_marks_the_end_even_for_an_exact_multiple_of_fifty() -> None:
    assert chunk_statustext("x" * 50, 9) == [(b"x" * 50, 0, 0)]
    chunks = chunk_statustext("y" * 100, 9)
    assert [(len(t), i, s) for t, i, s in chunks] == [(50, 9, 0), (50, 9, 1), (0, 9, 2)]


def test_statustext_rate_limit_allows_a_burst_then_the_rate() -> None:
    q = StatusTextQueue(rate_per_s=2.0, burst=4, max_queued=8)
    for i in range(10):
        q.push(f"event {i}", 6)
    assert q.dropped == 2
    assert len(q.pop_due(0.0)) == 4
    assert q.pop_due(0.1) == []
    assert len(q.pop_due(1.1)) == 2


def test_scheduler_does_not_burst_after_a_stall() -> None:
    s = StreamScheduler({Stream.FORCE: 10.0})
    assert s.due(0.0) == [Stream.FORCE]
    assert s.due(5.0) == [Stream.FORCE]
    assert s.due(5.01) == []
