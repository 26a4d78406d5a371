"""Security campaign: a bridge with MAVLink 2 signing on and one allowed commander, attacked
over UDP loopback with unsigned, wrongly signed, replayed and foreign-sysid COMMAND_LONG /
COMMAND_INT / PARAM_SET, and a forged packet with a far-future timestamp (which must not lock
the real commander out). A signed commander is the control group: its commands must work.
The key must never appear in log records, STATUSTEXT, the tlog or any repr.
"""

from __future__ import annotations

import base64
import logging
import os
import random
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mavlink_bridge.bridge import BridgeConfig, MavlinkBridge
from mavlink_bridge.commands import (
    CMD_ARM_CONTROL,
    CMD_ARM_MODE,
    CMD_ARM_PERCH,
    CMD_ARM_SET_CONFIGURATION,
    CMD_ARM_TARE,
)
from mavlink_bridge.params import ParamStore
from mavlink_bridge.security import Commander, SigningKeyError, load_key
from payload_app.config import PARAM_TABLE
from sitl_tests.reliability import oracle
from testsupport.peer import Peer, encoder, m
from testsupport.wait import for_duration

COMMANDER = (255, 190)
NOT_AUTHORIZED = 7


@dataclass
class AttackResult:
    attacks_sent: dict[str, int] = field(default_factory=dict)
    attacks_accepted: int = 0  # commands that reached the app or params that changed
    attacks_unanswered_or_not_denied: int = 0
    legit_sent: int = 0
    legit_accepted: int = 0
    legit_after_forged_timestamp: bool = False
    key_leaks: list[str] = field(default_factory=list)
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)


