"""The ground client's link and its one I/O thread (:class:`ClientLink`), for
:class:`payload_app.client.PayloadClient`.

pymavlink has no locking, so one thread owns the link: it sends our GCS heartbeat at 1 Hz (an
autopilot forwards broadcasts only to links it has heard from), sends what the calls post,
reads everything, follows the payload's heartbeat, keeps the latest telemetry and hands
COMMAND_ACK / PARAM_VALUE / STATUSTEXT to the calls waiting for them. A change to what the
client does with a received message, or to how it finds the payload, goes here; what a call
sends and waits for goes to :mod:`payload_app.client` (commands, telemetry) or
:mod:`payload_app.client_params` (parameters).

The state below ``cond`` is written by the I/O thread and read by the calls, each under
``cond`` (which the I/O thread notifies on every change a call may wait for).
"""

from __future__ import annotations

import contextlib
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mavlink_bridge import dialect
from mavlink_bridge.api import CommandResult
from mavlink_bridge.link import MavLink
from mavlink_bridge.security import Security, SigningKeyError, load_key
from payload_app.ground_protocol import (
    PAYLOAD_COMPONENT_ID,
    ArmTelemetry,
    CommandExchange,
    PayloadLinkError,
    PayloadNotFoundError,
    StatusTexts,
    TelemetryDecoder,
    param_value_of,
    text_of,
)

_mav = dialect.load()
MAV_TYPE_GCS: int = _mav.MAV_TYPE_GCS
MAV_AUTOPILOT_INVALID: int = _mav.MAV_AUTOPILOT_INVALID
MAV_STATE_ACTIVE: int = _mav.MAV_STATE_ACTIVE
PAYLOAD_SWITCH_S = 3.0  # silence after which another system's component 191 is followed


