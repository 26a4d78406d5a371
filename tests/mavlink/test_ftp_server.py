"""The FTP server as a pure state machine: request payload in, reply payloads out (no link)."""

from __future__ import annotations

import errno
import struct
import zlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavlink_bridge.ftp_codec import (
    HEADER_LEN,
    MAX_DATA,
    PAYLOAD_LEN,
    FtpError,
    FtpOpcode,
    FtpPacket,
    decode_ftp,
    encode_ftp,
    mavlink_crc32,
)
from mavlink_bridge.ftp_files import FtpFileError, VirtualFile, VirtualTree
from mavlink_bridge.ftp_server import FtpServer
from payload_app.config import PARAM_TABLE

GCS = (255, 190)
OTHER = (250, 1)
BIG = bytes(range(256)) * 8  # 2048 bytes: several packets and bursts
TREE = VirtualTree({
    "@PARAM/param.pck": VirtualFile(lambda q: b"pck" + q.get("withdefaults", "0").encode(),
                                    {"withdefaults": lambda v: v in ("0", "1")}),
    "@COMP/general.json": VirtualFile(lambda _q: b'{"version":1}'),
    "logs/big.bin": VirtualFile(lambda _q: BIG),
})


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def server(clock: Clock | None = None, **kwargs: int) -> FtpServer:
    return FtpServer(TREE, clock=clock or Clock(), **kwargs)


def request(op: FtpOpcode, seq: int = 7, session: int = 0, data: bytes = b"", offset: int = 0,
            size: int | None = None) -> bytes:
    # padded like a real FILE_TRANSFER_PROTOCOL payload
    return encode_ftp(FtpPacket(seq, session, op, offset=offset, data=data, size=size)).ljust(
        PAYLOAD_LEN, b"\x00")


def one(srv: FtpServer, payload: bytes, client: tuple[int, int] = GCS) -> FtpPacket:
    replies = srv.handle(payload, client)
    assert len(replies) == 1
    return decode_ftp(replies[0])


def nak_code(reply: FtpPacket) -> int:
    assert reply.opcode == FtpOpcode.NAK
    return reply.data[0]


def open_file(srv: FtpServer, path: bytes, client: tuple[int, int] = GCS, session: int = 0,
              seq: int = 7) -> tuple[int, int]:
    reply = one(srv, request(FtpOpcode.OPEN_FILE_RO, seq=seq, session=session, data=path),
                client)
    assert reply.opcode == FtpOpcode.ACK, reply
    return reply.session, struct.unpack("<I", reply.data)[0]


def test_mavlink_crc32_is_zlibs_crc_from_a_zero_seed_without_final_inversion() -> None:
    assert mavlink_crc32(b"") == 0
    # the raw CRC register: zlib's result with its two inversions undone
    assert mavlink_crc32(b"123456789") == zlib.crc32(b"123456789", 0xFFFFFFFF) ^ 0xFFFFFFFF
    assert mavlink_crc32(b"6789", mavlink_crc32(b"12345")) == mavlink_crc32(b"123456789")


def test_open_read_terminate_returns_the_file_and_frees_the_session() -> None:
    srv = server()
    sid, size = open_file(srv, b"@COMP/general.json")
    assert size == len(b'{"version":1}')
    reply = one(srv, request(FtpOpcode.READ_FILE, seq=8, session=sid, size=100))
    assert (reply.opcode, reply.req_opcode, reply.seq, reply.data) == (
        FtpOpcode.ACK, FtpOpcode.READ_FILE, 9, b'{"version":1}')
    assert nak_code(one(srv, request(FtpOpcode.READ_FILE, seq=10, session=sid,
                                     offset=size))) == FtpError.EOF
    assert one(srv, request(FtpOpcode.TERMINATE_SESSION, seq=11, session=sid)).opcode == \
        FtpOpcode.ACK
    assert srv.open_sessions == 0
    assert nak_code(one(srv, request(FtpOpcode.READ_FILE, seq=12, session=sid))) == \
        FtpError.INVALID_SESSION


def test_reply_sequence_is_the_request_sequence_plus_one_and_wraps() -> None:
    reply = one(server(), request(FtpOpcode.NONE, seq=0xFFFF))
    assert (reply.opcode, reply.seq) == (FtpOpcode.ACK, 0)


