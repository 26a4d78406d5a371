"""Bad input: every byte stream we parse, fuzzed (bounded form of the campaign).

Given hostile bytes, when they reach the parser or the running bridge, then nothing crashes,
every malformed command is denied or ignored, and nothing reaches the arm that the
specification does not allow."""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from arm.dynamixel import protocol as proto
from estimation.imu.rvc_parser import RvcParser, encode_rvc_frame
from estimation.imu.shtp_parser import ShtpParser, rotation_report, shtp_message
from mavlink_bridge.bridge import BridgeConfig, MavlinkBridge
from mavlink_bridge.params import ParamStore
from payload_app.config import PARAM_TABLE, Config, ConfigError, parse_config
from sitl_tests.reliability import fuzz_mavlink, fuzz_parsers, oracle
from testsupport.peer import Peer, encoder, m

FUZZ = settings(max_examples=300, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])


# --- campaigns (seeded mutation engine) ---------------------------------------------------
def test_mavlink_fuzz_on_the_running_bridge_moves_nothing_unintended() -> None:
    r = fuzz_mavlink.run_mavlink_fuzz(6000, seed=11)
    assert r.bridge_alive, r.notes
    assert r.crashes == 0, r.notes
    assert r.unintended_motions == 0
    assert r.malformed_not_denied == 0
    assert r.acks_missing == 0
    assert r.params_out_of_range == 0
    assert r.commands_addressed > 500  # the campaign did reach the command path
    assert r.ftp_bad_replies == 0
    assert r.ftp_replies > 100  # and the FTP server


@pytest.mark.parametrize("run", [fuzz_parsers.run_rvc_fuzz, fuzz_parsers.run_shtp_fuzz,
                                 fuzz_parsers.run_dynamixel_stream_fuzz],
                         ids=["rvc", "shtp", "dynamixel"])
def test_stream_parsers_survive_mutated_streams(run: Any) -> None:
    r = run(5000)
    assert r.crashes == 0, r.notes
    assert r.bad_outputs == 0
    assert r.outputs > 0  # valid frames inside the noise are still found


def test_sdk_on_hostile_status_packets_keeps_the_goals_still() -> None:
    r = fuzz_parsers.run_dynamixel_sdk_fuzz(150)
    assert r.crashes == 0, r.notes
    assert r.bad_outputs == 0, r.extra


def test_mutated_config_files_give_config_errors_only(tmp_path: Path) -> None:
    r = fuzz_parsers.run_config_fuzz(400, tmp_dir=tmp_path)
    assert r.crashes == 0, r.notes
    assert r.bad_outputs == 0


# --- hypothesis: the parsers on arbitrary bytes mixed with valid frames ---------------------
def _with_frames(frames: st.SearchStrategy[bytes]) -> st.SearchStrategy[list[bytes]]:
    return st.lists(st.one_of(st.binary(max_size=120), frames), max_size=10)


rvc_frames = st.builds(encode_rvc_frame, st.integers(0, 255), st.floats(-180, 180),
                       st.floats(-90, 90), st.floats(-180, 180))
shtp_frames = st.builds(
    lambda seq, w, x, y, z: shtp_message(3, seq, rotation_report(
        8, seq, (w, x, y, z) if abs(w) + abs(x) + abs(y) + abs(z) > 0.1 else (1, 0, 0, 0))),
    st.integers(0, 255), *[st.floats(-1, 1)] * 4)
status_packets = st.builds(proto.encode_status, st.integers(0, 252), st.integers(0, 255),
                           st.binary(max_size=20))


@FUZZ
@given(chunks=_with_frames(rvc_frames))
def test_rvc_parser_yields_only_unit_quaternions(chunks: list[bytes]) -> None:
    parser = RvcParser()
    for chunk in chunks:
        for sample in parser.feed(chunk, 0.0):
            assert fuzz_parsers.sample_ok(sample)


@FUZZ
@given(chunks=_with_frames(shtp_frames))
def test_shtp_parser_yields_only_unit_quaternions(chunks: list[bytes]) -> None:
    parser = ShtpParser()
    for chunk in chunks:
        for sample in parser.feed(chunk, 0.0):
            assert fuzz_parsers.sample_ok(sample)


