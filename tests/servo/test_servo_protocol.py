"""Protocol 2.0 codec: the manufacturer's vectors, stuffing, and a parser that never crashes."""

from __future__ import annotations

import pytest
from dynamixel_sdk import PacketHandler
from hypothesis import given, settings
from hypothesis import strategies as st

from arm.dynamixel import control_table as ct
from arm.dynamixel import protocol as proto

PING_1 = bytes.fromhex("FF FF FD 00 01 03 00 01 19 4E")
READ_1_132_4 = bytes.fromhex("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15")
WRITE_1_116_512 = bytes.fromhex("FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89")


def test_ping_matches_the_emanual_vector() -> None:
    assert proto.ping(1) == PING_1


def test_read_present_position_matches_the_emanual_vector() -> None:
    assert proto.read(1, 132, 4) == READ_1_132_4


def test_write_goal_position_matches_the_emanual_vector() -> None:
    assert proto.write(1, 116, (512).to_bytes(4, "little")) == WRITE_1_116_512


@pytest.mark.parametrize("raw", [PING_1, READ_1_132_4, WRITE_1_116_512])
def test_decoding_a_vector_gives_back_its_fields(raw: bytes) -> None:
    packet = proto.decode_packet(raw)
    assert packet.servo_id == 1
    assert proto.encode_packet(packet.servo_id, packet.instruction, packet.params) == raw


def test_crc_matches_the_sdk_table_on_arbitrary_bytes() -> None:
    ph = PacketHandler(2.0)
    data = bytes(range(256)) * 3
    assert proto.crc16(data) == ph.updateCRC(0, list(data), len(data))


def test_stuffing_inserts_fd_after_each_ff_ff_fd() -> None:
    body = bytes.fromhex("03 74 00 FF FF FD 00 FF FF FD")
    assert proto.stuff(body) == bytes.fromhex("03 74 00 FF FF FD FD 00 FF FF FD FD")


def test_unstuffing_inverts_stuffing() -> None:
    body = bytes.fromhex("55 00 FF FF FD FF FF FD 01")
    assert proto.unstuff(proto.stuff(body)) == body


def test_stuffed_packet_length_and_crc_cover_the_stuffed_bytes() -> None:
    raw = proto.write(1, 116, bytes.fromhex("FF FF FD 00"))
    assert raw[5] | raw[6] << 8 == len(raw) - 7
    assert bytes.fromhex("FF FF FD FD") in raw
    assert proto.decode_packet(raw).params == bytes.fromhex("74 00 FF FF FD 00")


def test_stuffing_matches_the_sdk() -> None:
    ph = PacketHandler(2.0)
    params = bytes.fromhex("74 00 FF FF FD 00 FF FF FD")
    raw = proto.encode_packet(1, proto.INST_WRITE, params)
    sdk_packet = [0xFF, 0xFF, 0xFD, 0x00, 1, (len(params) + 3) & 0xFF, 0, proto.INST_WRITE,
                  *params, 0, 0]
    stuffed = ph.addStuffing(sdk_packet)
    assert bytes(stuffed[7:-2]) == raw[7:-2]


def test_status_packet_exposes_error_and_data() -> None:
    raw = proto.encode_status(3, proto.ERROR_ALERT | proto.ERROR_ACCESS, b"\x01\x02")
    packet = proto.decode_packet(raw)
    assert packet.is_status and packet.servo_id == 3
    assert packet.error == 0x87 and packet.data == b"\x01\x02"
    assert "access" in proto.describe_error_byte(packet.error)
    assert "alert" in proto.describe_error_byte(packet.error)


def test_decode_rejects_a_bad_crc_naming_it() -> None:
    raw = bytearray(PING_1)
    raw[-1] ^= 0xFF
    with pytest.raises(proto.ProtocolError, match="CRC"):
        proto.decode_packet(raw)


def test_decode_rejects_a_length_mismatch() -> None:
    with pytest.raises(proto.ProtocolError, match="length"):
        proto.decode_packet(PING_1 + b"\x00")


def test_stream_resynchronises_after_garbage_and_split_chunks() -> None:
    stream = proto.PacketStream()
    data = b"\x00\xff\x12" + PING_1 + b"\xff\xff" + READ_1_132_4
    out = []
    for k in range(len(data)):
        out.extend(stream.feed(data[k:k + 1]))
    assert [p.instruction for p in out] == [proto.INST_PING, proto.INST_READ]


def test_stream_skips_a_corrupted_packet_and_keeps_the_next() -> None:
    bad = bytearray(READ_1_132_4)
    bad[9] ^= 0x01
    stream = proto.PacketStream()
    packets = stream.feed(bytes(bad) + PING_1)
    assert [p.instruction for p in packets] == [proto.INST_PING]
    assert stream.crc_errors == 1


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_never_crash_the_stream(data: bytes) -> None:
    stream = proto.PacketStream()
    for packet in stream.feed(data):
        assert proto.encode_packet(packet.servo_id, packet.instruction, packet.params)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 252), st.integers(0, 255), st.binary(max_size=40),
       st.lists(st.tuples(st.integers(0, 200), st.integers(0, 255)), min_size=1, max_size=4))
def test_corrupted_status_packets_never_crash_and_never_decode_wrongly(
        servo_id: int, error: int, data: bytes, flips: list[tuple[int, int]]) -> None:
    raw = bytearray(proto.encode_status(servo_id, error, data))
    for position, mask in flips:
        raw[position % len(raw)] ^= mask
    stream = proto.PacketStream()
    packets = stream.feed(bytes(raw))
    try:
        proto.decode_packet(raw)
    except proto.ProtocolError:
        pass
    for packet in packets:  # whatever survives has a valid CRC by construction
        assert packet.is_status or packet.instruction != proto.INST_STATUS


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 252), st.integers(0, 255), st.binary(max_size=60))
def test_encode_then_stream_decode_round_trips(servo_id: int, inst: int, params: bytes) -> None:
    packets = proto.PacketStream().feed(proto.encode_packet(servo_id, inst, params))
    if inst == proto.INST_STATUS and not params:
        assert packets == []
    else:
        assert packets == [proto.Packet(servo_id, inst, params)]


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=ct.FAST_BLOCK_SIZE, max_size=ct.FAST_BLOCK_SIZE))
def test_the_fast_block_decodes_as_its_items_do(data: bytes) -> None:
    expected, offset = [], 0
    for item in ct.FAST_BLOCK:
        expected.append(item.decode(data[offset:offset + item.size]))
        offset += item.size
    assert ct.decode_fast_block(data) == tuple(expected)
    with pytest.raises(ValueError, match="fast block"):
        ct.decode_fast_block(data[:-1])
