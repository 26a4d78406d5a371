"""MAVLink 2 signing in the autopilot itself: the same SETUP_SIGNING script against the mocked
autopilot and against ArduCopter SITL, every outcome compared (the mock ignored SETUP_SIGNING
until this showed what ArduPilot does; ``payload_app/sim/autopilot_signing.py`` says it).

Three peers, as a GCS sees the autopilot: SERIAL0 (channel 0, the "secure" one), SERIAL1 (a
companion, (1, 191)) and SERIAL2 ((254, 190)). The script: no key; SETUP_SIGNING from SERIAL2
while there is none; which link accepts what unsigned, signed with the key, with a wrong key,
replayed; forwarding (unsigned from SERIAL0 to the companion; the companion's signature kept);
SETUP_SIGNING again, unsigned and signed, from SERIAL2, then from SERIAL0; a restart (the key
kept, the clock not back); the all-zero key; SETUP_SIGNING while armed (refused, said). The
mock half always runs; the SITL half needs ``ARDUPILOT_SITL_BIN`` (it skips with the reason
otherwise).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.security import now_signing_timestamp
from payload_app.sim.autopilot_signing import RESTART_STEP, SIGNING_REFUSED_ARMED
from payload_app.sim.mock_autopilot import MockAutopilot
from sitl_tests import ardupilot as ap
from testsupport.peer import Peer
from testsupport.wait import for_duration

KEY = os.urandom(32)
KEY2 = os.urandom(32)
COMPANION = (1, 191)
SERIAL2_IDS = (254, 190)
PEER_LINK_ID = 5  # the companion's own link id in its signatures
FORCE = 21196  # MAV_CMD_COMPONENT_ARM_DISARM p2: arm without the pre-arm checks


def _accept(_mav: Any, _msgid: int) -> bool:
    return True  # the peers take everything: each outcome is read off the messages


def _signature(m: Any) -> tuple[int, int] | None:
    """(link id, timestamp) of a signed packet, None for an unsigned one."""
    buf = bytes(m.get_msgbuf())
    if buf[0] != 0xFD or not buf[2] & 0x01:
        return None
    sig = buf[-13:]
    return sig[0], int.from_bytes(sig[1:7], "little")


def _is_ap(m: Any) -> bool:
    return (m.get_srcSystem(), m.get_srcComponent()) == ap.AUTOPILOT


class Autopilot:
    """The mocked autopilot or SITL, with its three peers; :meth:`restart` keeps its storage."""

    def __init__(self, name: str, work: Path) -> None:
        self.name = name
        self.work = work
        self.mock: MockAutopilot | None = None
        self.sitl: ap.Sitl | None = None
        self.peers: list[Peer] = []

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> None:
        if self.name == "mock":
            self.mock = MockAutopilot(companion="tcpin:127.0.0.1:0",
                                      gcs=("tcpin:127.0.0.1:0", "tcpin:127.0.0.1:0"),
                                      signing_storage=self.work / "signing-key.bin").start()
            ports = [self.mock.link_port("gcs"), self.mock.companion_port,
                     self.mock.link_port("gcs1")]
            g = Peer(mavutil.mavlink_connection(f"tcp:127.0.0.1:{ports[0]}",
                                               source_system=255, source_component=190,
                                               dialect="ardupilotmega"))
        else:
            if self.sitl is None:
                self.sitl = ap.start_sitl(ap.sitl_bin_or_skip(), self.work)
            g = ap.connect_gcs(self.sitl)
            ports = [self.sitl.gcs_port, self.sitl.companion_port, self.sitl.user_gcs_port]
        g.wait(lambda m: m.get_type() == "HEARTBEAT" and _is_ap(m), 60.0, "HEARTBEAT")
        if self.sitl is not None:
            ap.wait_companion_port(self.sitl)
        self.peers = [g] + [
            Peer(mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=ids[0],
                                           source_component=ids[1], dialect="ardupilotmega"))
            for port, ids in ((ports[1], COMPANION), (ports[2], SERIAL2_IDS))]
        self.pump(2.0)

    def close_peers(self) -> None:
        for p in self.peers:
            p.conn.close()
        self.peers = []

    def restart(self) -> None:
        self.close_peers()
        if self.mock is not None:
            self.mock.stop()
        if self.sitl is not None:
            self.sitl.restart()
        self.start()

    def stop(self) -> None:
        self.close_peers()
        if self.mock is not None:
            self.mock.stop()
        if self.sitl is not None:
            self.sitl.stop()

    # ---------------------------------------------------------------- observations
    def pump(self, duration_s: float) -> None:
        for _ in for_duration(duration_s):
            for p in self.peers:
                p.pump(0.02)

    def heartbeat_signatures(self) -> list[tuple[int, int] | None]:
        """The signature of the autopilot's next HEARTBEAT on each link."""
        marks = [p.mark() for p in self.peers]
        self.pump(2.5)
        out = []
        for p, mark in zip(self.peers, marks, strict=True):
            hbs = [m for m in p.seen[mark:] if m.get_type() == "HEARTBEAT" and _is_ap(m)]
            assert hbs, f"{self.name}: no HEARTBEAT of the autopilot"
            out.append(_signature(hbs[-1]))
        return out

    def answered(self, i: int) -> bool:
        """Does the autopilot answer a command from peer ``i`` (it ACKs every one it takes)?"""
        p = self.peers[i]
        mark = p.mark()
        p.conn.mav.command_long_send(*ap.AUTOPILOT, mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                     mav.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0)
        def acked() -> bool:
            return any(m.get_type() == "COMMAND_ACK" and _is_ap(m)
                       and m.command == mav.MAV_CMD_REQUEST_MESSAGE for m in p.seen[mark:])

        for _ in for_duration(1.5):  # a refusal is silence: only an ACK ends it sooner
            if acked():
                return True
            for q in self.peers:
                q.pump(0.02)
        return acked()

    def sign(self, i: int, key: bytes | None, link_id: int = PEER_LINK_ID) -> None:
        conn = self.peers[i].conn
        if key is None:
            conn.mav.signing.sign_outgoing = False
            return
        conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=_accept,
                           link_id=link_id)

    # ---------------------------------------------------------------- the script
    def run_script(self) -> list[tuple[str, object]]:
        out: list[tuple[str, object]] = []
        self.start()
        c1, c2 = self.peers[1], self.peers[2]
        out.append(("no key: heartbeats signed", [s is not None
                                                  for s in self.heartbeat_signatures()]))
        ts0 = now_signing_timestamp() - 1_000_000
        c2.conn.mav.setup_signing_send(*ap.AUTOPILOT, list(KEY), ts0)  # unsigned, SERIAL2
        sigs = self.heartbeat_signatures()
        out.append(("keyed from SERIAL2: link ids", [s and s[0] for s in sigs]))
        first = min(s[1] for s in sigs if s is not None)
        out.append(("clock a minute past the key's timestamp",
                    0 <= first - ts0 - RESTART_STEP < 100_000))  # < 1 s of packets since
        out.append(("unsigned answered on SERIAL0/1/2", [self.answered(i) for i in range(3)]))
        self.sign(1, KEY)
        self.sign(2, bytes(reversed(KEY)))
        out.append(("SERIAL1 right key, SERIAL2 wrong key", [self.answered(1),
                                                             self.answered(2)]))
        # a replay: the very packet again (same stream, same timestamp) is dropped
        msg = mav.MAVLink_command_long_message(*ap.AUTOPILOT, mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                               mav.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0)
        buf = msg.pack(c1.conn.mav)
        mark = c1.mark()
        c1.conn.write(buf)
        self.pump(1.0)
        c1.conn.write(buf)
        self.pump(1.5)
        out.append(("a replayed command's ACKs", sum(
            1 for m in c1.seen[mark:] if m.get_type() == "COMMAND_ACK" and _is_ap(m))))
        # forwarding: SERIAL0's unsigned command to the companion, the companion's signature
        g = self.peers[0]
        mark1, mark0 = c1.mark(), g.mark()
        g.conn.mav.command_long_send(*COMPANION, mav.MAV_CMD_USER_1, 0, 1, 0, 0, 0, 0, 0, 0)
        self.pump(2.5)
        got = [m for m in c1.seen[mark1:] if m.get_type() == "COMMAND_LONG"]
        out.append(("SERIAL0 -> companion, as it was signed", [_signature(m) for m in got]))
        theirs = [_signature(m) for m in g.seen[mark0:] if m.get_type() == "HEARTBEAT"
                  and (m.get_srcSystem(), m.get_srcComponent()) == COMPANION]
        out.append(("companion -> SERIAL0, its own link id",
                    bool(theirs) and all(s is not None and s[0] == PEER_LINK_ID
                                         for s in theirs)))
        self.sign(2, None)
        mark0 = g.mark()
        self.pump(2.5)
        out.append(("SERIAL2 unsigned, forwarded", any(
            m.get_srcSystem() == SERIAL2_IDS[0] for m in g.seen[mark0:])))
        # SETUP_SIGNING from SERIAL2 again: unsigned (dropped), then signed with the key
        c2.conn.mav.setup_signing_send(*ap.AUTOPILOT, list(KEY2), now_signing_timestamp())
        self.pump(1.0)
        out.append(("after an unsigned new key from SERIAL2, the old key works",
                    self.answered(1)))
        self.sign(2, KEY, link_id=6)
        c2.conn.mav.setup_signing_send(*ap.AUTOPILOT, list(KEY2), now_signing_timestamp())
        self.pump(1.0)
        out.append(("after a signed new key from SERIAL2, the old key works",
                    self.answered(1)))
        g.conn.mav.setup_signing_send(*ap.AUTOPILOT, list(KEY), now_signing_timestamp())
        self.pump(1.0)
        out.append(("after the key again from SERIAL0 (unsigned), it works", self.answered(1)))
        before = max(s[1] for s in self.heartbeat_signatures() if s is not None)
        self.restart()
        sigs = self.heartbeat_signatures()
        out.append(("after a restart: link ids", [s and s[0] for s in sigs]))
        out.append(("after a restart: the clock is not behind",
                    min(s[1] for s in sigs if s is not None) > before))
        out.append(("after a restart: unsigned answered on SERIAL1", self.answered(1)))
        self.peers[0].conn.mav.setup_signing_send(*ap.AUTOPILOT, [0] * 32, 0)
        sigs = self.heartbeat_signatures()
        out.append(("zero key: heartbeats signed", [s is not None for s in sigs]))
        out.append(("zero key: unsigned answered on SERIAL1/2",
                    [self.answered(1), self.answered(2)]))
        # armed (forced: no pre-arm checks needed), a key is refused and said so
        g = self.peers[0]
        g.conn.mav.command_long_send(*ap.AUTOPILOT, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                     1, FORCE, 0, 0, 0, 0, 0)
        g.wait(lambda m: m.get_type() == "HEARTBEAT" and _is_ap(m)
               and m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED, 10.0, "armed")
        g.conn.mav.setup_signing_send(*ap.AUTOPILOT, list(KEY), now_signing_timestamp())
        refusal = g.wait(lambda m: m.get_type() == "STATUSTEXT" and _is_ap(m)
                         and "signing" in m.text, 5.0, "the refusal")
        signed = [s is not None for s in self.heartbeat_signatures()]
        g.conn.mav.command_long_send(*ap.AUTOPILOT, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                     0, FORCE, 0, 0, 0, 0, 0)
        out.append(("armed: SETUP_SIGNING refused", (refusal.severity, refusal.text, signed)))
        return out