def test_burst_read_streams_the_file_with_advancing_sequence_and_marks_the_last_packet() -> None:
    srv = server(burst_max_packets=4)
    sid, size = open_file(srv, b"logs/big.bin")
    got = bytearray()
    offset, seq = 0, 20
    while True:
        replies = [decode_ftp(r) for r in srv.handle(
            request(FtpOpcode.BURST_READ_FILE, seq=seq, session=sid, offset=offset, size=200),
            GCS)]
        assert [r.seq for r in replies] == list(range(seq + 1, seq + 1 + len(replies)))
        assert [r.burst_complete for r in replies] == [False] * (len(replies) - 1) + [True]
        for r in replies:
            if r.opcode == FtpOpcode.NAK:
                assert r.data[0] == FtpError.EOF
                break
            assert r.offset == len(got) and len(r.data) <= 200
            got += r.data
        if replies[-1].opcode == FtpOpcode.NAK or len(got) == size:
            break
        offset, seq = len(got), seq + len(replies) + 1
    assert bytes(got) == BIG


def test_burst_that_ends_on_a_packet_boundary_ends_with_eof() -> None:
    srv = server()
    sid, _ = open_file(srv, b"logs/big.bin")
    replies = [decode_ftp(r) for r in srv.handle(
        request(FtpOpcode.BURST_READ_FILE, session=sid, offset=len(BIG) - 256, size=128), GCS)]
    assert [(r.opcode, len(r.data), r.burst_complete) for r in replies] == [
        (FtpOpcode.ACK, 128, False), (FtpOpcode.ACK, 128, False), (FtpOpcode.NAK, 1, True)]
    assert replies[-1].data[0] == FtpError.EOF


def test_a_session_holds_the_file_as_it_was_when_opened() -> None:
    values = [b"old"]
    tree = VirtualTree({"f": VirtualFile(lambda _q: values[0])})
    srv = FtpServer(tree, clock=Clock())
    sid = decode_ftp(srv.handle(request(FtpOpcode.OPEN_FILE_RO, data=b"f"), GCS)[0]).session
    values[0] = b"new!"
    reply = one(srv, request(FtpOpcode.READ_FILE, seq=9, session=sid))
    assert reply.data == b"old"


def test_query_selects_a_variant_and_an_unknown_one_is_not_found() -> None:
    srv = server()
    sid, _ = open_file(srv, b"@PARAM/param.pck?withdefaults=1")
    assert one(srv, request(FtpOpcode.READ_FILE, seq=9, session=sid)).data == b"pck1"
    reply = one(srv, request(FtpOpcode.OPEN_FILE_RO, seq=10, session=1,
                             data=b"@PARAM/param.pck?x=1"))
    assert nak_code(reply) == FtpError.FILE_NOT_FOUND


def test_list_directory_gives_entries_from_the_offset_then_eof() -> None:
    srv = server()
    root = one(srv, request(FtpOpcode.LIST_DIRECTORY, data=b"/"))
    assert root.data.split(b"\x00")[:-1] == [b"D@COMP", b"D@PARAM", b"Dlogs"]
    second = one(srv, request(FtpOpcode.LIST_DIRECTORY, seq=9, data=b"/", offset=2))
    assert second.data == b"Dlogs\x00"
    logs = one(srv, request(FtpOpcode.LIST_DIRECTORY, seq=11, data=b"logs"))
    assert logs.data == f"Fbig.bin\t{len(BIG)}".encode() + b"\x00"
    assert nak_code(one(srv, request(FtpOpcode.LIST_DIRECTORY, seq=13, data=b"logs",
                                     offset=1))) == FtpError.EOF


@pytest.mark.parametrize("path", ["", "/", "a?x=1", "../a", "x" * 201])
def test_a_tree_refuses_a_served_path_it_could_not_serve(path: str) -> None:
    with pytest.raises(ValueError):
        VirtualTree({path: VirtualFile(lambda _q: b"")})


def test_crc32_of_a_file_is_mavlinks_crc32() -> None:
    reply = one(server(), request(FtpOpcode.CALC_FILE_CRC32, data=b"/logs/big.bin"))
    assert reply.opcode == FtpOpcode.ACK
    assert struct.unpack("<I", reply.data)[0] == mavlink_crc32(BIG)


