"""The one module that touches pymavlink's transports (``mavutil``).

:class:`MavLink` opens a serial device, ``udpin:``, ``udpout:`` or ``tcp:`` connection with
mavutil and uses it only as a byte pipe: it owns one :class:`MAVLink` parser/encoder of our
dialect (so the sequence number and signing state survive reconnects), counts traffic, records
an optional tlog, and reconnects a lost serial/TCP link with exponential back-off. Not
thread-safe: one I/O thread owns it (pymavlink has no locking).

tlog format (as MAVProxy writes): for every packet in or out, an 8-byte big-endian
microsecond UNIX timestamp followed by the raw packet.
"""

from __future__ import annotations

import logging
import os
import queue
import re
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any, Protocol

os.environ.setdefault("MAVLINK20", "1")  # before mavutil is imported anywhere through us

from continuum_payload.errors import ContinuumPayloadError, PayloadInitError, best_effort
from mavlink_bridge import dialect
from mavlink_bridge.api import LinkCounters
from mavlink_bridge.socket_buffers import (
    RCVBUF_BYTES,
    raise_receive_buffer,
    rmem_max_bytes,
    udp_kernel_drops,
)


def _import_mavutil() -> ModuleType:
    """pymavlink's ``mavutil``, without the MAVLink 1 ``all`` dialect it imports only to help
    pyinstaller (``try: from pymavlink.dialects.v10 import all``): 6.4 MB that nothing here
    uses. ``None`` in ``sys.modules`` makes that import fail, which mavutil tolerates; the
    entry is removed afterwards, so a later import of that module works as usual. Under
    MAVLink 1 (``MAVLINK20`` unset) mavutil's default dialect is that module: left alone."""
    if "pymavlink.mavutil" in sys.modules or "MAVLINK20" not in os.environ:
        import pymavlink.mavutil
        return pymavlink.mavutil
    blocked = "pymavlink.dialects.v10.all"
    block = blocked not in sys.modules
    if block:
        sys.modules[blocked] = None  # type: ignore[assignment]
    try:
        import pymavlink.mavutil
    finally:
        if block and sys.modules.get(blocked, 0) is None:
            del sys.modules[blocked]
    return pymavlink.mavutil


mavutil = _import_mavutil()

READ_CHUNK = 4096
log = logging.getLogger(__name__)


class LinkError(ContinuumPayloadError, RuntimeError):
    """Base class of the MAVLink link's errors."""


class LinkSetupError(LinkError, PayloadInitError, ValueError):
    """A link built with arguments that contradict each other."""


class LinkUrlError(LinkError, PayloadInitError, ValueError):
    """A connection string (link URL) we do not understand; the message shows the form."""


def split_url(url: str, baud: int) -> tuple[str, int]:
    """Normalise a connection string: ``udpin:H:P``, ``udpout:H:P``, ``tcp:H:P``,
    ``/dev/ttyX`` or ``/dev/ttyX,BAUD``. Returns (mavutil device, baud).

    This is the one check of a connection string, used by the config schema (so
    ``check-config`` refuses what ``run`` would refuse) and by :class:`MavLink`. It parses
    only: whether a serial device exists *now* is asked by :func:`serial_device_missing`
    (a USB device may appear later). Raises :class:`LinkUrlError` saying what to write.
    """
    url = url.strip()
    if not url:
        raise LinkUrlError("mavlink.connection is empty; use e.g. udpin:0.0.0.0:14550")
    for prefix in ("udpin:", "udpout:", "tcp:", "udp:"):
        if url.startswith(prefix):
            rest = url[len(prefix):]
            host, sep, port = rest.rpartition(":")
            if (not sep or not host or ":" in host or "/" in rest or not port.isdigit()
                    or not 0 < int(port) < 65536):
                raise LinkUrlError(f"connection {url!r}: expected {prefix}HOST:PORT with a port "
                                   f"1-65535, e.g. {prefix}127.0.0.1:14550")
            return url, baud
    if url.startswith(("tcpin:", "udpbcast:", "mcast:")):
        raise LinkUrlError(f"connection {url!r}: use udpin:, udpout:, tcp: or a serial device")
    device, sep, baud_text = url.partition(",")
    device = device.strip()
    if not _SERIAL_DEVICE.match(device):
        raise LinkUrlError(
            f"connection {url!r}: not a link we know; use udpin:HOST:PORT, udpout:HOST:PORT, "
            "tcp:HOST:PORT or a serial device path with an optional baud (/dev/ttyAMA0,921600)")
    if sep:
        if not baud_text.strip().isdigit():
            raise LinkUrlError(f"connection {url!r}: baud after ',' must be an integer")
        baud = int(baud_text)
    if baud <= 0:
        raise LinkUrlError(f"connection {url!r}: baud must be positive")
    return device, baud


