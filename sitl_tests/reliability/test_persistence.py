"""Persistence: parameters, calibrations and the signing timestamp survive kill -9 at random
moments during writes — never a corrupt, half-written or mixed file."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from sitl_tests.reliability.persist_child import TARGETS, writer
from sitl_tests.reliability.persistence import (
    FILE_NAMES,
    LOAD_ERRORS,
    PersistenceResult,
    load_version,
    run_persistence_campaign,
)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Iterator[PersistenceResult]:
    yield run_persistence_campaign(160, workdir=tmp_path_factory.mktemp("rel-persist"))


def test_every_target_was_killed_many_times(campaign: PersistenceResult) -> None:
    assert campaign.trials == 160
    assert set(campaign.by_target) == set(TARGETS)


def test_some_kills_landed_inside_a_write(campaign: PersistenceResult) -> None:
    assert campaign.kills_during_write > 0  # otherwise the campaign proves nothing


def test_no_file_is_ever_corrupt_after_a_kill(campaign: PersistenceResult) -> None:
    assert campaign.corruptions == 0, campaign.notes


def test_no_acknowledged_write_is_lost(campaign: PersistenceResult) -> None:
    assert campaign.lost_acknowledged_writes == 0, campaign.notes


@pytest.mark.parametrize("target", TARGETS)
def test_the_validator_rejects_a_half_written_file(tmp_path: Path, target: str) -> None:
    path = tmp_path / FILE_NAMES[target]
    writer(target, path)(7)
    assert load_version(target, path) == 7
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(LOAD_ERRORS):
        load_version(target, path)