@pytest.mark.parametrize("path", [b"../etc/passwd", b"@PARAM/../../etc/passwd",
                                  b"/logs/./../../x", b"..", b"logs/.."])
def test_a_path_that_leaves_the_tree_is_refused_with_eacces(path: bytes) -> None:
    srv = server()
    for op in (FtpOpcode.OPEN_FILE_RO, FtpOpcode.LIST_DIRECTORY, FtpOpcode.CALC_FILE_CRC32):
        reply = one(srv, request(op, seq=int(op) * 2, data=path))
        assert (nak_code(reply), reply.data[1]) == (FtpError.FAIL_ERRNO, errno.EACCES)
    assert srv.stats.refused_paths == 3


def test_refusals_are_reported_at_most_once_per_period() -> None:
    clock, texts = Clock(), []
    srv = FtpServer(TREE, clock=clock, on_refused=texts.append)
    for seq in range(10):
        one(srv, request(FtpOpcode.OPEN_FILE_RO, seq=2 * seq, data=b"../secret"))
    assert texts == ["FTP from 255:190 refused: path '../secret' leaves the served tree"]
    clock.t += 5.0
    one(srv, request(FtpOpcode.LIST_DIRECTORY, seq=99, data=b"a\\b"), OTHER)
    assert len(texts) == 2 and "250:1" in texts[1] and "backslash" in texts[1]
    assert srv.stats.refused_paths == 11


@pytest.mark.parametrize("path", [b"log\x00s/big.bin", b"logs\\big.bin", b"logs/\x07",
                                  "logs/bïg".encode()])
def test_a_malformed_path_is_refused_with_einval(path: bytes) -> None:
    reply = one(server(), request(FtpOpcode.OPEN_FILE_RO, data=path))
    assert (nak_code(reply), reply.data[1]) == (FtpError.FAIL_ERRNO, errno.EINVAL)


def test_missing_file_directory_and_wrong_kinds_have_their_own_errors() -> None:
    srv = server()
    assert nak_code(one(srv, request(FtpOpcode.OPEN_FILE_RO, data=b"nope"))) == \
        FtpError.FILE_NOT_FOUND
    assert nak_code(one(srv, request(FtpOpcode.LIST_DIRECTORY, seq=9, data=b"nope"))) == \
        FtpError.FILE_NOT_FOUND
    reply = one(srv, request(FtpOpcode.OPEN_FILE_RO, seq=11, data=b"logs"))
    assert (nak_code(reply), reply.data[1]) == (FtpError.FAIL_ERRNO, errno.EISDIR)
    reply = one(srv, request(FtpOpcode.LIST_DIRECTORY, seq=13, data=b"logs/big.bin"))
    assert (nak_code(reply), reply.data[1]) == (FtpError.FAIL_ERRNO, errno.ENOTDIR)


@pytest.mark.parametrize("op", [FtpOpcode.CREATE_FILE, FtpOpcode.WRITE_FILE,
                                FtpOpcode.REMOVE_FILE, FtpOpcode.CREATE_DIRECTORY,
                                FtpOpcode.REMOVE_DIRECTORY, FtpOpcode.OPEN_FILE_WO,
                                FtpOpcode.TRUNCATE_FILE, FtpOpcode.RENAME])
def test_every_writing_request_is_refused_as_write_protected(op: FtpOpcode) -> None:
    reply = one(server(), request(op, data=b"logs/big.bin"))
    assert (nak_code(reply), reply.req_opcode) == (FtpError.FILE_PROTECTED, op)


@pytest.mark.parametrize("op", [FtpOpcode.LIST_DIRECTORY_WITH_TIME, 17, 99, 127, 200])
def test_unknown_opcodes_get_unknown_command(op: int) -> None:
    assert nak_code(one(server(), request(op))) == FtpError.UNKNOWN_COMMAND  # type: ignore[arg-type]


def test_a_read_longer_than_a_packet_is_refused_as_invalid_size() -> None:
    srv = server()
    sid, _ = open_file(srv, b"logs/big.bin")
    reply = one(srv, request(FtpOpcode.READ_FILE, seq=9, session=sid, size=MAX_DATA + 1))
    assert nak_code(reply) == FtpError.INVALID_DATA_SIZE
    reply = one(srv, request(FtpOpcode.READ_FILE, seq=11, session=sid, size=MAX_DATA))
    assert len(reply.data) == MAX_DATA


