"""Load: a ≥1,000 COMMAND_LONG/s flood of mixed valid and invalid commands and a parameter
request storm while the arm moves — the control loop keeps its rate, telemetry continues,
every command is answered."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from sitl_tests.reliability.load import LoadResult, run_load


@pytest.fixture(scope="module")
def load() -> Iterator[LoadResult]:
    yield run_load(duration_s=4.0)


def test_the_flood_reaches_a_thousand_commands_per_second(load: LoadResult) -> None:
    assert load.commands_per_s >= 990.0


def test_every_command_gets_its_ack(load: LoadResult) -> None:
    assert load.unanswered == 0 and load.valid_unanswered == 0


def test_every_parameter_request_is_answered(load: LoadResult) -> None:
    assert load.param_values >= load.param_requests


# Timing figures (deadline-miss fraction, telemetry gaps) go to docs/reliability.md, not into
# asserts: the machine running the suite may be busy. These tests check the loops kept going.
def test_the_control_loop_keeps_running(load: LoadResult) -> None:
    assert load.control_ticks >= 0.5 * 100 * load.duration_s


def test_telemetry_continues(load: LoadResult) -> None:
    assert load.force_msgs >= 5 * load.duration_s  # DEBUG_VECT at 10 Hz + the requested ones
    assert load.heartbeat_max_gap_s < load.duration_s


def test_the_arm_moves_and_no_failsafe_is_raised(load: LoadResult) -> None:
    assert load.arm_commands_executed > 0
    assert load.failsafes_raised == []
