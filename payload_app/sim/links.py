"""Byte transports for the mocked autopilot: UDP listen/out and TCP listen, non-blocking.

These move raw bytes only (no MAVLink parsing). A link is opened from a pymavlink-style URL:
``udpin:HOST:PORT`` (alias ``udp:``), ``udpout:HOST:PORT``, ``tcpin:HOST:PORT``. Port 0 binds a
free port; :attr:`PacketLink.local_port` tells which.
"""

from __future__ import annotations

import contextlib
import errno
import socket
from abc import ABC, abstractmethod

from mavlink_bridge.link import LinkUrlError


class PacketLink(ABC):
    """A non-blocking byte link. ``poll()`` returns what arrived since the last call."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.bytes_in = 0
        self.bytes_out = 0

    @property
    @abstractmethod
    def local_port(self) -> int: ...

    @abstractmethod
    def sockets(self) -> list[socket.socket]:
        """Sockets to wait on with select()."""

    @abstractmethod
    def poll(self) -> list[bytes]: ...

    @abstractmethod
    def send(self, data: bytes) -> None: ...

    @abstractmethod
    def close(self) -> None: ...


class _UdpLink(PacketLink):
    """A non-blocking UDP socket: reads every waiting datagram; subclasses say where to send."""

    def __init__(self, name: str, sock: socket.socket) -> None:
        super().__init__(name)
        self._sock = sock
        self._sock.setblocking(False)

    @property
    def local_port(self) -> int:
        return int(self._sock.getsockname()[1])

    def sockets(self) -> list[socket.socket]:
        return [self._sock]

    def _heard(self, addr: tuple[str, int]) -> None:
        """A datagram came from ``addr``."""

    def poll(self) -> list[bytes]:
        out: list[bytes] = []
        for _ in range(256):
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue  # ICMP errors (a vanished peer, nobody listening yet): keep the link
            self._heard(addr)
            self.bytes_in += len(data)
            out.append(data)
        return out

    def close(self) -> None:
        self._sock.close()


class UdpListenLink(_UdpLink):
    """Bound UDP socket; replies go to every peer that has sent us a datagram."""

    def __init__(self, name: str, host: str, port: int) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        super().__init__(name, sock)
        self._peers: list[tuple[str, int]] = []

    def _heard(self, addr: tuple[str, int]) -> None:
        if addr not in self._peers:
            self._peers.append(addr)

    def send(self, data: bytes) -> None:
        for addr in list(self._peers):
            with contextlib.suppress(OSError):
                self._sock.sendto(data, addr)
                self.bytes_out += len(data)


class UdpOutLink(_UdpLink):
    """UDP socket sending to a fixed address (like a GCS link to 14550), receiving replies."""

    def __init__(self, name: str, host: str, port: int) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1" if host.startswith("127.") else "0.0.0.0", 0))
        super().__init__(name, sock)
        self._addr = (host, port)

    def send(self, data: bytes) -> None:
        try:
            self._sock.sendto(data, self._addr)
            self.bytes_out += len(data)
        except OSError:
            pass  # nobody listening (ICMP refused) or buffer full: datagrams may be lost


class TcpListenLink(PacketLink):
    """TCP listener accepting any number of clients; bytes go to and come from all of them."""

    def __init__(self, name: str, host: str, port: int) -> None:
        super().__init__(name)
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listen.bind((host, port))
        self._listen.listen(4)
        self._listen.setblocking(False)
        self._clients: list[socket.socket] = []

    @property
    def local_port(self) -> int:
        return int(self._listen.getsockname()[1])

    def sockets(self) -> list[socket.socket]:
        return [self._listen, *self._clients]

    def poll(self) -> list[bytes]:
        while True:
            try:
                client, _ = self._listen.accept()
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            client.setblocking(False)
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._clients.append(client)
        out: list[bytes] = []
        for c in list(self._clients):
            try:
                data = c.recv(65535)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                data = b""
            if not data:
                self._drop(c)
                continue
            self.bytes_in += len(data)
            out.append(data)
        return out

    def send(self, data: bytes) -> None:
        for c in list(self._clients):
            try:
                c.sendall(data)
                self.bytes_out += len(data)
            except BlockingIOError:
                pass  # client not reading: drop this packet for it
            except OSError as exc:
                if exc.errno != errno.EAGAIN:
                    self._drop(c)

    def _drop(self, c: socket.socket) -> None:
        with contextlib.suppress(ValueError):
            self._clients.remove(c)
        c.close()

    def close(self) -> None:
        for c in self._clients:
            c.close()
        self._clients.clear()
        self._listen.close()


def open_link(name: str, url: str) -> PacketLink:
    """Open a link from ``udpin:``/``udp:``/``udpout:``/``tcpin:`` ``HOST:PORT``."""
    scheme, sep, rest = url.partition(":")
    host, sep2, port_text = rest.rpartition(":")
    if not sep or not sep2 or not host:
        raise LinkUrlError(f"link URL {url!r} must look like udpin:127.0.0.1:14560")
    try:
        port = int(port_text)
    except ValueError:
        raise LinkUrlError(f"link URL {url!r}: port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise LinkUrlError(f"link URL {url!r}: port {port} out of range")
    if scheme in ("udpin", "udp"):
        return UdpListenLink(name, host, port)
    if scheme == "udpout":
        return UdpOutLink(name, host, port)
    if scheme == "tcpin":
        return TcpListenLink(name, host, port)
    raise LinkUrlError(f"link URL {url!r}: scheme must be udpin, udpout or tcpin")
