"""Bad input for the demo's simulated world: the mocked autopilot and its sim links, fuzzed.

Given random bytes, mutated valid frames and hostile COMMAND_LONG / COMMAND_INT / mission
messages (NaN, inf, huge params) addressed to components 0, 1, 191 and 250, sent over real
loopback sockets (UDP on the GCS and companion links, TCP on a tcpin companion link), then the
autopilot's thread stays alive, nothing dies (the thread guard records no fault), its
heartbeat goes on and a valid command is still answered. Bounded and seeded."""

from __future__ import annotations

import random
import socket
import time
from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.commands import CMD_ARM_PERCH, CMD_ARM_SET_CONFIGURATION
from payload_app.sim.mock_autopilot import MockAutopilot
from payload_app.thread_guard import ThreadGuard
from sitl_tests.reliability.mutate import hostile_float, mutate, random_bytes
from testsupport.peer import Peer
from testsupport.wait import seconds_until

COMMANDS = (mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAV_CMD_REQUEST_MESSAGE,
            mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_MISSION_START,
            CMD_ARM_SET_CONFIGURATION, CMD_ARM_PERCH)
SENDER = (255, 190)


def _hostile(rng: random.Random, enc: Any) -> bytes:
    comp = rng.choice((0, 1, 191, 250))
    p = [hostile_float(rng) for _ in range(7)]
    cmd = rng.choice(COMMANDS) if rng.random() < 0.9 else rng.randrange(65536)
    r = rng.random()
    if r < 0.6:
        msg: Any = mav.MAVLink_command_long_message(1, comp, cmd, rng.randrange(256), *p)
    elif r < 0.7:
        msg = mav.MAVLink_command_int_message(1, comp, rng.randrange(256), cmd, 0, 0, *p[:4],
                                              rng.randrange(-2**31, 2**31),
                                              rng.randrange(-2**31, 2**31), p[6])
    elif r < 0.8:
        msg = mav.MAVLink_mission_count_message(1, comp, rng.randrange(4), rng.randrange(256))
    elif r < 0.9:
        msg = mav.MAVLink_mission_item_message(1, comp, rng.randrange(4), rng.randrange(256),
                                               rng.choice((16, 22, 42702, CMD_ARM_PERCH)), 0, 1, *p)
    else:
        msg = mav.MAVLink_request_data_stream_message(1, comp, rng.randrange(256),
                                                      rng.randrange(65536), rng.randrange(2))
    return bytes(msg.pack(enc))


def _inputs(n: int, seed: int) -> Iterator[bytes]:
    rng = random.Random(seed)
    enc = mav.MAVLink(None, srcSystem=SENDER[0], srcComponent=SENDER[1])
    corpus = [_hostile(rng, enc) for _ in range(20)]
    for _ in range(n):
        r = rng.random()
        if r < 0.5:
            yield _hostile(rng, enc)
        elif r < 0.8:
            yield mutate(rng, rng.choice(corpus), corpus)
        else:
            yield random_bytes(rng)


def _still_answers(peer: Peer, timeout_s: float = 3.0) -> bool:
    """A valid REQUEST_MESSAGE(SYS_STATUS) is ACKed and a heartbeat arrives."""
    since = peer.mark()
    peer.send_packed(mav.MAVLink_command_long_message(
        1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_SYS_STATUS, 0, 0, 0, 0, 0, 0))

    def both_heard() -> bool:
        peer.pump(0.05)
        got = peer.seen[since:]
        return any(msg.get_type() == "HEARTBEAT" for msg in got) and any(
            msg.get_type() == "COMMAND_ACK" and msg.command == mav.MAV_CMD_REQUEST_MESSAGE
            and msg.result == mav.MAV_RESULT_ACCEPTED for msg in got)

    return seconds_until(both_heard, timeout_s, poll_s=0.0) is not None


@pytest.fixture
def guard() -> Iterator[ThreadGuard]:
    with ThreadGuard() as g:
        yield g


@pytest.mark.parametrize("seed", [15, 16])
def test_the_mocked_autopilot_survives_fuzz_on_its_udp_links(guard: ThreadGuard,
                                                             seed: int) -> None:
    with MockAutopilot(companion="udpin:127.0.0.1:0", gcs=("udpin:127.0.0.1:0",)) as ap:
        peers = {name: Peer.udp(ap.link_port(name), ids=SENDER) for name in ("gcs", "companion")}
        try:
            for i, data in enumerate(_inputs(3000, seed)):
                name = "gcs" if i % 3 else "companion"
                peers[name].send_bytes(data)
                if i % 200 == 199:
                    time.sleep(0.02)  # let the loop drain: test the parser, not the buffer
                    assert ap._thread is not None and ap._thread.is_alive(), f"died at {i}"
            for name, peer in peers.items():
                assert _still_answers(peer), f"{name} link went quiet"
        finally:
            for peer in peers.values():
                peer.close()
        assert ap._thread is not None and ap._thread.is_alive()
    assert guard.faults == []


def test_the_mocked_autopilot_survives_fuzz_and_churn_on_a_tcp_link(guard: ThreadGuard) -> None:
    with MockAutopilot(companion="tcpin:127.0.0.1:0", gcs=("udpin:127.0.0.1:0",)) as ap:
        port = ap.companion_port
        rng = random.Random(17)
        inputs = _inputs(1500, 17)
        for _ in range(30):  # connections that send garbage, hang up, or reset
            c = socket.create_connection(("127.0.0.1", port), timeout=2.0)
            try:
                for _ in range(50):
                    c.sendall(next(inputs))
                if rng.random() < 0.3:
                    c.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\0\0\0\0\0\0\0")
            finally:
                c.close()
        assert ap._thread is not None and ap._thread.is_alive()
        g = Peer.udp(ap.link_port("gcs"), ids=SENDER)
        try:
            assert _still_answers(g)
        finally:
            g.close()
    assert guard.faults == []
