"""Load: a COMMAND_LONG flood of mixed valid and invalid commands (aimed at 1,000/s; the rate
reached is a figure of ``benchmarks/reliability.py``, not an assert) and a parameter request
storm while the arm moves — the control loop keeps running, telemetry continues, every command
the app received is answered, and any loss is one the kernel counted."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from sitl_tests.reliability.load import LoadResult, run_load
from sitl_tests.reliability.rig import TEST_IMU_STALE_S, TEST_SERVO_DROP_AFTER_FAILURES


@pytest.fixture(scope="module")
def load() -> Iterator[LoadResult]:
    yield run_load(duration_s=4.0, imu_stale_s=TEST_IMU_STALE_S,
                   servo_drop_after_failures=TEST_SERVO_DROP_AFTER_FAILURES)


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


def test_the_arm_moves_and_no_failsafe_is_raised(load: LoadResult) -> None:
    assert load.arm_commands_executed > 0
    assert load.failsafes_raised == []
