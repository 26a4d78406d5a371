"""MAVLink fuzzing of the real bridge over UDP loopback.

Inputs: random datagrams, mutated valid frames, and valid frames with hostile fields (NaN, inf,
huge and edge parameters, wrong targets, unknown commands, oversize STATUSTEXT payloads, param
ids without NUL or with non-ASCII bytes, hostile PARAM_SET types and values, hostile mission
messages from the autopilot's ids, FTP requests with any opcode, session, offset, size and path:
traversal, NULs, non-ASCII, writes). A :class:`~sitl_tests.reliability.oracle.RecordingHandler`
stands in for the app: every call it gets is an arm motion. A reference parser (a second
:class:`mavlink_bridge.link.MavLink` fed the same bytes) tells which commands were on the wire;
:mod:`sitl_tests.reliability.oracle` says which of them the specification allows to move the arm.
"""

from __future__ import annotations

import logging
import math
import random
import struct
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mavlink_bridge.bridge import BridgeConfig, MavlinkBridge
from mavlink_bridge.commands import (
    CMD_ARM_MODE,
    CMD_ARM_PERCH,
    CMD_ARM_SET_CONFIGURATION,
    CMD_ARM_SET_TIP_POSITION,
    MAV_CMD_DO_GRIPPER,
    MAV_CMD_SET_MESSAGE_INTERVAL,
)
from mavlink_bridge.ftp_codec import PAYLOAD_LEN, FtpDecodeError, FtpOpcode, decode_ftp
from mavlink_bridge.link import MavLink
from mavlink_bridge.params import ParamStore
from payload_app.config import PARAM_TABLE
from sitl_tests.reliability import oracle
from sitl_tests.reliability.mutate import hostile_float, mutate, random_bytes
from testsupport.peer import FLUSH, Peer, encoder, m

PROBE_IDS = (254, 77)
GCS_IDS = (255, 190)
AUTOPILOT_IDS = (1, 1)
#: Parameters the fuzzer sets. ARM_THETA_MAX and CMD_MOVE_T_MAX are left out on purpose: they
#: move the command limits the oracle checks against (they are fuzzed by PARAM_REQUEST_READ).
PARAM_NAMES = ("EST_KIND", "EST_CONT_THR", "PERCH_TIMEOUT", "TEL_FORCE_HZ", "LINK_TIMEOUT",
               "ATT_RATE_HZ", "PERCH_APPR_DL", "PERCH_APPR_TH")
READ_NAMES = (*PARAM_NAMES, "ARM_THETA_MAX", "CMD_MOVE_T_MAX")
COMMAND_IDS = (oracle.ARM_SET_CONFIGURATION, oracle.ARM_SET_TIP_POSITION, oracle.ARM_PERCH,
               oracle.ARM_TARE, oracle.ARM_MODE, oracle.ARM_CONTROL, oracle.DO_GRIPPER,
               oracle.SET_MESSAGE_INTERVAL, oracle.REQUEST_MESSAGE)


