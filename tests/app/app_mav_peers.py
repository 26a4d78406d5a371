"""Plain pymavlink peers (a GCS, a companion) for talking to the mocked autopilot."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil


def peer(url: str, sysid: int, compid: int) -> Any:
    return mavutil.mavlink_connection(
        url, source_system=sysid, source_component=compid, dialect="ardupilotmega"
    )


def recv_until(
    conn: Any, mtype: str | list[str], timeout_s: float,
    pred: Callable[[Any], bool] = lambda m: True,
) -> Any:
    """First message of ``mtype`` satisfying ``pred`` within the timeout, else None."""
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        m = conn.recv_match(type=mtype, blocking=True, timeout=min(left, 0.1))
        if m is not None and pred(m):
            return m
    return None


def collect(conn: Any, duration_s: float, mtype: str | list[str] | None = None) -> list[Any]:
    out = []
    deadline = time.monotonic() + duration_s
    while (left := deadline - time.monotonic()) > 0:
        m = conn.recv_match(type=mtype, blocking=True, timeout=min(left, 0.05))
        if m is not None and m.get_type() != "BAD_DATA":
            out.append(m)
    return out
