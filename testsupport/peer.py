"""The scripted MAVLink peer of the loopback tests, the SITL tests and the benchmarks.

:class:`Peer` is one pymavlink peer (GCS, autopilot, listener or attacker), on our dialect or
ArduPilot's (the mocked autopilot's tests), with or without its own heartbeat. On UDP it also
sends raw bytes (valid, mutated, hostile, signed or not by an :func:`encoder`): the
reliability campaign's peer of a bridge started with ``udpout:127.0.0.1:<its port>``
(:meth:`Peer.udp`)."""

from __future__ import annotations

import math
import socket
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from itertools import chain
from typing import Any

from pymavlink import mavutil

from mavlink_bridge import dialect
from payload_app.sitl import GCS_IDS, SitlGcs
from testsupport.wait import for_duration, wait_until

m = dialect.load()
#: the app's (system, component) in the tests: the autopilot's system 1, component 191
APP_IDS = (1, 191)
#: A flush: 300 zero bytes complete (and fail) any partial frame in the app's stream parser,
#: then are skipped as noise, so the next datagram starts on a clean parser.
FLUSH = bytes(300)


def encoder(system_id: int = 255, component_id: int = 190, key: bytes | None = None,
            link_id: int = 0, timestamp: int | None = None) -> Any:
    """A MAVLink object of our dialect used only to pack messages (for :meth:`Peer.send_packed`),
    signing them with ``key``."""
    mav = m.MAVLink(None, srcSystem=system_id, srcComponent=component_id, use_native=False)
    if key is not None:
        _sign(mav, key, timestamp, link_id)
    return mav


def _sign(mav: Any, key: bytes, timestamp: int | None, link_id: int) -> None:
    sig = mav.signing
    sig.secret_key = key
    sig.sign_outgoing = True
    sig.link_id = link_id
    sig.allow_unsigned_callback = lambda _mav, _id: True
    sig.timestamp = timestamp if timestamp is not None else int(
        (time.time() - 1420070400) * 100_000)