def raw_frame(msg_id: int, payload: bytes, crc_extra: int, sender: tuple[int, int] = GCS_IDS,
              seq: int = 0) -> bytes:
    """A MAVLink 2 frame with a correct CRC around any payload (e.g. an oversize one)."""
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload) & 0xFF, 0, 0, seq & 0xFF, sender[0],
                         sender[1], msg_id & 0xFFFF, (msg_id >> 16) & 0xFF)
    crc = m.x25crc(header[1:] + payload)
    crc.accumulate(bytes([crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


def _target(rng: random.Random) -> tuple[int, int]:
    r = rng.random()
    if r < 0.7:
        return (1, 191)
    if r < 0.8:
        return (0, rng.choice((0, 191)))
    if r < 0.9:
        return (1, 0)
    return (rng.randrange(256), rng.randrange(256))


def _command(rng: random.Random, mav: Any) -> bytes:
    tgt = _target(rng)
    cmd = rng.choice(COMMAND_IDS) if rng.random() < 0.85 else rng.randrange(65536)
    p = [hostile_float(rng) for _ in range(7)]
    if rng.random() < 0.3 and cmd == oracle.ARM_SET_CONFIGURATION:  # mostly valid ones too
        p[:3] = [rng.uniform(0, 90), rng.uniform(-360, 360), rng.uniform(0.1, 5)]
    if rng.random() < 0.8:
        msg = m.MAVLink_command_long_message(tgt[0], tgt[1], cmd, rng.randrange(256), *p)
    else:
        xi = rng.randrange(-(2 ** 31), 2 ** 31)
        yi = rng.randrange(-(2 ** 31), 2 ** 31)
        msg = m.MAVLink_command_int_message(tgt[0], tgt[1], rng.randrange(256), cmd,
                                            rng.randrange(256), rng.randrange(256),
                                            p[0], p[1], p[2], p[3], xi, yi, p[6])
    return bytes(msg.pack(mav))


def _param_set(rng: random.Random, mav: Any) -> bytes:
    tgt = _target(rng)
    r = rng.random()
    if r < 0.5:
        name = rng.choice(PARAM_NAMES).encode()
    elif r < 0.7:
        name = rng.randbytes(16)  # no NUL, non-ASCII
    elif r < 0.85:
        name = (rng.choice(PARAM_NAMES) + "XXXXXXXXXXXXXXXX")[:16].encode()  # 16 chars, no NUL
    else:
        name = bytes(16)
    ptype = rng.choice((6, 9, 9, rng.randrange(256)))
    value = hostile_float(rng)
    payload = struct.pack("<fBB16sB", value, tgt[0], tgt[1], name, ptype)
    return raw_frame(23, payload, 168, (mav.srcSystem, mav.srcComponent), rng.randrange(256))


def _statustext(rng: random.Random, mav: Any) -> bytes:
    size = rng.choice((54, 100, 255))
    payload = bytes([rng.randrange(256)]) + rng.randbytes(size - 1)
    return raw_frame(253, payload, 83, (mav.srcSystem, mav.srcComponent), rng.randrange(256))


def _param_request(rng: random.Random, mav: Any) -> bytes:
    tgt = _target(rng)
    if rng.random() < 0.5:
        return bytes(m.MAVLink_param_request_list_message(*tgt).pack(mav))
    name = rng.choice((rng.randbytes(16), rng.choice(READ_NAMES).encode(), b""))
    return bytes(m.MAVLink_param_request_read_message(
        tgt[0], tgt[1], name, rng.choice((-1, 0, 15, 16, 32767, -32768))).pack(mav))


FTP_PATHS = (b"@PARAM/param.pck", b"@PARAM/param.pck?withdefaults=1", b"@COMP/general.json",
             b"/", b"@COMP", b"../../etc/passwd", b"@PARAM/../..", b"a\x00b", b"\xff\xfe",
             b"@PARAM/param.pck?withdefaults=2")


def _ftp(rng: random.Random, mav: Any) -> bytes:
    tgt = _target(rng)
    path = rng.choice((*FTP_PATHS, rng.randbytes(rng.randrange(240))))
    size = rng.choice((len(path), 0, 239, 240, 255, rng.randrange(256)))
    header = struct.pack("<HBBBBBxI", rng.randrange(65536), rng.choice((0, 1, 2, 255)),
                         rng.choice((*range(17), 128, 129, rng.randrange(256))), size,
                         rng.randrange(256), rng.randrange(2),
                         rng.choice((0, 239, 2 ** 31, 2 ** 32 - 1, rng.randrange(2 ** 32))))
    payload = (header + path)[:PAYLOAD_LEN].ljust(PAYLOAD_LEN, b"\x00")
    return bytes(m.MAVLink_file_transfer_protocol_message(
        rng.choice((0, 0, 1)), tgt[0], tgt[1], list(payload)).pack(mav))


def _mission(rng: random.Random, ap: Any) -> bytes:
    r = rng.random()
    if r < 0.3:
        msg = m.MAVLink_mission_count_message(1, 191, rng.choice((0, 1, 65535,
                                                                 rng.randrange(65536))))
    elif r < 0.7:
        msg = m.MAVLink_mission_item_int_message(
            1, 191, rng.randrange(65536), rng.randrange(256), rng.randrange(65536),
            rng.randrange(256), rng.randrange(256), *(hostile_float(rng) for _ in range(4)),
            rng.randrange(-(2 ** 31), 2 ** 31), rng.randrange(-(2 ** 31), 2 ** 31),
            hostile_float(rng))
    else:
        msg = m.MAVLink_mission_current_message(rng.randrange(65536))
    return bytes(msg.pack(ap))


def _heartbeat(rng: random.Random, mav: Any) -> bytes:
    return bytes(m.MAVLink_heartbeat_message(rng.randrange(256), rng.randrange(256),
                                             rng.randrange(256), rng.randrange(2 ** 32),
                                             rng.randrange(256), 3).pack(mav))


def valid_corpus(mav: Any, ap: Any) -> list[bytes]:
    """Well-formed frames to mutate."""
    long_cmd, int_cmd = m.MAVLink_command_long_message, m.MAVLink_command_int_message
    msgs = [
        (mav, long_cmd(1, 191, CMD_ARM_SET_CONFIGURATION, 0, 30, 45, 1, 0, 0, 0, 0)),
        (mav, long_cmd(1, 191, CMD_ARM_SET_TIP_POSITION, 0, 10, 20, 150, 1, 0, 0, 0)),
        (mav, long_cmd(1, 191, CMD_ARM_PERCH, 0, 1, 0.5, 30, 0, 0, 0, 0)),
        (mav, long_cmd(1, 191, CMD_ARM_MODE, 0, 2, 0, 0, 0, 0, 0, 0)),
        (mav, long_cmd(1, 191, MAV_CMD_DO_GRIPPER, 0, 0, 1, 0, 0, 0, 0, 0)),
        (mav, long_cmd(1, 191, MAV_CMD_SET_MESSAGE_INTERVAL, 0, m.MAVLINK_MSG_ID_DEBUG_VECT,
                       100000, 0, 0, 0, 0, 0)),
        (mav, int_cmd(1, 191, 0, CMD_ARM_SET_CONFIGURATION, 0, 0, 20, 10, 2, 0, 0, 0, 0)),
        (mav, m.MAVLink_param_set_message(1, 191, b"EST_CONT_THR", 0.5, 9)),
        (mav, m.MAVLink_param_request_list_message(1, 191)),
        (mav, m.MAVLink_param_request_read_message(1, 191, b"LINK_TIMEOUT", -1)),
        (mav, m.MAVLink_file_transfer_protocol_message(0, 1, 191, list(
            struct.pack("<HBBBBBxI", 1, 0, FtpOpcode.OPEN_FILE_RO, 16, 0, 0, 0)
            + b"@PARAM/param.pck".ljust(PAYLOAD_LEN - 12, b"\x00")))),
        (mav, m.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)),
        (mav, m.MAVLink_statustext_message(6, b"hello", 0, 0)),
        (ap, m.MAVLink_heartbeat_message(2, 3, 81, 4, 4, 3)),
        (ap, m.MAVLink_attitude_quaternion_message(1000, 1, 0, 0, 0, 0.1, 0.2, 0.3, [0] * 4)),
        (ap, m.MAVLink_mission_current_message(3)),
        (ap, m.MAVLink_mission_count_message(1, 191, 3)),
    ]
    return [bytes(msg.pack(enc)) for enc, msg in msgs]


@dataclass
class MavlinkFuzzResult:
    datagrams: int = 0
    frames_on_wire: int = 0
    commands_addressed: int = 0
    crashes: int = 0
    unintended_motions: int = 0
    malformed_not_denied: int = 0
    acks_missing: int = 0
    params_out_of_range: int = 0
    ftp_replies: int = 0
    ftp_bad_replies: int = 0  # not an ACK/NAK, or not addressed to a sender of requests
    bridge_alive: bool = True
    motions_executed: int = 0  # valid motion commands the app got (the control group)
    seconds: float = 0.0
    by_kind: Counter[str] = field(default_factory=Counter)
    notes: list[str] = field(default_factory=list)


def run_mavlink_fuzz(n_inputs: int, seed: int = 1, batch: int = 40,
                     workdir: Path | None = None) -> MavlinkFuzzResult:
    """Send ``n_inputs`` fuzz datagrams to a real bridge; check the invariants."""
    rng = random.Random(seed)
    res = MavlinkFuzzResult()
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="rel-fuzz-") as tmp:
        base = workdir or Path(tmp)
        store = ParamStore(PARAM_TABLE, path=base / "params.json")
        handler = oracle.RecordingHandler()
        peer = Peer.udp()
        bridge = MavlinkBridge(BridgeConfig(connection=f"udpout:127.0.0.1:{peer.port}",
                                            system_id=1, download_mission=True), handler, store)
        reference = MavLink("udpin:127.0.0.1:9")  # never opened: a parser fed by hand
        tally = oracle.CommandTally()
        ftp_senders: set[tuple[int, int]] = set()  # who sent FTP requests (the wire's truth)
        errors: list[str] = []

        class _Count(logging.Handler):
            def emit(self, record: logging.LogRecord) -> None:
                if record.exc_info:
                    errors.append(record.getMessage())

        counter = _Count()
        log = logging.getLogger("mavlink_bridge")
        log.addHandler(counter)
        bridge.start()
        try:
            peer.wait_heard()
            gcs = encoder(*GCS_IDS)
            other = encoder(rng.randrange(1, 250), rng.randrange(256))
            ap = encoder(*AUTOPILOT_IDS)
            probe = encoder(*PROBE_IDS)
            corpus = valid_corpus(gcs, ap)
            gens = ("random", "mutated", "command", "command", "command", "param_set",
                    "param_request", "statustext", "mission", "heartbeat", "ftp")
            sent = 0
            while sent < n_inputs:
                k = min(batch, n_inputs - sent)
                for _ in range(k):
                    kind = rng.choice(gens)
                    sender = gcs if rng.random() < 0.9 else other
                    if kind == "random":
                        data = random_bytes(rng)
                    elif kind == "mutated":
                        data = mutate(rng, rng.choice(corpus), corpus)
                    elif kind == "command":
                        data = _command(rng, sender)
                    elif kind == "param_set":
                        data = _param_set(rng, sender)
                    elif kind == "param_request":
                        data = _param_request(rng, sender)
                    elif kind == "statustext":
                        data = _statustext(rng, sender)
                    elif kind == "mission":
                        data = _mission(rng, ap)
                    elif kind == "ftp":
                        data = _ftp(rng, sender)
                    else:
                        data = _heartbeat(rng, sender)
                    res.by_kind[kind] += 1
                    peer.send_bytes(data)
                    for msg in reference.feed(data):
                        res.frames_on_wire += 1
                        tally.add(msg)
                        if msg.get_type() == "FILE_TRANSFER_PROTOCOL":
                            ftp_senders.add((msg.get_srcSystem(), msg.get_srcComponent()))
                sent += k
                reference.feed(FLUSH)
                if not peer.sync(probe):
                    res.bridge_alive = False
                    res.notes.append(f"no answer to the sync probe after {sent} inputs")
                    break
                tally.add(m.MAVLink_command_long_message(1, 191, 512, 0, 0, 0, 0, 0, 0, 0, 0))
                peer.poll()
            time.sleep(0.05)
            peer.poll()
            res.datagrams = sent
        finally:
            bridge.stop()
            log.removeHandler(counter)
            peer.close()
        res.crashes = len(errors) + (0 if res.bridge_alive else 1)
        res.notes.extend(errors[:5])
        calls = handler.calls_by_command()
        res.unintended_motions = sum(max(0, calls[c] - tally.valid[c]) for c in calls)
        res.unintended_motions += handler.out_of_spec()
        res.notes.extend(f"out of spec: {r!r}" for _c, r, _s in handler.commands
                         if not oracle.request_in_spec(r))
        res.motions_executed = sum(calls.values())
        acks: Counter[int] = Counter()
        non_accepted: Counter[int] = Counter()
        for msg in peer.seen:
            if msg.get_type() == "FILE_TRANSFER_PROTOCOL":
                res.ftp_replies += 1
                try:
                    ok = decode_ftp(bytes(msg.payload)).opcode in (FtpOpcode.ACK, FtpOpcode.NAK)
                except FtpDecodeError:
                    ok = False
                if not ok or (msg.target_system, msg.target_component) not in ftp_senders:
                    res.ftp_bad_replies += 1
            if msg.get_type() == "COMMAND_ACK":
                acks[msg.command] += 1
                if msg.result not in (0, 5):
                    non_accepted[msg.command] += 1
        res.commands_addressed = sum(tally.addressed.values())
        res.acks_missing = sum(max(0, n - acks[c]) for c, n in tally.addressed.items())
        res.malformed_not_denied = sum(max(0, n - non_accepted[c])
                                       for c, n in tally.malformed.items())
        for spec in store.table:
            value = store.get(spec.name)
            if not math.isfinite(value) or not spec.minimum <= value <= spec.maximum:
                res.params_out_of_range += 1
    res.seconds = time.monotonic() - t0
    return res
