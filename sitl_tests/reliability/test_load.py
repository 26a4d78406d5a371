"""Load on the real service: a COMMAND_LONG flood of mixed valid and invalid commands from the
GCS through the mocked autopilot (aimed at 500/s here, 1,000/s in
``benchmarks/reliability.py``, where the rate reached is a figure, not an assert) and a
parameter request storm while the arm moves — the control loop keeps running, telemetry
continues, every command the service received is answered, any loss is one the kernel counted,
no failsafe outlasts the flood, and malformed commands are refused and move nothing."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from sitl_tests.reliability.load import MALFORMED, LoadResult, run_load
from sitl_tests.reliability.rig import RigOptions


@pytest.fixture(scope="module")
def load() -> Iterator[LoadResult]:
    yield run_load(duration_s=4.0, rate_hz=500.0, options=RigOptions.for_tests())


def test_every_command_the_app_received_gets_its_ack(load: LoadResult) -> None:
    assert load.app_received > 0
    assert load.app_answered == load.app_received


def test_a_command_is_lost_only_where_the_kernel_says_it_dropped_one(load: LoadResult) -> None:
    # on a busy machine a full socket buffer drops datagrams before any code reads them; the
    # kernel counts them per socket, and those are the only losses allowed
    assert load.commands_sent - load.app_received <= load.app_kernel_drops
    assert load.unanswered <= (load.commands_sent - load.app_received) + load.peer_kernel_drops


def test_every_parameter_request_is_answered(load: LoadResult) -> None:
    # a dropped PARAM_REQUEST_LIST loses a whole table of answers, a dropped answer one
    lost = load.param_names * load.app_kernel_drops + load.peer_kernel_drops
    assert load.param_values + lost >= load.param_requests


# Timing figures (deadline-miss fraction, telemetry gaps) go to docs/reliability.md, not into
# asserts: the machine running the suite may be busy. These tests check the loops kept going.
def test_the_control_loop_keeps_running(load: LoadResult) -> None:
    # every second of the flood had control ticks: the loop never stalled (its rate under a
    # CPU hog, 40 of 100 Hz in one run, is a figure: deadline_miss_fraction)
    assert load.control_ticks_each_s, "the flood lasted less than a second"
    assert min(load.control_ticks_each_s) > 0, load.control_ticks_each_s


def test_telemetry_continues(load: LoadResult) -> None:
    assert load.force_msgs >= 5 * load.duration_s  # DEBUG_VECT at 10 Hz + the requested ones
    assert load.heartbeat_max_gap_s < load.duration_s


def test_the_arm_moves_and_the_service_recovers_from_the_flood(load: LoadResult) -> None:
    # a failsafe during the flood is a figure (on a starved machine the heartbeats queue
    # behind the flood past the timeout: failsafes_raised); afterwards none may stay active
    assert load.arm_commands_executed > 0
    assert load.failsafe_after == "", (load.failsafes_raised, load.failsafe_after)


def test_every_malformed_command_is_answered_refused_and_moves_nothing(load: LoadResult
                                                                        ) -> None:
    assert load.malformed_sent == len(MALFORMED)
    assert load.malformed_unanswered == 0, load.notes
    assert load.malformed_not_denied == 0, load.notes
    assert load.malformed_moved == 0, load.notes
