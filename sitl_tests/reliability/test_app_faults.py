"""Faults on the real app process (``continuum-payload run`` against the mocked autopilot),
observed from outside: each reaches its safe state, recovers without a restart and is in the
logs; SIGTERM stops cleanly; kill -9 during parameter sets leaves a whole parameter file."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from sitl_tests.reliability.app_faults import AppFaultRecord, AppKillResult, run_app_campaign


@pytest.fixture(scope="module")
def campaign() -> Iterator[tuple[dict[str, AppFaultRecord], list[AppFaultRecord],
                                 AppKillResult]]:
    records, kill = run_app_campaign(full=False, kill_trials=2)
    yield {r.name: r for r in records}, records, kill


FAULTS = ["autopilot heartbeats stop (app process)",
          "IMU port vanishes 6 s → returns 9 s (app process)",
          "servo 2 silent 14 s → 17 s (app process)"]
GCS_LOSS = "GCS heartbeat loss while in control (app process)"
@pytest.mark.parametrize("name", [*FAULTS, GCS_LOSS])
def test_app_fault_reaches_its_safe_state(campaign: tuple, name: str) -> None:
    r = campaign[0][name]
    assert r.raised and r.safe_seen, r.notes


@pytest.mark.parametrize("name", [*FAULTS, GCS_LOSS])
def test_app_fault_recovers_without_restart(campaign: tuple, name: str) -> None:
    r = campaign[0][name]
    assert r.recovered, r.notes


@pytest.mark.parametrize("name", FAULTS)
def test_app_fault_raise_and_clear_are_reported(campaign: tuple, name: str) -> None:
    assert campaign[0][name].logged, campaign[0][name].notes


def test_one_tcp_reset_reconnects_without_a_failsafe(campaign: tuple) -> None:
    r = campaign[0]["one TCP reset of the companion link (app process)"]
    assert r.recovered and not r.raised, r.notes


def test_sigterm_stops_cleanly_with_readable_logs_every_time(campaign: tuple) -> None:
    stops = [r for r in campaign[1] if r.cause == "shutdown"]
    assert len(stops) == 2
    for r in stops:
        assert r.recovered and r.logged, r.notes


def test_kill9_during_param_sets_leaves_a_whole_parameter_file(campaign: tuple) -> None:
    kill = campaign[2]
    assert kill.trials == 2
    assert kill.corruptions == 0, kill.notes
    assert kill.restarts_ok == 1, kill.notes
