"""A raw UDP peer of the bridge for the campaign: sends arbitrary bytes (valid, mutated,
hostile, signed or not) from 127.0.0.1 and parses what the bridge sends back.

The bridge under test is started with ``udpout:127.0.0.1:<peer port>``; its first datagram
(a HEARTBEAT) tells the peer where the bridge listens. Everything stays on 127.0.0.1 and every
wait is bounded.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterable
from typing import Any

import testsupport  # noqa: F401  (MAVLINK20 for tests and benchmarks: set once, there)
from mavlink_bridge import dialect

m = dialect.load()

#: A flush: 300 zero bytes complete (and fail) any partial frame in the bridge's stream parser,
#: then are skipped as noise, so the next datagram starts on a clean parser.
FLUSH = bytes(300)


def encoder(system_id: int = 255, component_id: int = 190, key: bytes | None = None,
            link_id: int = 0, timestamp: int | None = None) -> Any:
    """A pymavlink MAVLink object of our dialect used only to pack messages."""
    mav = m.MAVLink(None, srcSystem=system_id, srcComponent=component_id, use_native=False)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = timestamp if timestamp is not None else int(
            (time.time() - 1420070400) * 100_000)
    return mav


class RawPeer:
    """UDP socket on 127.0.0.1; ``send_bytes`` to the bridge, ``poll`` decoded replies."""

    def __init__(self, key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.bridge_addr: tuple[str, int] | None = None
        self.parser = m.MAVLink(None, use_native=False)
        self.parser.robust_parsing = True
        if key is not None:  # to check the bridge's signatures
            self.parser.signing.secret_key = key
            self.parser.signing.allow_unsigned_callback = lambda _mav, _id: True
        self.received: list[Any] = []
        self.bytes_received = bytearray()

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    def close(self) -> None:
        self.sock.close()

    def poll(self) -> list[Any]:
        out: list[Any] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            if self.bridge_addr is None:
                self.bridge_addr = addr
            self.bytes_received += data
            for msg in self.parser.parse_buffer(data) or []:
                if msg.get_type() != "BAD_DATA":
                    out.append(msg)
        self.received.extend(out)
        return out

    def wait_for(self, pred: Callable[[Any], bool], timeout_s: float = 3.0) -> Any | None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for msg in self.poll():
                if pred(msg):
                    return msg
            time.sleep(0.0005)
        return None

    def connect(self, timeout_s: float = 5.0) -> None:
        """Wait for the bridge's first datagram (its address)."""
        end = time.monotonic() + timeout_s
        while self.bridge_addr is None and time.monotonic() < end:
            self.poll()
            time.sleep(0.002)
        if self.bridge_addr is None:
            raise TimeoutError("the bridge sent nothing within the timeout")

    def send_bytes(self, data: bytes) -> None:
        assert self.bridge_addr is not None, "connect() first"
        for _ in range(200):
            try:
                self.sock.sendto(data, self.bridge_addr)
                return
            except BlockingIOError:
                time.sleep(0.0005)
        raise TimeoutError("cannot send to the bridge (socket buffer full)")

    def send(self, mav: Any, msg: Any) -> bytes:
        data = bytes(msg.pack(mav))
        self.send_bytes(data)
        return data

    def sync(self, probe_mav: Any, timeout_s: float = 5.0) -> bool:
        """Flush the bridge's parser, then a REQUEST_MESSAGE(HEARTBEAT) from the probe's ids:
        once its ACK is back, everything sent before has been processed."""
        self.send_bytes(FLUSH)
        self.send(probe_mav, m.MAVLink_command_long_message(1, 191, 512, 0, 0, 0, 0, 0, 0, 0, 0))
        ids = (probe_mav.srcSystem, probe_mav.srcComponent)
        return self.wait_for(
            lambda msg: msg.get_type() == "COMMAND_ACK" and msg.command == 512
            and (msg.target_system, msg.target_component) == ids, timeout_s) is not None


def drain(peer: RawPeer, seconds: float) -> list[Any]:
    end = time.monotonic() + seconds
    out: list[Any] = []
    while time.monotonic() < end:
        out.extend(peer.poll())
        time.sleep(0.002)
    return out


def kinds(msgs: Iterable[Any]) -> list[str]:
    return [msg.get_type() for msg in msgs]
