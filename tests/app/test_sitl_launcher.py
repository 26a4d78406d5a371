"""The SITL launcher's instance range (payload_app.sitl): what a process may take."""

from __future__ import annotations

import pytest

from payload_app.sitl import INSTANCES_ENV, SitlError, instance_range


def test_all_ten_instances_unless_told(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(INSTANCES_ENV, raising=False)
    assert instance_range() == range(10)


def test_a_range_is_inclusive(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(INSTANCES_ENV, "5-9")
    assert list(instance_range()) == [5, 6, 7, 8, 9]


@pytest.mark.parametrize("spec", ["five", "9-5", "-1-3", "3"])
def test_a_bad_range_says_how_to_write_one(monkeypatch: pytest.MonkeyPatch, spec: str) -> None:
    monkeypatch.setenv(INSTANCES_ENV, spec)
    with pytest.raises(SitlError, match=INSTANCES_ENV):
        instance_range()
