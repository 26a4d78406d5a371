"""The one way tests and benchmarks wait for something: poll a predicate until it holds or a
timeout passes, then fail saying what was awaited. The polling is the product's own
(:mod:`continuum_payload.waiting`); this adds the test's failure message and timing."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

from continuum_payload.waiting import first_within, for_duration

__all__ = ["for_duration", "seconds_until", "wait_until"]

T = TypeVar("T")


def wait_until(predicate: Callable[[], T], timeout_s: float, what: str | Callable[[], str], *,
               poll_s: float = 0.01) -> T:
    """The first truthy value ``predicate()`` returns within ``timeout_s``; it is asked once
    more when the time is up (a slow machine may have starved the loop). Else AssertionError
    "timed out after T s waiting for WHAT": ``what`` says what should have happened (a
    callable is asked only then, for what the test saw meanwhile). ``poll_s`` is the pause
    between two asks (0 for a predicate that blocks for a while itself)."""
    value = first_within(predicate, timeout_s, poll_s=poll_s)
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
    return time.monotonic() - t0 if first_within(predicate, timeout_s, poll_s=poll_s) else None
