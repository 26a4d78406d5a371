"""The one wait of the tests and benchmarks (testsupport.wait), on the product's polling
(continuum_payload.waiting)."""

from __future__ import annotations

import itertools

import pytest

from continuum_payload import waiting
from testsupport.wait import for_duration, seconds_until, wait_until


def test_wait_until_returns_the_first_truthy_value() -> None:
    calls = itertools.count()
    assert wait_until(lambda: next(calls) >= 3 and "done", 5.0, "three calls",
                      poll_s=0.0) == "done"


def test_wait_until_asks_once_more_when_the_time_is_up() -> None:
    calls: list[int] = []
    assert wait_until(lambda: calls.append(1) or len(calls), 0.0, "one ask") == 1


def test_wait_until_fails_saying_what_it_waited_for() -> None:
    with pytest.raises(AssertionError, match=r"timed out after 0\.05 s waiting for the bar"):
        wait_until(lambda: None, 0.05, "the bar")


def test_a_failing_wait_asks_what_only_then() -> None:
    seen: list[str] = []

    def what() -> str:
        seen.append("asked")
        return "what it saw"

    assert wait_until(lambda: True, 1.0, what) is True and seen == []
    with pytest.raises(AssertionError, match="waiting for what it saw"):
        wait_until(lambda: 0, 0.02, what)
    assert seen == ["asked"]


def test_for_duration_ends_by_itself_with_time_left_each_round() -> None:
    left = list(for_duration(0.05))
    assert left and all(x > 0 for x in left)
    assert left == sorted(left, reverse=True)
    assert list(for_duration(0.0)) == []


def test_seconds_until_measures_the_wait_or_says_none() -> None:
    calls = itertools.count()
    took = seconds_until(lambda: next(calls) >= 3, 5.0, poll_s=0.0)
    assert took is not None and took >= 0.0
    asked: list[int] = []
    assert seconds_until(lambda: asked.append(1), 0.03) is None
    assert len(asked) >= 2  # in the time, and once more when it was up


def test_the_support_wait_polls_as_the_product_does() -> None:
    assert for_duration is waiting.for_duration
    assert waiting.first_within(lambda: 0, 0.02) is None  # the product's says None, not fails
    calls = itertools.count()
    assert waiting.first_within(lambda: next(calls) >= 2 and "held", 5.0, poll_s=0.0) == "held"
