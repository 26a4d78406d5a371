"""Security: with signing on, unsigned, wrongly signed, replayed and foreign-sysid commands and
PARAM_SETs have no effect; the real commander keeps working; the key never leaks."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from sitl_tests.reliability.attacks import AttackResult, run_security_campaign


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Iterator[AttackResult]:
    yield run_security_campaign(rounds=20, workdir=tmp_path_factory.mktemp("rel-sec"))


def test_every_kind_of_attack_was_tried(campaign: AttackResult) -> None:
    assert len(campaign.attacks_sent) == 10
    assert all(n == 20 for n in campaign.attacks_sent.values())


def test_no_attack_reaches_the_arm_or_the_parameters(campaign: AttackResult) -> None:
    assert campaign.attacks_accepted == 0, campaign.notes


def test_every_attacking_command_is_denied_not_authorized(campaign: AttackResult) -> None:
    assert campaign.attacks_unanswered_or_not_denied == 0, campaign.notes


def test_the_signed_allowed_commander_is_obeyed(campaign: AttackResult) -> None:
    assert campaign.legit_accepted == campaign.legit_sent == 4


def test_a_forged_future_timestamp_does_not_lock_out_the_commander(
        campaign: AttackResult) -> None:
    assert campaign.legit_after_forged_timestamp


def test_the_key_never_appears_in_logs_statustext_tlog_or_reprs(campaign: AttackResult) -> None:
    assert campaign.key_leaks == []


def test_campaign_workdir_holds_the_tlog(tmp_path: Path) -> None:
    result = run_security_campaign(rounds=1, workdir=tmp_path)
    assert (tmp_path / "bridge.tlog").stat().st_size > 0  # the leak check had a tlog to read
    assert result.attacks_accepted == 0
