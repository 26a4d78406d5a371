"""The service's thread contract (payload_app.runtime's docstring): one owner per piece of
state, readers take published snapshots, and no update between loops is lost."""

from __future__ import annotations

import random
import threading

from payload_app.loop_stats import GapLog

PRODUCERS = 8
NOTES_EACH = 4000


def test_gaps_noted_by_many_threads_while_another_drains_are_all_taken() -> None:
    gaps = GapLog()
    taken: list[float] = []
    done = threading.Event()

    def produce(k: int) -> None:
        rng = random.Random(k)
        for i in range(NOTES_EACH):
            gaps.note(k * NOTES_EACH + i)
            if rng.random() < 0.05:  # injected delays: give the consumer a chance in between
                threading.Event().wait(rng.random() * 1e-4)

    def consume() -> None:
        rng = random.Random(99)
        while not done.is_set():
            taken.extend(gaps.drain())
            threading.Event().wait(rng.random() * 2e-4)

    consumer = threading.Thread(target=consume)
    producers = [threading.Thread(target=produce, args=(k,)) for k in range(PRODUCERS)]
    consumer.start()
    for t in producers:
        t.start()
    for t in producers:
        t.join(60.0)
    done.set()
    consumer.join(60.0)
    taken.extend(gaps.drain())
    assert sorted(taken) == list(range(PRODUCERS * NOTES_EACH))  # none lost, none twice


def test_take_max_is_the_worst_gap_since_the_last_take() -> None:
    gaps = GapLog()
    assert gaps.take_max() == 0.0
    for g in (0.01, 0.9, 0.02):
        gaps.note(g)
    assert gaps.take_max() == 0.9
    assert gaps.take_max() == 0.0
