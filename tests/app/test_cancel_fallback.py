"""A cancel that ArduPilot does not carry (it drops COMMAND_CANCEL, and so does the mocked
autopilot) falls back to the payload's own perch abort, so the user's ``perch.abort_action``
decides what the arm does: here ``hold``, where the ground tools used to send ARM_MODE stow
whatever the payload was configured to do. The service in this process against the mocked
autopilot, :class:`~payload_app.client.PayloadClient` on its GCS link."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from arm.controller import Mode
from mavlink_bridge.api import CommandResult
from mavlink_bridge.commands import CMD_ARM_PERCH
from payload_app.client import PayloadClient
from payload_app.cmd_demo import DEMO_CONFIG
from payload_app.config import parse_config
from payload_app.ground_protocol import CommandCancelledError, CommandError
from payload_app.perch import PerchState
from payload_app.runtime import PayloadService
from testsupport.in_process import running_service
from testsupport.wait import wait_until

SAME_IDS = {"source_system": 254, "source_component": 190}


@pytest.fixture
def service(tmp_path: Path) -> Iterator[tuple[PayloadService, str]]:
    data = {k: dict(v) for k, v in DEMO_CONFIG.items()}
    data["log"]["directory"] = str(tmp_path)
    data["perch"]["abort_action"] = "hold"
    with running_service(parse_config(data), tolerate_load=True) as running:
        yield running.service, f"udpout:127.0.0.1:{running.autopilot.link_port('gcs')}"


def _perch_in_thread(client: PayloadClient, outcome: list[object]) -> threading.Thread:
    def perch() -> None:
        try:
            outcome.append(client.perch(40.0, 30.0, 0.0))  # far above the bar: never perches
        except CommandError as exc:
            outcome.append(exc)

    t = threading.Thread(target=perch, daemon=True)
    t.start()
    return t


def _held_not_stowed(service: PayloadService) -> None:
    wait_until(lambda: service.perch.state is PerchState.IDLE, 10.0,
               lambda: f"the perch IDLE (it is {service.perch.state.name})")
    mode, psi_ref = service.controller.reference()
    assert mode is Mode.HOLD, mode  # held where it was (abort_action hold), not stowing
    assert psi_ref[0] > 0.05, psi_ref  # not the stow pose (θ ≈ 0)


@pytest.mark.parametrize("same_client", [True, False], ids=["same-client", "another-client"])
def test_a_perch_cancel_without_cancelled_aborts_with_the_payloads_abort_action(
        service: tuple[PayloadService, str], same_client: bool) -> None:
    """Also when the cancel comes from another client with the same ids (`gcs cancel` in a
    second terminal): the waiting perch ends CANCELLED, not "perched" on the abort's ACK."""
    svc, url = service
    with PayloadClient(url, **SAME_IDS) as waiter:
        waiter.connect(timeout_s=15.0)
        outcome: list[object] = []
        t = _perch_in_thread(waiter, outcome)
        # (or the command to end: a refused perch says why, instead of a 30 s wait)
        wait_until(lambda: svc.perch.state in (PerchState.DEPLOY, PerchState.APPROACH)
                   or bool(outcome), 30.0,
                   lambda: f"the perch to start (it is {svc.perch.state.name})")
        assert not outcome, f"the perch ended before it was cancelled: {outcome}"
        if same_client:
            report = waiter.cancel(CMD_ARM_PERCH)
        else:
            with PayloadClient(url, **SAME_IDS) as canceller:
                canceller.connect(timeout_s=15.0)
                report = canceller.cancel(CMD_ARM_PERCH)
        t.join(30.0)
        assert not t.is_alive(), "the perch command never ended"
    assert report.confirmed == (), report  # the mock dropped COMMAND_CANCEL, as ArduPilot does
    assert report.fallbacks == ("ARM_PERCH abort: ACCEPTED",), report
    assert outcome and isinstance(outcome[0], CommandCancelledError), outcome
    assert outcome[0].result is CommandResult.CANCELLED
    _held_not_stowed(svc)
