"""The one way tests and benchmarks wait for something: poll a predicate until it holds or a
timeout passes, then fail saying what was awaited."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import TypeVar

T = TypeVar("T")


def wait_until(predicate: Callable[[], T], timeout_s: float, what: str | Callable[[], str], *,
               poll_s: float = 0.01) -> T:
    """The first truthy value ``predicate()`` returns within ``timeout_s``; it is asked once
    more when the time is up (a slow machine may have starved the loop). Else AssertionError
    "timed out after T s waiting for WHAT": ``what`` says what should have happened (a
    callable is asked only then, for what the test saw meanwhile). ``poll_s`` is the pause
    between two asks (0 for a predicate that blocks for a while itself)."""
    value = _first(predicate, timeout_s, poll_s)
    if value:
        return value
    said = what() if callable(what) else what
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {said}")


def seconds_until(predicate: Callable[[], object], timeout_s: float, *,
                  poll_s: float = 0.01) -> float | None:
    """The seconds until ``predicate()`` first holds (asked as :func:`wait_until` asks it),
    or None if it does not within ``timeout_s``: for a figure (how long a recovery took) or
    an outcome a campaign reports rather than asserts."""
    t0 = time.monotonic()
    return time.monotonic() - t0 if _first(predicate, timeout_s, poll_s) else None


def _first(predicate: Callable[[], T], timeout_s: float, poll_s: float) -> T | None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        if poll_s > 0:
            time.sleep(poll_s)
    return predicate() or None


def for_duration(duration_s: float) -> Iterator[float]:
    """Iterate until ``duration_s`` has passed, yielding the seconds left (each > 0): the
    bounded loop of a test that gathers or repeats something for a time."""
    deadline = time.monotonic() + duration_s
    while (left := deadline - time.monotonic()) > 0:
        yield left