# An absolute device path (no scheme, no whitespace) or a Windows COM port.
_SERIAL_DEVICE = re.compile(r"^(/[^\s:,]+|COM[0-9]+)$")


def serial_device_missing(device: str) -> bool:
    """True if ``device`` (from :func:`split_url`) is a serial device path that does not exist
    now. Not an error by itself: a USB autopilot or a udev link can appear after start-up,
    and the link keeps reopening it with back-off."""
    return device.startswith("/") and not os.path.exists(device)


def seq_gap(last_seq: int, seq: int) -> int:
    """Messages lost between two of one (system, component) stream: the sequence gap, or 0
    for a larger "gap" (≥ 128: reordering or a restart, not a loss)."""
    gap = (seq - last_seq - 1) % 256
    return gap if gap < 128 else 0


class TlogSink(Protocol):
    """Where tlog records go (a :class:`TlogWriter`)."""

    def write(self, packet: bytes, t_unix_s: float | None = None) -> None: ...

    def close(self) -> None: ...


class ByteSink(Protocol):
    """What a :class:`TlogWriter` writes to: a file, or the app's size-rotated log
    (:class:`payload_app.log_files.RotatingLog`)."""

    def write(self, data: bytes, /) -> object: ...

    def flush(self) -> None: ...

    def close(self) -> None: ...