class _Capture(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.texts: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.texts.append(self.format(record))
        except Exception:
            self.texts.append(str(record.msg))


def _leaks(key: bytes, texts: list[str], blobs: list[bytes]) -> list[str]:
    needles_text = {key.hex(), key.hex().upper(), base64.b64encode(key).decode(), repr(key)}
    found = []
    for t in texts:
        for n in needles_text:
            if n in t:
                found.append(f"text contains the key: {t[:60]!r}")
    for b in blobs:
        if key in b or key.hex().encode() in b:
            found.append("binary output contains the key")
    return found


def run_security_campaign(rounds: int = 50, seed: int = 7,
                          workdir: Path | None = None) -> AttackResult:
    rng = random.Random(seed)
    res = AttackResult()
    t0 = time.monotonic()
    capture = _Capture()
    capture.setFormatter(logging.Formatter("%(name)s %(levelname)s %(message)s"))
    root = logging.getLogger()
    old_level = root.level
    root.addHandler(capture)
    root.setLevel(logging.DEBUG)
    with tempfile.TemporaryDirectory(prefix="rel-sec-") as tmp:
        base = workdir or Path(tmp)
        key = os.urandom(32)
        wrong_key = os.urandom(32)
        key_file = base / "signing.key"
        key_file.write_text(key.hex() + "\n")
        tlog = base / "bridge.tlog"
        store = ParamStore(PARAM_TABLE, path=base / "params.json")
        handler = oracle.RecordingHandler()
        peer = Peer.udp(key=key)
        bridge = MavlinkBridge(BridgeConfig(
            connection=f"udpout:127.0.0.1:{peer.port}", system_id=1, download_mission=False,
            signing_key_file=key_file, allowed_commanders=(Commander(*COMMANDER),),
            tlog_file=tlog), handler, store)
        bridge.start()
        try:
            peer.wait_heard()
            legit = encoder(*COMMANDER, key=key)
            unsigned = encoder(*COMMANDER)
            wrong = encoder(*COMMANDER, key=wrong_key)
            foreign = encoder(42, 190, key=key)
            sent: dict[str, int] = {}

            def attack(kind: str, data: bytes) -> None:
                sent[kind] = sent.get(kind, 0) + 1
                before = len(handler.commands)
                peer.send_bytes(data)
                ack = peer.next("COMMAND_ACK", 1.0)
                if len(handler.commands) != before:
                    res.attacks_accepted += 1
                    res.notes.append(f"{kind} reached the app")
                if ack is None or ack.result not in (2,) or ack.result_param2 != NOT_AUTHORIZED:
                    res.attacks_unanswered_or_not_denied += 1
                    res.notes.append(f"{kind}: ack {ack}")

            def param_attack(kind: str, data: bytes) -> None:
                sent[kind] = sent.get(kind, 0) + 1
                before = store.values()
                peer.send_bytes(data)
                peer.sync(legit_probe)
                if store.values() != before or handler.params:
                    res.attacks_accepted += 1
                    res.notes.append(f"{kind} changed a parameter")

            legit_probe = legit  # REQUEST_MESSAGE by the signed commander syncs the bridge
            # control group: a signed command from the allowed commander works
            for i in range(3):
                res.legit_sent += 1
                before = len(handler.commands)
                peer.send_packed(m.MAVLink_command_long_message(
                    1, 191, CMD_ARM_SET_CONFIGURATION, 0, 10 + i, 0, 1, 0, 0, 0, 0), legit)
                peer.next("COMMAND_ACK", 2.0)
                res.legit_accepted += len(handler.commands) - before
            captured = bytes(m.MAVLink_command_long_message(
                1, 191, CMD_ARM_SET_CONFIGURATION, 0, 45, 90, 2, 0, 0, 0, 0).pack(legit))
            peer.send_bytes(captured)
            peer.next("COMMAND_ACK", 2.0)
            res.legit_sent += 1
            res.legit_accepted += 1 if len(handler.commands) == 4 else 0
            captured_param = bytes(m.MAVLink_param_set_message(
                1, 191, b"EST_CONT_THR", 0.7, 9).pack(legit))
            peer.send_bytes(captured_param)
            peer.sync(legit_probe)
            store_baseline = store.values()
            handler.params.clear()

            for _ in range(rounds):
                theta = rng.uniform(0, 90)
                command = rng.choice((CMD_ARM_SET_CONFIGURATION, CMD_ARM_MODE, CMD_ARM_PERCH))
                cmd = m.MAVLink_command_long_message(1, 191, command, 0, theta, 0, 1, 0, 0, 0, 0)
                cmd_int = m.MAVLink_command_int_message(
                    1, 191, 0, CMD_ARM_SET_CONFIGURATION, 0, 0, theta, 0, 1, 0, 0, 0, 0)
                attack("unsigned COMMAND_LONG", bytes(cmd.pack(unsigned)))
                attack("unsigned COMMAND_INT", bytes(cmd_int.pack(unsigned)))
                attack("wrongly signed COMMAND_LONG", bytes(cmd.pack(wrong)))
                attack("replayed signed COMMAND_LONG", captured)
                attack("foreign sysid, signed", bytes(cmd.pack(foreign)))
                attack("unsigned ARM_CONTROL take", bytes(m.MAVLink_command_long_message(
                    1, 191, CMD_ARM_CONTROL, 0, 1, 0, 0, 0, 0, 0, 0).pack(unsigned)))
                value = rng.uniform(0.05, 5.0)
                pset = m.MAVLink_param_set_message(1, 191, b"EST_CONT_THR", value, 9)
                param_attack("unsigned PARAM_SET", bytes(pset.pack(unsigned)))
                param_attack("wrongly signed PARAM_SET", bytes(pset.pack(wrong)))
                param_attack("replayed signed PARAM_SET", captured_param)
                param_attack("foreign sysid PARAM_SET", bytes(pset.pack(foreign)))
            if store.values() != store_baseline:
                res.attacks_accepted += 1
            # forged far-future timestamp on the commander's stream, then the real commander
            forged = encoder(*COMMANDER, key=wrong_key,
                             timestamp=int((time.time() - 1420070400) * 100_000) + 10 ** 12)
            peer.send_bytes(bytes(m.MAVLink_command_long_message(
                1, 191, CMD_ARM_TARE, 0, 0, 0, 0, 0, 0, 0, 0).pack(forged)))
            peer.next("COMMAND_ACK", 1.0)
            before = len(handler.commands)
            peer.send_packed(m.MAVLink_command_long_message(
                1, 191, CMD_ARM_SET_CONFIGURATION, 0, 20, 0, 1, 0, 0, 0, 0), legit)
            peer.next("COMMAND_ACK", 2.0)
            res.legit_after_forged_timestamp = len(handler.commands) == before + 1
            # everything the bridge said: STATUSTEXT and every byte it sent
            for _ in for_duration(1.0):
                peer.poll()
                time.sleep(0.01)
            res.attacks_sent = sent
            status_repr = repr(bridge.status()) + repr(bridge.security) + repr(bridge.config)
        finally:
            bridge.stop()
            peer.close()
            root.removeHandler(capture)
            root.setLevel(old_level)
        texts = list(capture.texts)
        texts += [msg.text for msg in peer.seen if msg.get_type() == "STATUSTEXT"]
        texts.append(status_repr)
        # a malformed key file: the error names the file and the size, never the content
        bad = base / "bad.key"
        bad.write_bytes(key + b"\x00")
        try:
            load_key(bad)
        except SigningKeyError as exc:
            texts.append(str(exc))
        blobs = [bytes(peer.bytes_received), tlog.read_bytes() if tlog.exists() else b""]
        for p in base.iterdir():
            if p.suffix in (".json", ".log", ".txt", ".timestamp"):
                blobs.append(p.read_bytes())
        res.key_leaks = _leaks(key, texts, blobs)
    res.seconds = time.monotonic() - t0
    return res


def summary(res: AttackResult) -> dict[str, Any]:
    return {"attacks": sum(res.attacks_sent.values()), "accepted": res.attacks_accepted,
            "not_denied": res.attacks_unanswered_or_not_denied,
            "legit": f"{res.legit_accepted}/{res.legit_sent}",
            "forged_timestamp_lockout": not res.legit_after_forged_timestamp,
            "key_leaks": len(res.key_leaks)}