def _script(name: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[
        list[tuple[str, object]]]:
    autopilot = Autopilot(name, tmp_path_factory.mktemp(f"signing-{name}"))
    try:
        yield autopilot.run_script()
    finally:
        autopilot.stop()


@pytest.fixture(scope="module")
def mock_script(tmp_path_factory: pytest.TempPathFactory) -> Iterator[list[tuple[str, object]]]:
    yield from _script("mock", tmp_path_factory)


@pytest.fixture(scope="module")
def sitl_script(tmp_path_factory: pytest.TempPathFactory) -> Iterator[list[tuple[str, object]]]:
    ap.sitl_bin_or_skip()
    yield from _script("sitl", tmp_path_factory)


#: what ArduCopter SITL did (V4.7.0-dev), which the mock must do too
EXPECTED: list[tuple[str, object]] = [
    ("no key: heartbeats signed", [False, False, False]),
    ("keyed from SERIAL2: link ids", [0, 1, 2]),
    ("clock a minute past the key's timestamp", True),
    ("unsigned answered on SERIAL0/1/2", [True, False, False]),
    ("SERIAL1 right key, SERIAL2 wrong key", [True, False]),
    ("a replayed command's ACKs", 1),
    ("SERIAL0 -> companion, as it was signed", [None]),
    ("companion -> SERIAL0, its own link id", True),
    ("SERIAL2 unsigned, forwarded", False),
    ("after an unsigned new key from SERIAL2, the old key works", True),
    ("after a signed new key from SERIAL2, the old key works", False),
    ("after the key again from SERIAL0 (unsigned), it works", True),
    ("after a restart: link ids", [0, 1, 2]),
    ("after a restart: the clock is not behind", True),
    ("after a restart: unsigned answered on SERIAL1", False),
    ("zero key: heartbeats signed", [False, False, False]),
    ("zero key: unsigned answered on SERIAL1/2", [True, True]),
    ("armed: SETUP_SIGNING refused", (mav.MAV_SEVERITY_WARNING, SIGNING_REFUSED_ARMED,
                                      [False, False, False])),
]


def test_the_mock_takes_a_signing_key_as_ardupilot_does(
        mock_script: list[tuple[str, object]]) -> None:
    assert mock_script == EXPECTED


def test_ardupilot_sitl_takes_a_signing_key_as_recorded(
        sitl_script: list[tuple[str, object]]) -> None:
    assert sitl_script == EXPECTED


def test_the_mock_and_sitl_agree_on_signing(mock_script: list[tuple[str, object]],
                                            sitl_script: list[tuple[str, object]]) -> None:
    for (label, m), (label_s, s) in zip(mock_script, sitl_script, strict=True):
        assert label == label_s
        assert m == s, f"{label}: mock {m} vs SITL {s}"
