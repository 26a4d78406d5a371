"""Deadline-miss and jitter accounting for the service's periodic loops."""

from __future__ import annotations

import math
import queue
import threading
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class LoopReport:
    name: str
    period_s: float
    iterations: int
    deadline_misses: int
    jitter_p50_ms: float
    jitter_p99_ms: float
    jitter_max_ms: float
    busy_p99_ms: float

    def as_dict(self) -> dict[str, float | int | str]:
        return {
            "name": self.name,
            "period_ms": round(self.period_s * 1e3, 3),
            "iterations": self.iterations,
            "deadline_misses": self.deadline_misses,
            "jitter_p50_ms": round(self.jitter_p50_ms, 3),
            "jitter_p99_ms": round(self.jitter_p99_ms, 3),
            "jitter_max_ms": round(self.jitter_max_ms, 3),
            "busy_p99_ms": round(self.busy_p99_ms, 3),
        }


class LoopStats:
    """Per iteration: lateness of the start against its schedule (jitter) and the time spent.

    A deadline miss is an iteration that finished after the next one was due (start lateness +
    busy time > period), or a start later than one full period.
    """

    def __init__(self, name: str, period_s: float, window: int = 2048) -> None:
        self.name = name
        self.period_s = period_s
        self.iterations = 0
        self.deadline_misses = 0
        self._late: deque[float] = deque(maxlen=window)
        self._busy: deque[float] = deque(maxlen=window)
        self._max_late = 0.0
        self._lock = threading.Lock()

    def record(self, scheduled_s: float, started_s: float, finished_s: float) -> None:
        late = max(0.0, started_s - scheduled_s)
        busy = max(0.0, finished_s - started_s)
        with self._lock:
            self.iterations += 1
            self._late.append(late)
            self._busy.append(busy)
            self._max_late = max(self._max_late, late)
            if late + busy > self.period_s:
                self.deadline_misses += 1

    def report(self) -> LoopReport:
        with self._lock:
            late = sorted(self._late)
            busy = sorted(self._busy)
            return LoopReport(self.name, self.period_s, self.iterations, self.deadline_misses,
                              _pct(late, 50) * 1e3, _pct(late, 99) * 1e3, self._max_late * 1e3,
                              _pct(busy, 99) * 1e3)


class LatencyWindow:
    """The latencies (s) of the last ``window`` events (one writing thread; any reader), as
    ``{"n", "p50", "p99", "max"}`` in ms (``n``: all events noted)."""

    def __init__(self, window: int = 2048) -> None:
        self.n = 0
        self._values: deque[float] = deque(maxlen=window)
        self._lock = threading.Lock()

    def note(self, latency_s: float) -> None:
        with self._lock:
            self.n += 1
            self._values.append(latency_s)

    def summary_ms(self) -> dict[str, float | int]:
        with self._lock:
            values = sorted(self._values)
            n = self.n
        return {"n": n, "p50": round(_pct(values, 50) * 1e3, 3),
                "p99": round(_pct(values, 99) * 1e3, 3),
                "max": round((values[-1] if values else 0.0) * 1e3, 3)}


def _pct(values: list[float], p: float) -> float:
    if not values:
        return 0.0
    k = min(len(values) - 1, max(0, math.ceil(p / 100.0 * len(values)) - 1))
    return values[k]


class GapLog:
    """Gaps between samples, written by one loop and taken by another without a lost update.

    The producer calls :meth:`note` (any thread, any number of threads); the consumer calls
    :meth:`take_max`, which drains everything noted so far and returns its maximum (0.0 if
    nothing). A queue, not a shared float: with ``gap = max(gap, x)`` in one thread and
    ``gap = 0`` in another, a gap noted between the consumer's read and its reset is lost, and
    a stalled sensor could hide from the staleness failsafe.
    """

    def __init__(self) -> None:
        self._gaps: queue.SimpleQueue[float] = queue.SimpleQueue()

    def note(self, gap_s: float) -> None:
        self._gaps.put(gap_s)

    def drain(self) -> list[float]:
        """Every gap noted since the last drain, oldest first."""
        out: list[float] = []
        while True:
            try:
                out.append(self._gaps.get_nowait())
            except queue.Empty:
                return out

    def take_max(self) -> float:
        return max(self.drain(), default=0.0)
