"""SH-2 over UART: framing, escapes, report layouts, feature responses, boot messages, gaps."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimation.imu import shtp_parser as sh
from estimation.imu.shtp_parser import ShtpParser, UartFrameDecoder

# A rotation vector (0x05) input report as the sensor sends it, built by hand from the SH-2
# layout: SHTP header (length 23 LE, channel 3, seq 0x10), base timestamp FB + u32 0,
# report 05, seq 0x21, status 0x03 (high accuracy, delay hi bits 0), delay 0,
# i = 0, j = 0, k = 0x2D41, real = 0x2D41 (Q14: 11585/16384 = 0.70709...), accuracy 0x0324 Q12.
RV_PACKET = bytes.fromhex(
    "17 00 03 10  FB 00 00 00 00  05 21 03 00  00 00  00 00  41 2D  41 2D  24 03"
)
RV_UART = b"\x7e\x01" + RV_PACKET + b"\x7e"  # no byte needs escaping here

# A game rotation vector (0x08, 12 bytes, no accuracy field): 180° about x (i = 1.0 → 0x4000).
GRV_PACKET = bytes.fromhex("15 00 03 11  FB 00 00 00 00  08 05 02 00  00 40  00 00  00 00  00 00")


def test_rotation_vector_report_decodes_quaternion_order_ijkr_and_accuracy() -> None:
    (s,) = ShtpParser().feed(RV_UART, t_host_s=2.0)
    c = 11585 / 16384
    norm = math.sqrt(2) * c
    assert s.q_imuworld_imu_wxyz == pytest.approx((c / norm, 0.0, 0.0, c / norm))
    assert s.accuracy_status == 3
    assert s.accuracy_rad == pytest.approx(0x0324 / 4096)
    assert s.report_id == sh.REPORT_ROTATION_VECTOR
    assert s.t_read_s == 2.0  # when its bytes were read
    assert s.sequence == 0x21
    assert s.latency_s == 0.0
    assert s.t_host_s == 2.0 and s.source == "bno08x-shtp"


def test_game_rotation_vector_report_has_no_accuracy_estimate() -> None:
    (s,) = ShtpParser().feed(b"\x7e\x01" + GRV_PACKET + b"\x7e")
    assert s.q_imuworld_imu_wxyz == pytest.approx((0.0, 1.0, 0.0, 0.0))
    assert s.accuracy_rad is None
    assert s.accuracy_status == 2
    assert s.report_id == sh.REPORT_GAME_ROTATION_VECTOR


def test_status_high_bits_and_delay_byte_form_the_14_bit_delay() -> None:
    rec = bytearray(RV_PACKET)
    rec[9 + 2] = 0x0B  # accuracy 3, delay bits 13:8 = 0b000010
    rec[9 + 3] = 0x05  # delay bits 7:0
    rec[5:9] = (10).to_bytes(4, "little")  # base timestamp delta 10 × 100 µs
    (s,) = ShtpParser().feed(sh.encode_uart_frame(bytes(rec)))
    assert s.accuracy_status == 3
    assert s.latency_s == pytest.approx((10 + (2 << 8 | 5)) * 100e-6)


def test_flag_and_escape_bytes_inside_a_packet_are_escaped_and_restored() -> None:
    packet = bytearray(RV_PACKET)
    packet[3] = 0x7E  # SHTP sequence number equal to the flag
    packet[10] = 0x7D  # report sequence equal to the escape byte
    uart = sh.encode_uart_frame(bytes(packet))
    assert b"\x7d\x5e" in uart and b"\x7d\x5d" in uart
    assert uart.count(b"\x7e") == 2
    (s,) = ShtpParser().feed(uart)
    assert s.sequence == 0x7D


def test_set_feature_command_layout_matches_sh2() -> None:
    cargo = sh.set_feature_command(sh.REPORT_ROTATION_VECTOR, 10_000)
    assert cargo == bytes.fromhex("FD 05 00 00 00 10 27 00 00 00 00 00 00 00 00 00 00")
    uart = sh.set_feature_packet(7, sh.REPORT_ROTATION_VECTOR, 10_000)
    assert uart[:2] == b"\x7e\x01" and uart[-1] == 0x7E
    assert uart[2:6] == bytes([21, 0, sh.CHANNEL_CONTROL, 7])
    assert sh.parse_host_command(cargo) == (sh.REPORT_ROTATION_VECTOR, 10_000)


def test_get_feature_response_on_control_channel_is_reported_as_an_event() -> None:
    cargo = sh.get_feature_response(sh.REPORT_GAME_ROTATION_VECTOR, 2500)
    p = ShtpParser()
    assert p.feed(sh.shtp_message(sh.CHANNEL_CONTROL, 0, cargo), t_host_s=3.0) == []
    (resp,) = p.events.feature_responses
    assert (resp.report_id, resp.report_interval_us, resp.t_host_s) == (0x08, 2500, 3.0)


def test_boot_messages_reset_advertisement_and_unsolicited_initialize_are_counted() -> None:
    p = ShtpParser()
    stream = (
        sh.shtp_message(sh.CHANNEL_COMMAND, 0, bytes([0x00, 1, 4, 0, 0, 0, 0]))
        + sh.shtp_message(sh.CHANNEL_EXECUTABLE, 0, bytes([sh.EXECUTABLE_RESET_COMPLETE]))
        + sh.shtp_message(sh.CHANNEL_CONTROL, 0, bytes([0xF1, 0, 0x84]) + bytes(13))
    )
    assert p.feed(stream) == []
    assert (p.events.advertisements, p.events.resets, p.events.initialize_responses) == (1, 1, 1)


def test_report_sequence_gap_counts_dropped_reports() -> None:
    p = ShtpParser()
    frames = [
        sh.shtp_message(
            3, ch_seq, sh.base_timestamp_record() + sh.rotation_report(8, seq, (1, 0, 0, 0))
        )
        for ch_seq, seq in ((0, 10), (1, 11), (4, 14))
    ]
    samples = p.feed(b"".join(frames))
    assert [s.dropped_before for s in samples] == [0, 0, 2]
    assert p.dropped_reports == 2
    assert p.packet_sequence_gaps == 2


def test_truncated_frame_is_a_length_error_and_the_next_frame_survives() -> None:
    p = ShtpParser()
    samples = p.feed(RV_UART[:12] + RV_UART)
    assert len(samples) == 1
    assert p.length_errors == 1


def test_escape_right_before_a_flag_is_a_framing_error() -> None:
    d = UartFrameDecoder()
    assert d.feed(b"\x7e\x01\x02\x7d\x7e") == []
    assert d.framing_errors == 1


def test_unknown_report_in_cargo_is_counted_not_fatal() -> None:
    p = ShtpParser()
    cargo = sh.base_timestamp_record() + bytes([0x60, 0, 0, 0])
    assert p.feed(sh.shtp_message(3, 0, cargo)) == []
    assert p.unknown_reports == 1


def test_batched_reports_in_one_cargo_all_decode() -> None:
    cargo = sh.base_timestamp_record() + b"".join(
        sh.rotation_report(5, i, (1.0, 0.0, 0.0, 0.0), accuracy_rad=0.1) for i in range(3)
    )
    samples = ShtpParser().feed(sh.shtp_message(3, 0, cargo))
    assert [s.sequence for s in samples] == [0, 1, 2]
    assert all(s.accuracy_rad == pytest.approx(0.1, abs=1e-3) for s in samples)


quat = st.tuples(*[st.floats(-1, 1, allow_nan=False) for _ in range(4)]).filter(
    lambda q: sum(c * c for c in q) > 0.25
)
item = st.one_of(
    st.tuples(st.just("report"), quat),
    st.tuples(st.just("garbage"), st.binary(min_size=1, max_size=30)),
    st.tuples(st.just("truncated"), st.integers(1, 20)),
)


@settings(max_examples=120, deadline=None, derandomize=True)
@given(st.lists(item, min_size=1, max_size=20), st.integers(1, 50))
def test_garbage_and_truncated_frames_interleaved_lose_no_report(
    items: list[tuple], read_size: int
) -> None:
    stream = bytearray()
    expected = []
    seq = 0
    for it in items:
        if it[0] == "report":
            n = math.sqrt(sum(c * c for c in it[1]))
            q = tuple(c / n for c in it[1])
            rec = sh.rotation_report(5, seq, q)  # type: ignore[arg-type]
            stream += sh.shtp_message(3, seq, sh.base_timestamp_record() + rec)
            expected.append((seq, q))
            seq += 1
        elif it[0] == "garbage":
            stream += it[1]
        else:
            stream += sh.shtp_message(
                3, 200, sh.base_timestamp_record() + sh.rotation_report(5, 200, (1, 0, 0, 0))
            )[: it[1]]
    # A stream ends at a flag in practice (next message); close a trailing partial frame.
    stream += b"\x7e"
    p = ShtpParser()
    got = []
    for i in range(0, len(stream), read_size):
        got.extend(p.feed(bytes(stream[i : i + read_size])))
    got_real = [s for s in got if s.sequence != 200]
    assert [s.sequence for s in got_real] == [e[0] for e in expected]
    for s, (_seq, q) in zip(got_real, expected, strict=True):
        sign = (
            1.0 if sum(a * b for a, b in zip(s.q_imuworld_imu_wxyz, q, strict=True)) > 0 else -1.0
        )
        assert all(abs(a - sign * b) < 2e-4 for a, b in zip(s.q_imuworld_imu_wxyz, q, strict=True))


def test_report_with_a_non_unit_quaternion_is_rejected_as_corrupt() -> None:
    rec = bytearray(sh.rotation_report(5, 0, (1.0, 0.0, 0.0, 0.0)))
    rec[5] ^= 0x10  # high byte of i: |q| far from 1
    p = ShtpParser()
    assert p.feed(sh.shtp_message(3, 0, sh.base_timestamp_record() + bytes(rec))) == []
    assert p.bad_norm_reports == 1


def test_implausible_base_timestamp_drops_the_latency_not_the_sample() -> None:
    cargo = sh.base_timestamp_record(0x00FF0000) + sh.rotation_report(5, 0, (1.0, 0.0, 0.0, 0.0))
    p = ShtpParser()
    (s,) = p.feed(sh.shtp_message(3, 0, cargo))
    assert s.latency_s is None and p.bad_timestamps == 1


# An accelerometer (0x01) input report, by hand from the SH-2 layout (Reference Manual 6.5.9):
# report 01, seq 0x07, status 0x03, delay 0, x = 0x0100 (Q8: 1.0 m/s²), y = 0xFF80 (-0.5),
# z = 0x09CE (2510/256 = 9.8047 m/s²), in the same cargo as the rotation vector above.
ACC_RECORD = bytes.fromhex("01 07 03 00  00 01  80 FF  CE 09")


def _cargo_packet(channel_seq: int, records: bytes) -> bytes:
    return sh.encode_uart_frame(sh.build_shtp_packet(sh.CHANNEL_REPORTS, channel_seq, records))


def test_accelerometer_report_decodes_q8_mps2_and_pairs_with_the_rotation_of_its_cargo() -> None:
    records = RV_PACKET[4:9] + ACC_RECORD + RV_PACKET[9:]  # base timestamp, accel, rotation
    parser = ShtpParser()
    (s,) = parser.feed(_cargo_packet(0x10, records), t_host_s=2.0)
    assert s.report_id == sh.REPORT_ROTATION_VECTOR
    assert s.accel_imu_mps2 == pytest.approx((1.0, -0.5, 2510 / 256))
    assert parser.accel_reports == 1 and parser.accel_paired == 1
    # the encoder writes the same bytes the hand-built record holds
    assert sh.accelerometer_report(7, (1.0, -0.5, 2510 / 256)) == ACC_RECORD
    assert sh.decode_accelerometer_report(ACC_RECORD) == (7, 3, 0, pytest.approx(
        (1.0, -0.5, 2510 / 256)))


def test_a_rotation_sample_takes_the_newest_accelerometer_reading_only_when_it_is_recent() -> None:
    parser = ShtpParser(accel_max_age_s=0.015)
    ts = RV_PACKET[4:9]
    rv = RV_PACKET[9:]
    assert parser.feed(_cargo_packet(0, ts + ACC_RECORD), t_host_s=1.000) == []
    # a rotation 10 ms later in its own cargo: paired with the held reading
    (near,) = parser.feed(_cargo_packet(1, ts + rv), t_host_s=1.010)
    assert near.accel_imu_mps2 == pytest.approx((1.0, -0.5, 2510 / 256))
    # 30 ms after the reading, with no newer one: none, never a stale value
    rv2 = bytearray(rv)
    rv2[1] = 0x22  # the next rotation sequence number
    (far,) = parser.feed(_cargo_packet(2, ts + bytes(rv2)), t_host_s=1.030)
    assert far.accel_imu_mps2 is None
    assert parser.accel_paired == 1 and parser.dropped_reports == 0
    # a reset forgets the reading
    parser.feed(sh.shtp_message(sh.CHANNEL_EXECUTABLE, 0, bytes([sh.EXECUTABLE_RESET_COMPLETE])))
    rv3 = bytearray(rv)
    rv3[1] = 0x23
    parser.feed(_cargo_packet(3, ts + ACC_RECORD), t_host_s=2.0)
    parser.feed(sh.shtp_message(sh.CHANNEL_EXECUTABLE, 1, bytes([sh.EXECUTABLE_RESET_COMPLETE])))
    (after_reset,) = parser.feed(_cargo_packet(4, ts + bytes(rv3)), t_host_s=2.001)
    assert after_reset.accel_imu_mps2 is None


def test_a_short_accelerometer_record_is_an_imu_frame_error() -> None:
    from estimation.imu.errors import ImuFrameError

    with pytest.raises(ImuFrameError):
        sh.decode_accelerometer_report(ACC_RECORD[:8])
