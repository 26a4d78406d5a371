"""The scripted MAVLink peer of the loopback tests, the SITL tests and the benchmarks.

:class:`Peer` is one pymavlink peer (GCS, autopilot, listener or attacker), on our dialect or
ArduPilot's, with or without its own heartbeat. :func:`connect`, :func:`recv_until` and
:func:`collect` read a plain pymavlink connection on ArduPilot's dialect (the mocked
autopilot's tests)."""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink import mavutil

from mavlink_bridge import dialect
from payload_app.sitl import GCS_IDS, SitlGcs
from testsupport.wait import for_duration, wait_until

m = dialect.load()
#: the app's (system, component) in the tests: the autopilot's system 1, component 191
APP_IDS = (1, 191)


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

    @property
    def mav(self) -> Any:
        return self.conn.mav

    @property
    def port(self) -> int:
        return int(self.conn.port.getsockname()[1])

    def sign_with(self, key: bytes, timestamp: int | None = None, link_id: int = 0) -> None:
        sig = self.mav.signing
        sig.secret_key = key
        sig.sign_outgoing = True
        sig.link_id = link_id
        sig.allow_unsigned_callback = lambda _mav, _id: True
        sig.timestamp = timestamp if timestamp is not None else int(
            (time.time() - 1420070400) * 100_000)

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

    def wait(self, pred: Callable[[Any], bool], timeout_s: float = 3.0, what: str = "") -> Any:
        """The next message matching ``pred``; earlier ones are consumed, later ones kept.
        AssertionError (with the last STATUSTEXTs) if none comes within ``timeout_s``."""
        def matching() -> Any:
            batch = self.pump(0.05)
            for i, msg in enumerate(batch):
                if pred(msg):
                    self._pending.extend(batch[i + 1:])
                    return msg
            return None

        def last_texts() -> str:
            texts = [m.text for m in self.seen if m.get_type() == "STATUSTEXT"][-15:]
            return f"{what or 'a matching message'}; last texts: {texts}"

        return wait_until(matching, timeout_s, last_texts, poll_s=0.0)

    def wait_type(self, kind: str, timeout_s: float = 3.0,
                  pred: Callable[[Any], bool] | None = None) -> Any:
        return self.wait(lambda msg: msg.get_type() == kind and (pred is None or pred(msg)),
                         timeout_s, kind)

    def collect(self, duration_s: float, kinds: set[str] | None = None) -> list[Any]:
        out: list[Any] = []
        for left in for_duration(duration_s):
            out.extend(msg for msg in self.pump(min(left, 0.05))
                       if kinds is None or msg.get_type() in kinds)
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
