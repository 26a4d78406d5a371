"""MAVLink 2 signing and commander authorisation, over UDP loopback."""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from mavlink_bridge.api import CommandResult, DenyReason, TareRequest
from mavlink_bridge.bridge import BridgeConfig, MavlinkBridge
from mavlink_bridge.commands import CMD_ARM_TARE
from mavlink_bridge.params import ParamStore, ParamType
from mavlink_bridge.security import Commander, SigningKeyError, load_key, read_timestamp
from payload_app.config import PARAM_TABLE
from testsupport.peer import Peer, m

KEY = bytes(range(32))
WRONG_KEY = bytes(range(1, 33))


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "signing.key"
    path.write_text(KEY.hex() + "\n")
    return path


@pytest.fixture
def signed_bridge(gcs: Peer, handler, tmp_path: Path, key_file: Path
                  ) -> Iterator[MavlinkBridge]:
    cfg = BridgeConfig(connection=f"udpout:127.0.0.1:{gcs.port}", system_id=1,
                       signing_key_file=key_file,
                       allowed_commanders=(Commander(255, 190), Commander(1, 1)))
    b = MavlinkBridge(cfg, handler, ParamStore(PARAM_TABLE, path=tmp_path / "params.json"))
    b.start()
    gcs.sign_with(KEY)
    gcs.wait_type("HEARTBEAT")
    yield b
    b.stop()


def test_signed_command_from_allowed_commander_is_executed(signed_bridge, gcs, handler) -> None:
    gcs.command(CMD_ARM_TARE)
    ack = gcs.wait_type("COMMAND_ACK")
    assert ack.result == CommandResult.ACCEPTED and ack.get_signed()
    assert handler.commands == [TareRequest()]


def test_unsigned_command_is_denied_without_effect(signed_bridge, gcs, handler) -> None:
    gcs.mav.signing.sign_outgoing = False
    gcs.command(CMD_ARM_TARE)
    ack = gcs.wait_type("COMMAND_ACK")
    assert (ack.result, ack.result_param2) == (CommandResult.DENIED, DenyReason.NOT_AUTHORIZED)
    assert handler.commands == []


def test_command_signed_with_a_wrong_key_is_denied(signed_bridge, gcs, handler) -> None:
    gcs.mav.signing.secret_key = WRONG_KEY
    gcs.command(CMD_ARM_TARE)
    gcs.mav.signing.secret_key = KEY  # to read the bridge's (signed) ACK
    ack = gcs.wait_type("COMMAND_ACK")
    assert (ack.result, ack.result_param2) == (CommandResult.DENIED, DenyReason.NOT_AUTHORIZED)
    assert handler.commands == []


def test_replayed_packet_is_not_executed_again(signed_bridge, gcs, handler) -> None:
    msg = m.MAVLink_command_long_message(1, 191, CMD_ARM_TARE, 0, 0, 0, 0, 0, 0, 0, 0)
    gcs.send(msg)
    packet = bytes(msg.get_msgbuf())
    assert gcs.wait_type("COMMAND_ACK").result == CommandResult.ACCEPTED
    gcs.conn.write(packet)  # the same bytes again: same signing timestamp
    ack = gcs.wait_type("COMMAND_ACK")
    assert (ack.result, ack.result_param2) == (CommandResult.DENIED, DenyReason.NOT_AUTHORIZED)
    assert handler.commands == [TareRequest()]


def test_new_stream_with_an_old_timestamp_is_rejected(signed_bridge, gcs, handler) -> None:
    gcs.sign_with(KEY, timestamp=int((time.time() - 1420070400 - 3600) * 100_000), link_id=7)
    gcs.command(CMD_ARM_TARE)
    ack = gcs.wait_type("COMMAND_ACK")
    assert ack.result == CommandResult.DENIED and handler.commands == []


def test_signed_command_from_a_system_not_allowed_is_denied(signed_bridge, gcs, handler) -> None:
    gcs.mav.srcSystem = 42
    gcs.command(CMD_ARM_TARE)
    ack = gcs.wait_type("COMMAND_ACK")
    assert (ack.result, ack.result_param2, ack.target_system) == (
        CommandResult.DENIED, DenyReason.NOT_AUTHORIZED, 42)
    assert handler.commands == []


def test_unsigned_param_set_has_no_effect_and_no_reply(signed_bridge, gcs) -> None:
    gcs.mav.signing.sign_outgoing = False
    gcs.send(m.MAVLink_param_set_message(1, 191, b"PERCH_TIMEOUT", 5.0, ParamType.REAL32))
    assert gcs.collect(0.3, {"PARAM_VALUE"}) == []
    assert signed_bridge.params.get("PERCH_TIMEOUT") == 60.0


def test_signed_param_set_is_applied(signed_bridge, gcs) -> None:
    gcs.send(m.MAVLink_param_set_message(1, 191, b"PERCH_TIMEOUT", 5.0, ParamType.REAL32))
    assert gcs.wait_type("PARAM_VALUE").param_value == 5.0


def test_unsigned_autopilot_telemetry_is_still_accepted(signed_bridge, gcs, handler) -> None:
    gcs.mav.signing.sign_outgoing = False
    gcs.mav.srcSystem, gcs.mav.srcComponent = 1, 1
    gcs.heartbeat(mav_type=2, autopilot=3)
    gcs.send(m.MAVLink_attitude_quaternion_message(10, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3))
    sample = handler.wait_event("attitude")
    assert sample.q_wxyz == (1.0, 0.0, 0.0, 0.0)


def test_everything_the_bridge_sends_is_signed(signed_bridge, gcs) -> None:
    msgs = gcs.collect(0.5)
    assert msgs and all(msg.get_signed() for msg in msgs)


def test_signing_timestamp_is_persisted_and_never_goes_back(signed_bridge, gcs, key_file,
                                                            handler, tmp_path) -> None:
    gcs.collect(0.2)
    signed_bridge.stop()
    stored = read_timestamp(key_file.with_name("signing.key.timestamp"))
    assert stored > 0
    again = MavlinkBridge(
        BridgeConfig(connection=f"udpout:127.0.0.1:{gcs.port}", system_id=1,
                     signing_key_file=key_file), handler, ParamStore(PARAM_TABLE))
    try:
        assert again.link.mav.signing.timestamp > stored
    finally:
        again.stop()


def test_key_is_never_printed(key_file: Path, caplog) -> None:
    caplog.set_level(logging.DEBUG)
    cfg = BridgeConfig(connection="udpout:127.0.0.1:9", system_id=1, signing_key_file=key_file)
    b = MavlinkBridge(cfg, object(), ParamStore(PARAM_TABLE))  # type: ignore[arg-type]
    try:
        text = repr(b.security) + repr(cfg) + caplog.text
        assert KEY.hex() not in text and str(KEY) not in text
    finally:
        b.stop()


def test_bad_key_files_are_named_without_their_content(tmp_path: Path) -> None:
    short = tmp_path / "short.key"
    short.write_bytes(b"secret-but-short")
    with pytest.raises(SigningKeyError, match=r"short\.key") as err:
        load_key(short)
    assert "secret" not in str(err.value)
    with pytest.raises(SigningKeyError, match="cannot read"):
        load_key(tmp_path / "missing.key")
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    assert load_key(raw) == KEY
