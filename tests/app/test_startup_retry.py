"""Which start-up failures are tried again (issue 18 §4): an init error (a bad setting, the
wrong servo model) fails at once, since the same step fails the same way; an operation error
(a servo that missed its PING, a request outside the workspace) is retried. Before the error
tree, every ``ArmError`` was a ``ValueError`` and so taken for a config error."""

from __future__ import annotations

import logging
from collections.abc import Callable

import pytest

from arm.errors import OutOfWorkspaceError
from arm.servo_bus import ServoConfigError, ServoNotFoundError
from continuum_payload.errors import PayloadInitError, PayloadOperationError
from payload_app.assembly import StartupError
from payload_app.startup import retry_startup


class Step:
    """A start-up step that raises the given errors in turn, then returns "up"."""

    def __init__(self, *errors: Exception) -> None:
        self.errors = list(errors)
        self.calls = 0
        self.undos = 0

    def __call__(self) -> str:
        self.calls += 1
        if self.errors:
            raise self.errors.pop(0)
        return "up"

    def undo(self) -> None:
        self.undos += 1


def bring_up(step: Step) -> Callable[[], str]:
    return lambda: retry_startup("servos", step, retry_delay_s=0.0, undo=step.undo)


def test_a_workspace_error_during_bring_up_is_retried_not_taken_for_a_config_error(
        caplog: pytest.LogCaptureFixture) -> None:
    error = OutOfWorkspaceError("θ = 200° is beyond arm.theta_max_deg (120°)")
    assert isinstance(error, ValueError)  # as it always was
    assert isinstance(error, PayloadOperationError) and not isinstance(error, PayloadInitError)
    step = Step(error)
    caplog.set_level(logging.WARNING)
    assert bring_up(step)() == "up"
    assert (step.calls, step.undos) == (2, 1)
    assert any("beyond arm.theta_max_deg" in r.getMessage() and "retrying (1/3)"
               in r.getMessage() for r in caplog.records)


def test_servos_that_miss_their_ping_are_tried_three_times_in_all() -> None:
    step = Step(*[ServoNotFoundError([3], "servo 3 did not answer PING")] * 3)
    with pytest.raises(StartupError, match="servos: servo 3 did not answer PING"):
        bring_up(step)()
    assert (step.calls, step.undos) == (3, 3)


def test_a_bad_servo_setting_fails_at_once() -> None:
    step = Step(ServoConfigError("servos.baud 57601 is not a rate the Dynamixel SDK can set"))
    with pytest.raises(StartupError, match=r"servos: servos\.baud 57601"):
        bring_up(step)()
    assert (step.calls, step.undos) == (1, 1)