class ClientLink:
    """The link to the payload and the thread that owns it (see the module docstring)."""

    def __init__(self, url: str, *, baud: int, key_file: str | Path | None,
                 source_system: int, source_component: int, target_system: int | None,
                 heartbeat_hz: float, tlog_path: Path | None) -> None:
        self._link = MavLink(url, baud=baud, source_system=source_system,
                             source_component=source_component, tlog_path=tlog_path)
        self.m = self._link.module  # the dialect module: its message classes and enums
        self._security: Security | None = None
        if key_file is not None:
            try:
                key = load_key(Path(key_file))
            except SigningKeyError as exc:  # its text names the payload's config key
                raise SigningKeyError(str(exc).replace("mavlink.signing_key_file",
                                                       "signing key file", 1)) from None
            self._security = Security(key=key)
            self._security.apply(self._link.mav)
        self.url = url
        self.source = (source_system, source_component)
        self.want_system = target_system
        self._heartbeat_period_s = 1.0 / heartbeat_hz
        self.cond = threading.Condition()
        self._outbox: deque[Any] = deque()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._io_error = ""
        # state below is written by the I/O thread under cond
        self.payload: tuple[int, int] | None = None
        self.telemetry = TelemetryDecoder()
        self.exchanges: dict[int, CommandExchange] = {}
        self.cancelled_s: dict[int, float] = {}  # command -> last final CANCELLED to us
        self.params: dict[str, tuple[float, int, int, float]] = {}  # value, index, count, t
        self.texts = StatusTexts()
        self.listeners: list[Callable[[ArmTelemetry], None]] = []

    # --- lifetime ---------------------------------------------------------------------------
    def open(self) -> None:
        """Open the link and start the I/O thread (once)."""
        if self._thread is not None:
            return
        if not self._link.open():
            raise PayloadLinkError(f"{self._link.last_error}: check the connection URL "
                                   "(udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or "
                                   "a serial device)")
        self._thread = threading.Thread(target=self._run, name="payload-client-io",
                                        daemon=True)
        self._thread.start()

    def wait_payload(self, timeout_s: float) -> tuple[int, int]:
        """The payload's (system, component) once its heartbeat was heard; raises
        :class:`PayloadNotFoundError` if none arrives within ``timeout_s``."""
        def heard() -> tuple[int, int] | None:
            self.check_io()  # the I/O thread notifies as it stops, too
            return self.payload

        with self.cond:
            payload = self.cond.wait_for(heard, timeout_s)
        if payload is None:
            who = (f"system {self.want_system}, component {PAYLOAD_COMPONENT_ID}"
                   if self.want_system else f"component {PAYLOAD_COMPONENT_ID}")
            raise PayloadNotFoundError(
                f"no heartbeat of the payload ({who}) on {self.url} within "
                f"{timeout_s:g} s: is the payload running, and does this link reach "
                "it (an autopilot forwards it to the GCS links it has heard from)?")
        return payload

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._link.close()
        self._wake_r.close()
        self._wake_w.close()

    # --- for the calls ----------------------------------------------------------------------
    def post(self, msg: Any) -> None:
        """Hand ``msg`` to the I/O thread to send."""
        with self.cond:
            self._outbox.append(msg)
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")

    def require_payload(self) -> tuple[int, int]:
        with self.cond:
            self.check_io()
            if self.payload is None:
                raise PayloadNotFoundError("not connected: call connect() first")
            return self.payload

    def check_io(self) -> None:
        """Raise :class:`PayloadLinkError` if the I/O thread stopped or never started."""
        if self._io_error:
            raise PayloadLinkError(self._io_error)
        if self._thread is None:
            raise PayloadLinkError("the client is not open (call connect())")

    def who(self) -> str:
        ids = self.payload
        return f"{ids[0]}:{ids[1]}" if ids else f"component {PAYLOAD_COMPONENT_ID}"

    def snapshot(self, now_s: float) -> ArmTelemetry:
        """The latest telemetry (call under ``cond``)."""
        c = self._link.counters
        return self.telemetry.snapshot(now_s, self.payload, c.messages_in, c.drops)

    # --- I/O thread -----------------------------------------------------------------------
    def _run(self) -> None:
        next_hb = 0.0
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if not self._link.maintain():
                    self._stop.wait(0.1)
                    continue
                if now >= next_hb:
                    next_hb = now + self._heartbeat_period_s
                    self._link.send(self.m.MAVLink_heartbeat_message(
                        MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3))
                while True:
                    with self.cond:
                        msg = self._outbox.popleft() if self._outbox else None
                    if msg is None:
                        break
                    self._link.send(msg)
                fds: list[Any] = [self._wake_r]
                fd = self._link.fileno()
                if fd is not None:
                    fds.append(fd)
                wait_s = max(0.0, min(0.05, next_hb - time.monotonic()))
                ready, _, _ = select.select(fds, [], [], wait_s)
                if self._wake_r in ready:
                    with contextlib.suppress(BlockingIOError):
                        self._wake_r.recv(4096)
                for m in self._link.receive():
                    self._on_message(m)
            with self.cond:  # closing: what was posted last (a cancel) still goes out
                pending, self._outbox = list(self._outbox), deque()
            for msg in pending:
                self._link.send(msg)
        except Exception as exc:  # the I/O thread ends: every waiting call is told why
            with self.cond:
                self._io_error = f"link {self.url} stopped: {exc}"
                self.cond.notify_all()
        if self._security is not None:
            with contextlib.suppress(OSError):
                self._security.persist_timestamp()

    def _on_message(self, msg: Any) -> None:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        now = time.monotonic()
        listeners: list[Callable[[ArmTelemetry], None]] = []
        snap: ArmTelemetry | None = None
        with self.cond:
            if kind == "HEARTBEAT" and src[1] == PAYLOAD_COMPONENT_ID and (
                    self.want_system is None or src[0] == self.want_system):
                if self.payload is None or (
                        src != self.payload
                        and now - self.telemetry.heartbeat_s > PAYLOAD_SWITCH_S):
                    # the first payload heard; another system's 191 only once the first one
                    # fell silent (with system_id "auto" the payload changes its id once it
                    # has heard the autopilot)
                    self.payload = src
                elif src != self.payload:
                    return
            if src != self.payload:
                return
            if kind == "COMMAND_ACK":
                if msg.result == CommandResult.CANCELLED and msg.target_system in (
                        0, self.source[0]) and msg.target_component in (0, self.source[1]):
                    self.cancelled_s[msg.command] = now
                ex = self.exchanges.get(msg.command)
                if ex is not None and msg.target_system in (0, self.source[0]) and \
                        msg.target_component in (0, self.source[1]):
                    ex.on_ack(msg.result, msg.progress, msg.result_param2, now)
            elif kind == "PARAM_VALUE":
                name, value = param_value_of(msg)
                self.params[name] = (value, msg.param_index, msg.param_count, now)
            elif kind == "STATUSTEXT":
                self.texts.add(now, msg.severity, text_of(msg), getattr(msg, "id", 0),
                               getattr(msg, "chunk_seq", 0))
            elif self.telemetry.feed(msg, now):
                listeners = list(self.listeners)
                if listeners:
                    snap = self.snapshot(now)
            elif kind != "HEARTBEAT":
                return
            self.cond.notify_all()
        for cb in listeners:
            assert snap is not None
            with contextlib.suppress(Exception):
                cb(snap)
