"""The one way the product waits by polling: a bounded loop over a duration, or a predicate
asked until it holds or the time is up. The tests' ``testsupport.wait`` builds on these (and
adds its failure messages); waits on a condition variable or a select keep their own loop."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import TypeVar

T = TypeVar("T")


def for_duration(duration_s: float) -> Iterator[float]:
    """Iterate until ``duration_s`` has passed, yielding the seconds left (each > 0): the
    bounded loop that gathers or repeats something for a time (none at all for
    ``duration_s`` <= 0; ``math.inf`` runs until the caller breaks)."""
    deadline = time.monotonic() + duration_s
    while (left := deadline - time.monotonic()) > 0:
        yield left


def first_within(predicate: Callable[[], T], timeout_s: float, *,
                 poll_s: float = 0.01) -> T | None:
    """The first truthy value ``predicate()`` returns within ``timeout_s``, asked once more
    when the time is up (a busy machine may have starved the loop); None if it never held.
    ``poll_s`` is the pause between two asks (0 for a predicate that blocks a while itself)."""
    for _ in for_duration(timeout_s):
        value = predicate()
        if value:
            return value
        if poll_s > 0:
            time.sleep(poll_s)
    return predicate() or None