class TlogWriter:
    """Writes the tlog format (see the module docstring), the one MAVExplorer, Mission Planner
    and pymavlink read, to ``out``: a file (:meth:`to_file`) or the app's rotating log."""

    def __init__(self, out: ByteSink, clock: Callable[[], float] = time.time) -> None:
        self.out = out
        self._clock = clock

    @classmethod
    def to_file(cls, path: Path) -> TlogWriter:
        """Append to ``path``, unbuffered: each record reaches the OS as it is written (a crash
        loses at most the one being written)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        return cls(open(path, "ab", buffering=0))  # owned; closed in close()

    def write(self, packet: bytes, t_unix_s: float | None = None) -> None:
        t = self._clock() if t_unix_s is None else t_unix_s
        self.out.write(struct.pack(">Q", int(t * 1e6)) + bytes(packet))

    def flush(self) -> None:
        self.out.flush()

    def close(self) -> None:
        self.out.close()


class _LinkDown(Exception):
    pass


def _raise_link_down(*_args: Any) -> None:
    raise _LinkDown()


class MavLink:
    """A MAVLink 2 endpoint over one mavutil transport."""

    def __init__(
        self,
        url: str,
        *,
        baud: int = 57600,
        source_system: int = 1,
        source_component: int = 191,
        tlog_path: Path | None = None,
        tlog: TlogSink | None = None,
        reconnect_min_s: float = 0.25,
        reconnect_max_s: float = 8.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.device, self.baud = split_url(url, baud)
        self.url = url
        self.module: ModuleType = dialect.load()
        self.mav = self.module.MAVLink(
            self, srcSystem=source_system, srcComponent=source_component, use_native=False
        )
        self.mav.robust_parsing = True
        self.counters = LinkCounters()
        self._clock = clock
        self._conn: Any = None
        if tlog is not None and tlog_path is not None:
            raise LinkSetupError("give either tlog_path or a tlog writer, not both")
        self._tlog: TlogSink | None = (
            tlog if tlog is not None
            else TlogWriter.to_file(tlog_path) if tlog_path is not None else None
        )
        self._reconnect_min_s = reconnect_min_s
        self._reconnect_max_s = reconnect_max_s
        self._backoff_s = reconnect_min_s
        self._next_attempt = 0.0
        self.last_error: str = ""
        self._ever_connected = False
        self._sent_ok = False
        self._closed = False
        self._opener: threading.Thread | None = None
        self._opened: queue.SimpleQueue[tuple[bool, Any]] = queue.SimpleQueue()
        self.rcvbuf_bytes = 0  # the kernel receive buffer of the current socket (0: none)
        self._kernel_drops_before = 0  # of sockets closed since start
        self._kernel_drops_now = 0  # of the current socket, as last read
        self._kernel_drops_read_s = -1e9
        self._rcvbuf_warned = False

    # --- connection -----------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._conn is not None

    @property
    def ever_connected(self) -> bool:
        """True once the transport has opened (whether or not anybody answered)."""
        return self._ever_connected

    def _connect(self) -> Any:
        return mavutil.mavlink_connection(
            self.device,
            baud=self.baud,
            source_system=self.mav.srcSystem,
            source_component=self.mav.srcComponent,
            autoreconnect=False,
            retries=0,
            robust_parsing=True,
        )

    def open(self) -> bool:
        """Try to open now (blocking); on failure schedule the next attempt (back-off)."""
        try:
            conn = self._connect()
        except Exception as exc:  # serial.SerialException, OSError, socket.error ...
            self._failed(exc)
            return False
        self._adopt(conn)
        return True

    def _failed(self, exc: BaseException) -> None:
        self.last_error = f"cannot open {self.url}: {exc}"
        self._schedule_retry()

    def _adopt(self, conn: Any) -> None:
        # mavtcp swallows EOF/reset when autoreconnect is off: make them visible to us.
        if hasattr(conn, "handle_eof"):
            conn.handle_eof = _raise_link_down
            conn.handle_disconnect = _raise_link_down
        conn.first_byte = False  # never let mavutil swap in its own parser
        self._size_buffers(conn)
        self._conn = conn
        if self._ever_connected:
            self.counters.reconnects += 1
        self._ever_connected = True
        self._backoff_s = self._reconnect_min_s
        self.last_error = ""

    def _socket(self, conn: Any = None) -> socket.socket | None:
        sock = getattr(self._conn if conn is None else conn, "port", None)
        return sock if isinstance(sock, socket.socket) else None

    def _size_buffers(self, conn: Any) -> None:
        sock = self._socket(conn)
        if sock is None:
            return
        self.rcvbuf_bytes = raise_receive_buffer(sock)
        if self.rcvbuf_bytes < RCVBUF_BYTES and not self._rcvbuf_warned:
            self._rcvbuf_warned = True
            log.info("%s: the kernel granted a %d-byte receive buffer (asked %d; "
                     "net.core.rmem_max = %s): bursts may be dropped, see the README",
                     self.url, self.rcvbuf_bytes, RCVBUF_BYTES, rmem_max_bytes())

    def kernel_drops(self, max_age_s: float = 1.0) -> int:
        """Datagrams the kernel dropped on our UDP sockets since start (receive buffer full;
        0 on TCP, serial and where the OS does not say). Read from /proc at most every
        ``max_age_s`` (the bridge asks on every loop)."""
        now_s = self._clock()
        if now_s - self._kernel_drops_read_s >= max_age_s:
            self._kernel_drops_read_s = now_s
            sock = self._socket()
            self._kernel_drops_now = (udp_kernel_drops(sock) or 0) if sock is not None else 0
        return self._kernel_drops_before + self._kernel_drops_now

    def _schedule_retry(self) -> None:
        self._next_attempt = self._clock() + self._backoff_s
        self._backoff_s = min(self._backoff_s * 2.0, self._reconnect_max_s)

    def maintain(self) -> bool:
        """Reopen a lost link once its back-off has elapsed, without blocking the caller: the
        attempt (a TCP connect to an unreachable host can take minutes) runs on a short-lived
        helper thread and is picked up by a later call. Returns True if connected."""
        if self._conn is not None:
            return True
        try:
            ok, value = self._opened.get_nowait()
        except queue.Empty:
            pass
        else:
            self._opener = None
            if ok:
                self._adopt(value)
            else:
                self._failed(value)
        if self._conn is None and self._opener is None and self._clock() >= self._next_attempt:
            self._opener = threading.Thread(target=self._open_worker, name="mavlink-reopen",
                                            daemon=True)
            self._opener.start()
        return self._conn is not None

    def _open_worker(self) -> None:
        try:
            conn = self._connect()
        except Exception as exc:
            self._opened.put((False, exc))
            return
        if self._closed:
            best_effort(log, f"closing a reopen of {self.url} that came after close()",
                        conn.close)
            return
        self._opened.put((True, conn))

    def _drop(self, why: str) -> None:
        self.last_error = f"link {self.url} lost: {why}"
        self._kernel_drops_before = self.kernel_drops(max_age_s=0.0)
        self._kernel_drops_now = 0
        conn, self._conn = self._conn, None
        if conn is not None:
            best_effort(log, f"closing the lost link {self.url}", conn.close,
                        level=logging.DEBUG)
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self._schedule_retry()

    def close(self) -> None:
        self._closed = True
        while True:  # a reopen that finished but was never picked up
            try:
                ok, value = self._opened.get_nowait()
            except queue.Empty:
                break
            if ok:
                best_effort(log, f"closing an unused reopen of {self.url}", value.close)
        if self._conn is not None:
            best_effort(log, f"closing the link {self.url}", self._conn.close)
            self._conn = None
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None

    def fileno(self) -> int | None:
        """File descriptor to select() on, or None while disconnected."""
        if self._conn is None:
            return None
        fd = getattr(self._conn, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    def set_source_system(self, system_id: int) -> None:
        self.mav.srcSystem = system_id
        if self._conn is not None:
            self._conn.source_system = system_id

    # --- receive --------------------------------------------------------------------------
    def receive(self, max_reads: int = 64) -> list[Any]:
        """Every message that has arrived (non-blocking); BAD_DATA is counted, not returned."""
        out: list[Any] = []
        if self._conn is None:
            return out
        for _ in range(max_reads):
            try:
                data = self._conn.recv(READ_CHUNK)
            except _LinkDown:
                self._drop("peer closed the connection")
                break
            except Exception as exc:  # OSError, serial.SerialException
                self._drop(str(exc) or type(exc).__name__)
                break
            if not data:
                break
            self.counters.bytes_in += len(data)
            self._parse(bytes(data), out)
        return out

    def feed(self, data: bytes) -> list[Any]:
        """Parse bytes as if received (used by tests and replay)."""
        out: list[Any] = []
        self._parse(data, out)
        return out

    def _parse(self, data: bytes, out: list[Any]) -> None:
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:
            # pymavlink raised on garbage: forget the buffer, count, carry on
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            self.mav.expected_length = 8
            self.counters.parse_errors += 1
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.counters.parse_errors += 1
                if "signature" in str(getattr(msg, "reason", "")):
                    self.counters.rejected_signature += 1
                continue
            self._count_in(msg)
            out.append(msg)

    def _count_in(self, msg: Any) -> None:
        c = self.counters
        c.messages_in += 1
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        seq = msg.get_seq()
        last = c.last_seq.get(key)
        if last is not None:
            c.drops += seq_gap(last, seq)
        c.last_seq[key] = seq
        if self._tlog is not None:
            self._tlog.write(msg.get_msgbuf())

    # --- send -----------------------------------------------------------------------------
    def send(self, msg: Any) -> bool:
        """Encode (sign if configured) and send; False if the link is down."""
        if self._conn is None:
            return False
        self._sent_ok = True
        self.mav.send(msg)  # calls self.write(buf)
        return self._sent_ok

    def write(self, buf: bytes) -> None:
        """Called by the MAVLink encoder with a packed packet."""
        if self._conn is None:
            self._sent_ok = False
            return
        try:
            self._conn.write(buf)
        except _LinkDown:
            self._drop("peer closed the connection")
            self._sent_ok = False
            return
        except Exception as exc:
            self._drop(str(exc) or type(exc).__name__)
            self._sent_ok = False
            return
        if getattr(self._conn, "portdead", False):
            self._drop("serial device is gone")
            self._sent_ok = False
            return
        self.counters.messages_out += 1
        self.counters.bytes_out += len(buf)
        if self._tlog is not None:
            self._tlog.write(buf)