@FUZZ
@given(chunks=_with_frames(status_packets))
def test_dynamixel_stream_yields_only_whole_valid_packets(chunks: list[bytes]) -> None:
    stream = proto.PacketStream()
    for chunk in chunks:
        for packet in stream.feed(chunk):
            raw = (proto.encode_status(packet.servo_id, packet.error, packet.data)
                   if packet.is_status else
                   proto.encode_packet(packet.servo_id, packet.instruction, packet.params))
            assert proto.decode_packet(raw) == packet  # what came out is a well-formed packet


toml_scalars = st.one_of(
    st.booleans(), st.integers(min_value=-(2 ** 70), max_value=2 ** 70),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20))
toml_values = st.recursive(toml_scalars, lambda inner: st.lists(inner, max_size=4)
                           | st.dictionaries(st.text(max_size=8), inner, max_size=3),
                           max_leaves=6)
known_keys = st.sampled_from(["length_m", "theta_max_deg", "driver", "port", "baud", "ids",
                              "control_rate_hz", "connection", "system_id", "component_id",
                              "signing_key_file", "allowed_commanders", "kind", "rate_hz",
                              "directory", "imu_stale_s", "recovery_s", "force_limit_n"])
sections = st.sampled_from(["arm", "servos", "imu", "estimator", "mavlink", "perch",
                            "failsafe", "log", "bogus"])


@FUZZ
@given(data=st.dictionaries(sections, st.dictionaries(known_keys | st.text(max_size=8),
                                                      toml_values, max_size=4), max_size=4))
def test_config_parser_raises_config_error_or_returns_a_config(data: dict[str, Any]) -> None:
    try:
        cfg = parse_config(data)
    except ConfigError as exc:
        assert str(exc).strip()
    else:
        assert isinstance(cfg, Config)


# --- hypothesis: hostile commands and PARAM_SETs on the running bridge ----------------------
class _Rig:
    def __init__(self, tmp: Path) -> None:
        self.handler = oracle.RecordingHandler()
        self.peer = Peer.udp()
        self.store = ParamStore(PARAM_TABLE, path=tmp / "params.json")
        self.bridge = MavlinkBridge(BridgeConfig(
            connection=f"udpout:127.0.0.1:{self.peer.port}", system_id=1,
            download_mission=False), self.handler, self.store)
        self.bridge.start()
        self.peer.wait_heard()
        self.gcs = encoder(255, 190)

    def close(self) -> None:
        self.bridge.stop()
        self.peer.close()


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[_Rig]:
    r = _Rig(tmp_path_factory.mktemp("rel-hyp"))
    yield r
    r.close()


hostile = st.one_of(st.floats(width=32), st.sampled_from([0.0, 1.0, 2.0, 90.0, 30.0, -1.0]))


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(command=st.sampled_from(sorted(oracle.MOTION)), params=st.tuples(*[hostile] * 7))
def test_a_hostile_command_moves_the_arm_only_if_the_spec_allows_it(
        rig: _Rig, command: int, params: tuple[float, ...]) -> None:
    before = len(rig.handler.commands)
    rig.peer.send_packed(m.MAVLink_command_long_message(1, 191, command, 0, *params), rig.gcs)
    ack = rig.peer.next("COMMAND_ACK", 3.0, lambda msg: msg.command == command)
    assert ack is not None, "every addressed command is answered"
    wire = struct.unpack("<7f", struct.pack("<7f", *params))
    moved = len(rig.handler.commands) - before
    if oracle.motion_is_valid(command, wire):
        assert moved == 1 and ack.result == 0
    else:
        assert moved == 0 and ack.result not in (0, 5)


@settings(max_examples=100, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(name=st.one_of(st.binary(min_size=16, max_size=16),
                      st.sampled_from([b"EST_CONT_THR", b"LINK_TIMEOUT", b"EST_KIND",
                                       b"ARM_THETA_MAX\xff\xfe\xfd"])),
       value=st.floats(width=32), ptype=st.sampled_from([6, 9, 0, 255]))
def test_a_hostile_param_set_never_stores_an_out_of_range_value(
        rig: _Rig, name: bytes, value: float, ptype: int) -> None:
    payload = struct.pack("<fBB16sB", value, 1, 191, name, ptype)
    rig.peer.send_bytes(fuzz_mavlink.raw_frame(23, payload, 168))
    rig.peer.sync(encoder(254, 77))
    for spec in rig.store.table:
        v = rig.store.get(spec.name)
        assert math.isfinite(v) and spec.minimum <= v <= spec.maximum
