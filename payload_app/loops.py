"""The service's two loops, as drivers that know nothing of the service: the **IMU loop**
(woken by the IMU's bytes, one step per sample) and the **supervisor loop** (a fixed period).

Change how a loop waits, times its iterations or flushes the logs here; what a sample or a
supervisor tick *does* is the step the service hands in (:meth:`PayloadService._process_sample`,
:meth:`PayloadService._supervise`). Both return when ``stop`` is set; an exception in a step
ends the loop's thread (the service's thread guard restarts it).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any, Protocol

from continuum_payload.errors import FailureTally
from estimation.imu import ImuSource
from payload_app.loop_stats import LoopStats

log = logging.getLogger("payload_app")


class Flushable(Protocol):
    def flush(self) -> None: ...


def run_imu_loop(imu: ImuSource, step: Callable[[Any], None], *, stop: threading.Event,
                 stats: LoopStats, clock: Callable[[], float], say: Callable[[str], None],
                 flush_every_s: float, logs: Callable[[], Iterable[Flushable | None]],
                 flushes: FailureTally) -> None:
    """Read ``imu`` (the read waits for its bytes: no poll period, a sample is stepped as it
    arrives), ``step`` each sample, record it in ``stats`` against the sample's own time
    (samples arrive every period; a late one counts from when it was due), say the source's
    events (``"IMU: ..."``), and flush ``logs`` every ``flush_every_s`` (failures counted in
    ``flushes``)."""
    next_flush = clock() + flush_every_s
    expected = stats.period_s
    last_t: float | None = None
    while not stop.is_set():
        try:
            samples = imu.read(timeout_s=0.05)
        except Exception as exc:  # a source must not kill the loop
            log.warning("imu read failed: %s", exc)
            time.sleep(0.05)
            continue
        for ev in imu.drain_events():
            say(f"IMU: {ev}"[:50])
        for sample in samples:
            started = clock()
            step(sample)
            done = clock()
            sched = sample.t_host_s if last_t is None else max(sample.t_host_s,
                                                               last_t + expected)
            stats.record(min(sched, started), started, done)
            last_t = sample.t_host_s
        now = clock()
        if now >= next_flush:
            next_flush = now + flush_every_s
            for f in logs():
                if f is not None:
                    flushes.call(f.flush)


def run_periodic_loop(step: Callable[[], None], *, stop: threading.Event, stats: LoopStats,
                      clock: Callable[[], float]) -> None:
    """``step`` every ``stats.period_s`` on a fixed schedule (a late step does not shift the
    next one; far behind, more than a period, the schedule restarts from now rather than
    bursting), until ``stop`` is set."""
    period = stats.period_s
    next_t = clock()
    while not stop.is_set():
        started = clock()
        step()
        done = clock()
        stats.record(next_t, started, done)
        next_t += period
        if done - next_t > period:
            next_t = done  # far behind: resynchronise rather than burst
        delay = next_t - clock()
        if delay > 0:
            stop.wait(delay)
