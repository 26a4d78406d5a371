"""Scripted MAVLink peers for loopback tests and benchmarks.

:class:`PeerEnd` is a pymavlink peer (GCS, autopilot or attacker) on our dialect that sends only
what the test tells it to (heartbeats included): the bridge tests' peer. :func:`connect`,
:func:`recv_until` and :func:`collect` are the same for a plain pymavlink connection on
ArduPilot's dialect (what a GCS without our dialect sees: the mocked autopilot's tests). The
end-to-end GCS, which keeps its heartbeat going, is :class:`testsupport.harness.Gcs`."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any

from pymavlink import mavutil

from mavlink_bridge import dialect
from testsupport.wait import for_duration, wait_until

m = dialect.load()


class PeerEnd:
    def __init__(self, url: str, system_id: int = 255, component_id: int = 190,
                 key: bytes | None = None) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=system_id,
                                               source_component=component_id)
        self.conn.first_byte = False
        self.conn.mav = m.MAVLink(self.conn, srcSystem=system_id, srcComponent=component_id,
                                  use_native=False)
        self.conn.mav.robust_parsing = True
        self.mav = self.conn.mav
        self.received: list[Any] = []
        self._pending: deque[Any] = deque()
        if key is not None:
            self.sign_with(key)

    def sign_with(self, key: bytes, timestamp: int | None = None, link_id: int = 0) -> None:
        sig = self.mav.signing
        sig.secret_key = key
        sig.sign_outgoing = True
        sig.link_id = link_id
        sig.allow_unsigned_callback = lambda _mav, _id: True
        sig.timestamp = timestamp if timestamp is not None else int(
            (time.time() - 1420070400) * 100_000)

    @property
    def port(self) -> int:
        return int(self.conn.port.getsockname()[1])

    def send(self, msg: Any) -> None:
        self.mav.send(msg)

    def poll(self) -> list[Any]:
        """Messages not yet consumed (oldest first); consumes them."""
        while True:
            msg = self.conn.recv_msg()
            if msg is None:
                break
            if msg.get_type() != "BAD_DATA":
                self.received.append(msg)
                self._pending.append(msg)
        out = list(self._pending)
        self._pending.clear()
        return out

    def wait_for(self, pred: Callable[[Any], bool], timeout_s: float = 3.0) -> Any:
        """The next message matching ``pred``; earlier non-matching ones are consumed, later
        ones stay pending."""
        def matching() -> Any:
            batch = self.poll()
            for i, msg in enumerate(batch):
                if pred(msg):
                    self._pending.extendleft(reversed(batch[i + 1:]))
                    return msg
            return None

        return wait_until(matching, timeout_s, "a matching message", poll_s=0.002)

    def wait_type(self, kind: str, timeout_s: float = 3.0,
                  pred: Callable[[Any], bool] | None = None) -> Any:
        return self.wait_for(
            lambda msg: msg.get_type() == kind and (pred is None or pred(msg)), timeout_s)

    def collect(self, duration_s: float, kinds: set[str] | None = None) -> list[Any]:
        out: list[Any] = []
        for _ in for_duration(duration_s):
            out.extend(msg for msg in self.poll() if kinds is None or msg.get_type() in kinds)
            time.sleep(0.002)
        return out

    def heartbeat(self, mav_type: int = 6, autopilot: int = 8, base_mode: int = 0,
                  custom_mode: int = 0) -> None:
        self.send(m.MAVLink_heartbeat_message(mav_type, autopilot, base_mode, custom_mode, 4, 3))

    def command_long(self, command: int, *params: float, target: tuple[int, int] = (1, 191),
                     confirmation: int = 0) -> None:
        p = [*params, *[0.0] * (7 - len(params))]
        self.send(m.MAVLink_command_long_message(target[0], target[1], command, confirmation,
                                                 *p))

    def close(self) -> None:
        self.conn.close()


def connect(url: str, sysid: int, compid: int) -> Any:
    """A plain pymavlink connection on ArduPilot's dialect, as ``(sysid, compid)``."""
    return mavutil.mavlink_connection(
        url, source_system=sysid, source_component=compid, dialect="ardupilotmega"
    )


def recv_until(
    conn: Any, mtype: str | list[str], timeout_s: float,
    pred: Callable[[Any], bool] = lambda m: True,
) -> Any:
    """First message of ``mtype`` satisfying ``pred`` within the timeout, else None."""
    for left in for_duration(timeout_s):
        m = conn.recv_match(type=mtype, blocking=True, timeout=min(left, 0.1))
        if m is not None and pred(m):
            return m
    return None


def collect(conn: Any, duration_s: float, mtype: str | list[str] | None = None) -> list[Any]:
    """Every message (of ``mtype``) ``conn`` receives for ``duration_s``."""
    out = []
    for left in for_duration(duration_s):
        m = conn.recv_match(type=mtype, blocking=True, timeout=min(left, 0.05))
        if m is not None and m.get_type() != "BAD_DATA":
            out.append(m)
    return out