def test_a_size_the_payload_does_not_hold_is_refused_as_invalid_size() -> None:
    short = encode_ftp(FtpPacket(7, 0, FtpOpcode.OPEN_FILE_RO, data=b"logs/big.bin", size=40))
    assert nak_code(one(server(), short)) == FtpError.INVALID_DATA_SIZE


def test_sessions_run_out_then_come_back_when_one_is_terminated() -> None:
    srv = server(max_sessions=2)
    open_file(srv, b"logs/big.bin", session=0)
    open_file(srv, b"logs/big.bin", OTHER, session=0)
    reply = one(srv, request(FtpOpcode.OPEN_FILE_RO, seq=30, session=1, data=b"logs/big.bin"))
    assert nak_code(reply) == FtpError.NO_SESSIONS_AVAILABLE
    one(srv, request(FtpOpcode.TERMINATE_SESSION, seq=31, session=0))
    open_file(srv, b"logs/big.bin", session=1, seq=32)


def test_the_client_picks_the_session_id_and_every_reply_carries_it() -> None:
    srv = server()
    assert open_file(srv, b"logs/big.bin", session=50)[0] == 50  # MAVProxy's way
    assert open_file(srv, b"@COMP/general.json", session=51, seq=9)[0] == 51
    reply = one(srv, request(FtpOpcode.READ_FILE, seq=11, session=51))
    assert (reply.session, reply.data) == (51, b'{"version":1}')
    burst = [decode_ftp(r) for r in srv.handle(
        request(FtpOpcode.BURST_READ_FILE, seq=13, session=50), GCS)]
    assert {r.session for r in burst} == {50}
    assert nak_code(one(srv, request(FtpOpcode.READ_FILE, seq=15, session=52))) == \
        FtpError.INVALID_SESSION


def test_opening_an_open_session_fails_until_it_has_been_idle_a_while() -> None:
    clock = Clock()
    srv = server(clock)
    open_file(srv, b"logs/big.bin", session=3)
    reply = one(srv, request(FtpOpcode.OPEN_FILE_RO, seq=20, session=3, data=b"@COMP/general.json"))
    assert nak_code(reply) == FtpError.FAIL
    clock.t += srv.reopen_idle_s
    assert open_file(srv, b"@COMP/general.json", session=3, seq=22)[1] == len(b'{"version":1}')
    assert srv.open_sessions == 1


def test_a_session_is_its_openers_alone() -> None:
    srv = server()
    sid, _ = open_file(srv, b"logs/big.bin")
    assert nak_code(one(srv, request(FtpOpcode.READ_FILE, seq=9, session=sid), OTHER)) == \
        FtpError.INVALID_SESSION
    open_file(srv, b"@COMP/general.json", OTHER, session=sid, seq=10)  # OTHER's own session 0
    one(srv, request(FtpOpcode.RESET_SESSIONS, seq=11), OTHER)  # resets only OTHER's sessions
    reply = one(srv, request(FtpOpcode.READ_FILE, seq=13, session=sid))
    assert reply.opcode == FtpOpcode.ACK and reply.data == BIG[:MAX_DATA]
    one(srv, request(FtpOpcode.RESET_SESSIONS, seq=15))
    assert srv.open_sessions == 0


def test_an_idle_session_goes_stale_and_is_refused_then_its_slot_is_free() -> None:
    clock = Clock()
    srv = server(clock, max_sessions=1)
    sid, _ = open_file(srv, b"logs/big.bin")
    clock.t += 5.0
    assert one(srv, request(FtpOpcode.READ_FILE, seq=9, session=sid)).opcode == FtpOpcode.ACK
    clock.t += srv.session_timeout_s + 0.1
    assert nak_code(one(srv, request(FtpOpcode.READ_FILE, seq=11, session=sid))) == \
        FtpError.INVALID_SESSION
    assert srv.stats.stale_sessions == 1
    open_file(srv, b"logs/big.bin", OTHER)


