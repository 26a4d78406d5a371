"""A failure the service goes on after is never silent (issue 18 §4): a safe-stop step that
fails is logged naming the step, and the next steps still run; a sample-log write that fails
is logged once for a run of failures, and the rest are counted. The service runs the demo's
emulated config against the mocked autopilot, in process; faults are injected into the
service's own parts."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import pytest

from arm.servo_bus import ServoCommError
from payload_app.cmd_demo import demo_config
from payload_app.runtime import PayloadService
from testsupport.in_process import running_service
from testsupport.wait import wait_until


@pytest.fixture
def service(tmp_path: Path) -> Iterator[PayloadService]:
    """A ready service; the test stops it (stop() is idempotent: stopped again at the end)."""
    with running_service(demo_config(str(tmp_path)), gcs=(), ready_timeout_s=20.0,
                         nav_leg_s=0.5) as running:
        yield running.service


def servo_silent(what: str) -> object:
    def fail(*_args: object, **_kwargs: object) -> object:
        raise ServoCommError(2, f"servo 2: {what} failed: no status packet (injected)")
    return fail


def warnings_of(caplog: pytest.LogCaptureFixture) -> list[logging.LogRecord]:
    return [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_a_stop_whose_stow_and_torque_off_fail_logs_each_step_and_still_closes_the_bus(
        service: PayloadService, monkeypatch: pytest.MonkeyPatch,
        caplog: pytest.LogCaptureFixture) -> None:
    assert service.cfg.failsafe.shutdown_action == "stow"
    controller, opened = service.controller, service._opened_bus
    assert controller is not None and opened is not None
    monkeypatch.setattr(controller, "stow", servo_silent("stow"))
    monkeypatch.setattr(controller, "limp", servo_silent("torque off"))
    caplog.set_level(logging.WARNING)
    service.stop()
    lines = {r.getMessage(): r for r in warnings_of(caplog)}
    stow = next(r for m, r in lines.items() if m.startswith("stow on shutdown failed"))
    torque = next(r for m, r in lines.items() if m.startswith("torque off on shutdown failed"))
    assert "ServoCommError: servo 2: stow failed" in stow.getMessage()
    assert "ServoCommError: servo 2: torque off failed" in torque.getMessage()
    assert stow.exc_info is not None and torque.exc_info is not None  # with the traceback
    assert not opened.bus.started  # the steps after them ran


def test_failing_sample_log_writes_are_logged_once_and_counted(
        service: PayloadService, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING)
    assert service.logs.samples is not None
    service.logs.samples.close()  # every write from now on raises (as on a lost disk)
    wait_until(lambda: service.run_summary()["log_write_errors"] >= 20, 10.0,
               "20 failed log writes")
    failed = [r for r in warnings_of(caplog) if "sample log write failed" in r.getMessage()]
    assert len(failed) == 1, [r.getMessage() for r in failed]
    assert failed[0].levelno == logging.ERROR and failed[0].exc_info is not None
    assert "closed" in failed[0].getMessage()  # "log samples is closed" (or, racing the
    # writer thread, the file object's "I/O operation on closed file")