@dataclass
class Peer(SitlGcs):
    """The tests' and benchmarks' MAVLink peer: a GCS, an autopilot, a listener or an attacker.

    It wraps a pymavlink connection (:meth:`open` makes one, on our dialect or ArduPilot's) and
    keeps everything it received in :attr:`seen`. With ``heartbeat`` (the default of a wrapped
    connection: the end-to-end GCS) it keeps its GCS heartbeat going at 1 Hz while it pumps,
    as the product's :class:`~payload_app.sitl.SitlGcs` does; without (the default of
    :meth:`open`: the bridge tests' peer) it sends only what the test tells it to.
    :meth:`wait` returns the next match and keeps the messages after it for the next call.
    """

    seen: list[Any] = field(default_factory=list)  # type: ignore[assignment]
    #: every byte received, parsed or not (a :meth:`udp` peer's; empty for others)
    bytes_received: bytearray = field(default_factory=bytearray)
    #: the app's (system, component): its system id is the autopilot's (PX4 instance I: I + 1)
    app_ids: tuple[int, int] = APP_IDS
    heartbeat_going: bool = True
    _pending: deque[Any] = field(default_factory=deque)

    def __post_init__(self) -> None:
        if not self.heartbeat_going:
            self._next_hb = math.inf  # SitlGcs.pump sends one when this time has come

    @classmethod
    def open(cls, url: str, system_id: int = GCS_IDS[0], component_id: int = GCS_IDS[1], *,
             dialect: str = "ours", key: bytes | None = None, heartbeat: bool = False,
             app_ids: tuple[int, int] = APP_IDS) -> Peer:
        """A peer on a new connection to ``url`` as ``(system_id, component_id)``, speaking
        our dialect (``"ours"``, pure Python: the native parser keeps its own message table)
        or ``"ardupilotmega"`` (what a GCS without our dialect sees); signed with ``key``."""
        if dialect == "ours":
            conn = mavutil.mavlink_connection(url, source_system=system_id,
                                              source_component=component_id)
            conn.first_byte = False
            conn.mav = m.MAVLink(conn, srcSystem=system_id, srcComponent=component_id,
                                 use_native=False)
            conn.mav.robust_parsing = True
        else:
            conn = mavutil.mavlink_connection(url, source_system=system_id,
                                              source_component=component_id, dialect=dialect)
        peer = cls(conn, app_ids=app_ids, heartbeat_going=heartbeat)
        if key is not None:
            peer.sign_with(key)
        return peer

    @classmethod
    def udp(cls, app_port: int | None = None, *, key: bytes | None = None,
            ids: tuple[int, int] = GCS_IDS) -> Peer:
        """A peer on a new UDP socket on 127.0.0.1 (our dialect) that also sends raw bytes
        (:meth:`send_bytes`) and keeps every byte received (:attr:`bytes_received`): to
        ``app_port``, or (None) to an app that sends to ``udpout:127.0.0.1:<its port>``,
        whose first datagram tells it where the app is (:meth:`wait_heard`). With ``key`` it
        checks the app's signatures. A large receive buffer: the campaign floods the app."""
        url = "udpin:127.0.0.1:0" if app_port is None else f"udpout:127.0.0.1:{app_port}"
        peer = cls.open(url, *ids, key=key)
        sock = peer.conn.port
        if app_port is not None:
            sock.bind(("127.0.0.1", 0))  # else the first send binds it to every interface
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        recv = peer.conn.recv

        def recording(n: int | None = None) -> Any:
            data = recv(n)
            if data:  # b"" (or pymavlink's "") when there is nothing to read
                peer.bytes_received += data
            return data

        peer.conn.recv = recording
        return peer

    @property
    def mav(self) -> Any:
        return self.conn.mav

    @property
    def app_addr(self) -> tuple[str, int] | None:
        """Where :meth:`send_bytes` sends (UDP): a ``udpout`` peer's destination, a ``udpin``
        peer's first sender (None before it was heard)."""
        if self.conn.udp_server:
            return next(iter(self.conn.clients), None)
        return tuple(self.conn.destination_addr)  # type: ignore[return-value]

    def wait_heard(self, timeout_s: float = 5.0) -> None:
        """Wait for the app's first datagram (its address)."""
        def heard() -> tuple[str, int] | None:
            self.poll()
            return self.app_addr

        wait_until(heard, timeout_s, "a datagram from the app", poll_s=0.002)

    def send_bytes(self, data: bytes) -> None:
        """``data`` as one datagram to the app (UDP), as it is: what the app's parser gets."""
        addr = self.app_addr
        assert addr is not None, "nothing heard from the app yet: wait_heard() first"
        for _ in range(200):
            try:
                self.conn.port.sendto(data, addr)
                return
            except BlockingIOError:  # the socket buffer is full: the app is busy reading
                time.sleep(0.0005)
        raise TimeoutError("cannot send to the app (socket buffer full)")

    def send_packed(self, msg: Any, mav: Any = None) -> bytes:
        """``msg`` packed by ``mav`` (an :func:`encoder`; default this peer's own) and sent
        with :meth:`send_bytes`; returns the bytes."""
        data = bytes(msg.pack(mav if mav is not None else self.mav))
        self.send_bytes(data)
        return data

    def sync(self, probe: Any, timeout_s: float = 5.0) -> bool:
        """Flush the app's parser, then a REQUEST_MESSAGE(HEARTBEAT) from the ``probe``
        encoder's ids: once its ACK is back, everything sent before has been processed."""
        self.send_bytes(FLUSH)
        self.send_packed(m.MAVLink_command_long_message(*self.app_ids, 512, 0, 0, 0, 0, 0, 0,
                                                        0, 0), probe)
        ids = (probe.srcSystem, probe.srcComponent)
        return self.next("COMMAND_ACK", timeout_s, lambda msg: msg.command == 512
                         and (msg.target_system, msg.target_component) == ids) is not None

    @property
    def port(self) -> int:
        return int(self.conn.port.getsockname()[1])

    def sign_with(self, key: bytes, timestamp: int | None = None, link_id: int = 0) -> None:
        _sign(self.mav, key, timestamp, link_id)

    def send(self, msg: Any) -> None:
        self.mav.send(msg)

    def pump(self, duration_s: float = 0.05) -> list[Any]:
        """The messages kept by :meth:`wait`, then those received for ``duration_s``."""
        out = list(self._pending)
        self._pending.clear()
        return out + super().pump(duration_s)

    def poll(self) -> list[Any]:
        """Messages not consumed yet (oldest first), without waiting (a benchmark's spin)."""
        out = self.pump(0.0)  # the kept ones, and a heartbeat if one is due
        while (msg := self.conn.recv_match(blocking=False)) is not None:
            if msg.get_type() != "BAD_DATA":
                self.seen.append(msg)
                for listener in self.listeners:
                    listener(msg)
                out.append(msg)
        return out

    def next(self, kinds: str | Iterable[str], timeout_s: float,
             pred: Callable[[Any], bool] | None = None) -> Any | None:
        """The next message of ``kinds`` (one type or several) satisfying ``pred`` within
        ``timeout_s``, else None (for a test that asserts it does not come, or a campaign
        that counts it); earlier ones are consumed, later ones kept."""
        wanted = {kinds} if isinstance(kinds, str) else set(kinds)
        return self._take(lambda msg: msg.get_type() in wanted
                          and (pred is None or pred(msg)), timeout_s)

    def wait(self, pred: Callable[[Any], bool], timeout_s: float = 3.0, what: str = "") -> Any:
        """The next message matching ``pred``; earlier ones are consumed, later ones kept.
        AssertionError (with the last STATUSTEXTs) if none comes within ``timeout_s``."""
        return wait_until(lambda: self._take(pred, 0.05), timeout_s, lambda: self._said(what),
                          poll_s=0.0)

    def ask(self, send: Callable[[], object], pred: Callable[[Any], bool],
            timeout_s: float = 10.0, what: str = "", every_s: float = 2.5) -> Any:
        """``send()``, then the next message matching ``pred``, sending again every
        ``every_s`` until ``timeout_s``: as a GCS retries a parameter read or set, whose
        request or answer a router (PX4's forwarding) may drop."""
        def answered() -> Any:
            send()
            return self._take(pred, every_s)

        return wait_until(answered, timeout_s, lambda: self._said(what), poll_s=0.0)

    def _said(self, what: str) -> str:
        texts = [m.text for m in self.seen if m.get_type() == "STATUSTEXT"][-15:]
        return f"{what or 'a matching message'}; last texts: {texts}"

    def _take(self, pred: Callable[[Any], bool], duration_s: float) -> Any:
        """The first match among the kept messages and those received within
        ``duration_s``, as soon as it comes (the messages after it kept), else None."""
        for left in chain((0.0,), for_duration(duration_s)):
            if left > 0:
                self.conn.select(min(left, 0.05))  # until something can be read
            batch = self.poll()
            for i, msg in enumerate(batch):
                if pred(msg):
                    self._pending.extend(batch[i + 1:])
                    return msg
        return None

    def wait_type(self, kind: str, timeout_s: float = 3.0,
                  pred: Callable[[Any], bool] | None = None) -> Any:
        return self.wait(lambda msg: msg.get_type() == kind and (pred is None or pred(msg)),
                         timeout_s, kind)

    def collect(self, duration_s: float, kinds: str | Iterable[str] | None = None) -> list[Any]:
        """Every message (of ``kinds``: one type or several) received for ``duration_s``."""
        wanted = None if kinds is None else {kinds} if isinstance(kinds, str) else set(kinds)
        out: list[Any] = []
        for left in for_duration(duration_s):
            out.extend(msg for msg in self.pump(min(left, 0.05))
                       if wanted is None or msg.get_type() in wanted)
        return out

    def from_app(self, msg: Any) -> bool:
        return (msg.get_srcSystem(), msg.get_srcComponent()) == self.app_ids

    def mark(self) -> int:
        """A position in :attr:`seen`, for :meth:`wait_text` ``since``."""
        return len(self.seen)

    def wait_text(self, needle: str, timeout_s: float, since: int | None = None) -> Any:
        """The app's STATUSTEXT containing ``needle``: already seen after ``since``, or new."""
        if since is not None:
            for msg in self.seen[since:]:
                if msg.get_type() == "STATUSTEXT" and self.from_app(msg) and needle in msg.text:
                    return msg
        return self.wait(lambda msg: msg.get_type() == "STATUSTEXT" and self.from_app(msg)
                         and needle in msg.text, timeout_s, f"STATUSTEXT {needle!r}")

    def wait_value(self, name: str, pred: Callable[[float], bool], timeout_s: float) -> Any:
        return self.wait(lambda msg: msg.get_type() == "NAMED_VALUE_FLOAT"
                         and self.from_app(msg) and msg.name == name and pred(msg.value),
                         timeout_s, f"{name} value")

    def wait_status(self, status: int, timeout_s: float) -> Any:
        return self.wait(lambda msg: msg.get_type() == "HEARTBEAT" and self.from_app(msg)
                         and msg.system_status == status, timeout_s, f"system_status {status}")

    def latest_value(self, name: str) -> float | None:
        for msg in reversed(self.seen):
            if msg.get_type() == "NAMED_VALUE_FLOAT" and msg.name == name \
                    and self.from_app(msg):
                return float(msg.value)
        return None

    def heartbeat(self, mav_type: int = 6, autopilot: int = 8, base_mode: int = 0,
                  custom_mode: int = 0) -> None:
        """One HEARTBEAT (a GCS's by default)."""
        self.send(m.MAVLink_heartbeat_message(mav_type, autopilot, base_mode, custom_mode, 4, 3))

    def command(self, command: int, *params: float, target: tuple[int, int] | None = None,
                confirmation: int = 0) -> None:
        """COMMAND_LONG to ``target`` (default: the app)."""
        p = [*params, *[0.0] * (7 - len(params))][:7]
        to = target if target is not None else self.app_ids
        self.send(m.MAVLink_command_long_message(to[0], to[1], command, confirmation, *p))