def test_a_repeated_request_gets_the_same_reply_and_opens_no_second_session() -> None:
    srv = server()
    req = request(FtpOpcode.OPEN_FILE_RO, seq=50, data=b"logs/big.bin")
    first = srv.handle(req, GCS)
    assert srv.handle(req, GCS) == first
    assert srv.open_sessions == 1 and srv.stats.repeats == 1


def test_reset_sessions_always_runs_even_when_repeated() -> None:
    srv = server()
    reset = request(FtpOpcode.RESET_SESSIONS, seq=0)
    srv.handle(reset, GCS)
    open_file(srv, b"logs/big.bin")
    srv.handle(reset, GCS)
    assert srv.open_sessions == 0


def test_replies_and_payloads_too_short_for_a_header_get_no_answer() -> None:
    srv = server()
    assert srv.handle(b"\x01\x02\x03", GCS) == []
    assert srv.handle(request(FtpOpcode.ACK), GCS) == []
    assert srv.handle(request(FtpOpcode.NAK), GCS) == []


def test_a_file_whose_content_fails_is_answered_with_fail() -> None:
    def broken(_q: object) -> bytes:
        raise OSError("disk gone")
    srv = FtpServer(VirtualTree({"x": VirtualFile(broken)}), clock=Clock())
    assert nak_code(one(srv, request(FtpOpcode.OPEN_FILE_RO, data=b"x"))) == FtpError.FAIL


# --- fuzz -------------------------------------------------------------------------------------
opcodes = st.sampled_from([int(o) for o in FtpOpcode] + [17, 55, 254, 255])
paths = st.one_of(
    st.sampled_from([b"/", b"@PARAM/param.pck", b"@PARAM/param.pck?withdefaults=1",
                     b"logs/big.bin", b"../x", b"logs/../../y", b"@COMP"]),
    st.binary(max_size=MAX_DATA),
)
requests = st.one_of(
    st.builds(lambda op, seq, ses, path, off, size: encode_ftp(
        FtpPacket(seq, ses, op, offset=off, data=path, size=size)),
        opcodes, st.integers(0, 0xFFFF), st.integers(0, 3), paths,
        st.integers(0, 0xFFFFFFFF), st.one_of(st.none(), st.integers(0, 255))),
    st.binary(max_size=PAYLOAD_LEN),
)


@settings(max_examples=400, deadline=None, derandomize=True)
@given(st.lists(st.tuples(requests, st.sampled_from([GCS, OTHER]),
                          st.floats(0, 4, allow_nan=False)), max_size=40))
def test_any_request_sequence_gets_well_formed_replies_and_bounded_state(
        steps: list[tuple[bytes, tuple[int, int], float]]) -> None:
    clock = Clock()
    srv = server(clock)
    for payload, client, dt in steps:
        clock.t += dt
        replies = srv.handle(payload, client)
        assert len(replies) <= srv.burst_max_packets + 1
        for raw in replies:
            assert HEADER_LEN <= len(raw) <= PAYLOAD_LEN
            reply = decode_ftp(raw)
            assert reply.opcode in (FtpOpcode.ACK, FtpOpcode.NAK)
            assert len(reply.data) == reply.data_size
            if reply.opcode == FtpOpcode.NAK:
                assert reply.data_size in (1, 2) and reply.data[0] in set(FtpError)
        assert srv.open_sessions <= srv.max_sessions


def test_the_payload_tree_serves_param_pck_variants_and_refuses_others() -> None:
    from mavlink_bridge.component_metadata import build_metadata
    from mavlink_bridge.ftp_files import payload_tree
    from mavlink_bridge.params import ParamStore

    store = ParamStore(PARAM_TABLE)
    tree = payload_tree(store, build_metadata(store.table, 191))
    _, part = tree.read(b"@PARAM/param.pck?start=2&count=3&withdefaults=1")
    assert struct.unpack_from("<HHH", part) == (0x671C, 3, 16)
    for bad in (b"@PARAM/param.pck?start=-1", b"@PARAM/param.pck?count=x",
                b"@PARAM/param.pck?withdefaults=2", b"@PARAM/param.pck?mode=all"):
        with pytest.raises(FtpFileError) as err:
            tree.read(bad)
        assert err.value.code is FtpError.FILE_NOT_FOUND
