"""UART-RVC parser: the datasheet's frame, resynchronisation, counters, sequence gaps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from estimation.frames import quat_wxyz_to_matrix, rot_x, rot_y, rot_z
from estimation.imu.errors import ImuFrameError
from estimation.imu.rvc_parser import (
    MG_TO_MPS2,
    RvcParser,
    decode_rvc_frame,
    encode_rvc_frame,
    rvc_checksum,
)

# BNO08x datasheet 1000-3927 v1.17, §1.2.5.2: the worked example message.
DATASHEET_FRAME = bytes.fromhex("AA AA DE 01 00 92 FF 25 08 8D FE EC FF D1 03 00 00 00 E7")


def test_datasheet_example_frame_decodes_to_the_documented_values() -> None:
    f = decode_rvc_frame(DATASHEET_FRAME)
    assert f.index == 222
    assert f.yaw_deg == pytest.approx(0.01)
    assert f.pitch_deg == pytest.approx(-1.10)
    assert f.roll_deg == pytest.approx(20.85)
    assert f.accel_mg == (-371, -20, 977)
    ax, ay, az = f.accel_mps2
    assert (ax, ay, az) == pytest.approx((-3.638, -0.196, 9.581), abs=1e-3)


def test_datasheet_example_checksum_is_the_sum_of_bytes_2_to_17() -> None:
    assert rvc_checksum(DATASHEET_FRAME) == 0xE7


def test_encoder_reproduces_the_datasheet_frame() -> None:
    assert encode_rvc_frame(222, 0.01, -1.10, 20.85, (-371, -20, 977)) == DATASHEET_FRAME


def test_parser_sample_orientation_is_yaw_pitch_roll_applied_z_y_x() -> None:
    (s,) = RvcParser().feed(DATASHEET_FRAME, t_host_s=1.0)
    R = quat_wxyz_to_matrix(s.q_imuworld_imu_wxyz)
    expected = rot_z(math.radians(0.01)) @ rot_y(math.radians(-1.10)) @ rot_x(math.radians(20.85))
    np.testing.assert_allclose(R, expected, atol=1e-12)
    assert s.accel_imu_mps2 == pytest.approx(
        (-371 * MG_TO_MPS2, -20 * MG_TO_MPS2, 977 * MG_TO_MPS2)
    )
    assert s.t_host_s == 1.0 and s.sequence == 222 and s.source == "bno08x-rvc"


def test_decode_rejects_a_bad_checksum_with_a_message_naming_it() -> None:
    bad = DATASHEET_FRAME[:-1] + b"\x00"
    with pytest.raises(ImuFrameError, match="checksum"):
        decode_rvc_frame(bad)


def test_decode_rejects_a_wrong_length() -> None:
    with pytest.raises(ImuFrameError, match="19 bytes"):
        decode_rvc_frame(DATASHEET_FRAME[:-1])


def test_boot_banner_is_skipped_and_kept_for_the_log() -> None:
    p = RvcParser()
    banner = b"%Hillcrest Labs 10004563\r\n%SW Ver 3.2.13\r\n"
    samples = p.feed(banner + DATASHEET_FRAME)
    assert len(samples) == 1
    assert "Hillcrest Labs" in p.banner_text
    assert p.checksum_errors == 0 and p.framing_errors == 0


def test_frame_split_across_reads_is_decoded_once_complete() -> None:
    p = RvcParser()
    assert p.feed(DATASHEET_FRAME[:1]) == []
    assert p.feed(DATASHEET_FRAME[1:10]) == []
    assert len(p.feed(DATASHEET_FRAME[10:])) == 1


def test_corrupted_frame_counts_one_checksum_error_and_the_next_frame_survives() -> None:
    good = [encode_rvc_frame(i, 10.0, 5.0, -3.0, (10, 20, 990)) for i in range(3)]
    corrupted = bytearray(good[1])
    corrupted[6] ^= 0x40
    p = RvcParser()
    samples = p.feed(good[0] + bytes(corrupted) + good[2])
    assert [s.sequence for s in samples] == [0, 2]
    assert p.checksum_errors == 1
    assert p.dropped_frames == 1
    assert samples[1].dropped_before == 1


def test_index_gap_counts_dropped_frames_across_wraparound() -> None:
    p = RvcParser()
    frames = [encode_rvc_frame(i & 0xFF, 0, 0, 0) for i in (254, 255, 2)]
    samples = p.feed(b"".join(frames))
    assert [s.dropped_before for s in samples] == [0, 0, 2]
    assert p.dropped_frames == 2


def test_checksum_valid_frame_with_nonzero_reserved_byte_is_a_framing_error() -> None:
    body = bytearray(encode_rvc_frame(1, 0, 0, 0))
    body[17] = 0x01
    body[18] = sum(body[2:18]) & 0xFF
    p = RvcParser()
    assert p.feed(bytes(body)) == []
    assert p.framing_errors == 1


def test_bno086_motion_bytes_are_accepted_when_allowed() -> None:
    body = bytearray(encode_rvc_frame(1, 0, 0, 0))
    body[15], body[16] = 3, 1
    body[18] = sum(body[2:18]) & 0xFF
    assert len(RvcParser(allow_motion_bytes=True).feed(bytes(body))) == 1
    assert RvcParser().feed(bytes(body)) == []


angles = st.tuples(st.integers(-18000, 18000), st.integers(-9000, 9000), st.integers(-18000, 18000))
accels = st.tuples(
    st.integers(-2000, 2000),
    st.integers(-2000, 2000),
    st.integers(500, 1500).filter(lambda a: a & 0xFF),
)
chunk = st.one_of(
    st.tuples(st.just("frame"), angles, accels),
    st.tuples(st.just("garbage"), st.binary(min_size=1, max_size=40)),
    st.tuples(st.just("truncated"), angles, st.integers(1, 18)),
)


@settings(
    max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
@given(st.lists(chunk, min_size=1, max_size=25), st.integers(1, 64))
def test_garbage_and_truncated_frames_interleaved_lose_no_valid_frame(
    chunks: list[tuple], read_size: int
) -> None:
    stream = bytearray()
    expected: list[tuple[int, int, int, int]] = []
    index = 0
    for c in chunks:
        if c[0] == "frame":
            (y, p, r), acc = c[1], c[2]
            stream += encode_rvc_frame(index, y / 100, p / 100, r / 100, acc)
            expected.append((index, y, p, r))
            index = (index + 1) & 0xFF
        elif c[0] == "garbage":
            stream += c[1]
        else:
            (y, p, r), cut = c[1], c[2]
            stream += encode_rvc_frame(0x77, y / 100, p / 100, r / 100)[:cut]
    parser = RvcParser()
    got = []
    for i in range(0, len(stream), read_size):
        got.extend(parser.feed(bytes(stream[i : i + read_size]), t_host_s=0.0))
    assert [s.sequence for s in got] == [e[0] for e in expected]
    for sample, (_i, y, p, r) in zip(got, expected, strict=True):
        R_expected = rot_z(math.radians(y / 100)) @ rot_y(math.radians(p / 100))
        R_expected = R_expected @ rot_x(math.radians(r / 100))
        np.testing.assert_allclose(
            quat_wxyz_to_matrix(sample.q_imuworld_imu_wxyz), R_expected, atol=1e-9
        )
    # counters: every frame decoded, no index gap, every other byte accounted as discarded
    # (or still held back as a possible frame start at the end of the stream)
    assert parser.frames_ok == len(expected)
    assert parser.dropped_frames == 0 and parser.duplicate_frames == 0
    assert parser.bytes_discarded + parser.pending_bytes == len(stream) - 19 * len(expected)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.tuples(angles, st.integers(2, 18)), min_size=1, max_size=10))
def test_each_truncated_frame_before_a_valid_one_is_counted_as_an_error(
    cuts: list[tuple[tuple[int, int, int], int]],
) -> None:
    stream = bytearray()
    for i, ((y, p, r), cut) in enumerate(cuts):
        stream += encode_rvc_frame(0x55, y / 100, p / 100, r / 100)[:cut]
        stream += encode_rvc_frame(i, 0.0, 0.0, 0.0, (0, 0, 1000))
    parser = RvcParser()
    got = parser.feed(bytes(stream))
    assert [s.sequence for s in got] == list(range(len(cuts)))
    assert parser.checksum_errors + parser.framing_errors >= len(cuts)


@pytest.mark.parametrize("cut", [9, 12, 16, 18])
def test_a_cut_frame_whose_checksum_happens_to_pass_does_not_hide_the_next_frame(cut) -> None:
    """A frame cut short and completed by the next frame's first bytes can pass the checksum
    by chance (1 in 256); the whole frame inside it must still win."""
    import random

    rng = random.Random(cut)
    for _ in range(2000):
        y, p, r = rng.randint(-18000, 17999), rng.randint(-9000, 9000), rng.randint(-18000, 17999)
        stream = encode_rvc_frame(0x55, y / 100, p / 100, r / 100)[:cut]
        stream += encode_rvc_frame(7, 0.0, 0.0, 0.0, (0, 0, 1000))
        got = RvcParser().feed(stream)
        assert [s.sequence for s in got] == [7], (y, p, r)


def test_frames_that_arrive_together_are_back_dated_by_the_frame_period() -> None:
    frames = b"".join(encode_rvc_frame(i, 0.0, 0.0, 0.0) for i in (254, 255, 1))  # 0 dropped
    samples = RvcParser().feed(frames, t_host_s=5.0)
    assert [s.sequence for s in samples] == [254, 255, 1]
    assert [s.t_host_s for s in samples] == pytest.approx([4.97, 4.98, 5.0])
    assert [s.t_read_s for s in samples] == [5.0, 5.0, 5.0]  # when their bytes were read


def feed_one_by_one(parser: RvcParser, arrivals: np.ndarray) -> np.ndarray:
    """Frames 0, 1, 2, ... each fed when it arrives; the stamps in frame order. (A frame whose
    index is 0xAA completes only with the next one's bytes: it then arrives with it.)"""
    got = []
    for i, t in enumerate(arrivals):
        got.extend(parser.feed(encode_rvc_frame(i & 0xFF, 0.0, 0.0, 0.0), t_host_s=float(t)))
    assert len(got) == len(arrivals) - (1 if (len(arrivals) - 1) & 0xFF == 0xAA else 0)
    return np.array([x.t_host_s for x in got])[: len(arrivals)]


def test_a_late_reader_does_not_make_a_stale_frame_look_current() -> None:
    rng = np.random.default_rng(3)
    parser = RvcParser()
    sent = 100.0 + 0.01 * np.arange(300)
    late = rng.uniform(0.0005, 0.015, 300)  # the host reads each frame 0.5–15 ms late
    late[::10] = 0.0005  # now and then it reads one at once
    stamps = feed_one_by_one(parser, sent + late)
    err = stamps - sent
    # within the 0.5 ms floor plus the clock's rise (0.5 %) since the last prompt read
    assert np.all(err < 0.0016) and np.all(err > 0.0)  # the sending time, not the arrival
    arrived = sent + late
    arrived[0xAA] = arrived[0xAB]  # frame 0xAA completes with the next frame's bytes
    assert np.all(stamps <= arrived)  # never later than the bytes arrived


def test_the_frame_clock_follows_a_sensor_slower_than_its_nominal_rate() -> None:
    parser = RvcParser()
    period = 0.01004  # 0.4 % slow
    arrivals = np.arange(1000) * period + 0.001
    assert np.abs(feed_one_by_one(parser, arrivals) - arrivals).max() < 0.0001
