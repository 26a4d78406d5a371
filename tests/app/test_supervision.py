"""Supervision (payload_app.supervision) on its own: what the arm does when a failsafe is
raised and cleared, the thread rule's failsafe, the hold on GCS loss. A stand-in controller,
no service, no sockets."""

from __future__ import annotations

import logging
from types import SimpleNamespace
from typing import Any

import pytest

from arm.servo_bus import ServoBusError
from mavlink_bridge.api import CommandResult
from payload_app.cmd_demo import demo_config
from payload_app.failsafe import Cause, FailsafeManager, FailsafeSettings
from payload_app.supervision import Supervision
from payload_app.thread_guard import ThreadFault
from tests.app.arm_fakes import Controller, Reporter, actions


def supervision(tmp_path: Any) -> tuple[Supervision, Controller, list[str], list[str]]:
    acts, ctl, said, _sim = actions(tmp_path)
    events: list[str] = []
    sup = Supervision(
        FailsafeManager(FailsafeSettings.from_config(demo_config(str(tmp_path)))), acts.perch, acts,
        controller=lambda: ctl,  # type: ignore[arg-type,return-value]
        restart_estimate=lambda: events.append("estimate restarted"),
        say=lambda text, _sev: said.append(text), servo_fault_after_failures=3,
        connection="udpout:127.0.0.1:14560", link_timeout_s=5.0)
    return sup, ctl, said, events


def test_a_hold_cancels_the_commanded_move_and_freezes_the_arm(tmp_path) -> None:
    sup, ctl, _said, _events = supervision(tmp_path)
    reporter = Reporter()
    sup.actions.start_motion_action(reporter, 1)  # type: ignore[arg-type]
    sup.apply_action("hold", 1.0)
    assert reporter.result == (CommandResult.CANCELLED, "failsafe")
    assert ctl.calls[-1][0] == "hold"


def test_recovering_from_limp_restarts_the_estimate_and_straightens_the_arm(tmp_path) -> None:
    sup, ctl, _said, events = supervision(tmp_path)
    sup.apply_action("limp", 1.0)
    sup.action = "limp"
    assert ctl.calls[-1][0] == "limp"
    sup.apply_action(None, 2.0)
    assert events == ["estimate restarted"] and ctl.calls[-1][0] == "stow"


def test_a_failed_recovery_stow_says_what_failed_in_full_and_goes_limp(tmp_path) -> None:
    sup, ctl, said, _events = supervision(tmp_path)
    sup.apply_action("limp", 1.0)
    sup.action = "limp"

    def stow_fails(_t: float | None = None) -> None:
        raise ServoBusError("servo 2 does not answer (timeout after 3 tries): check its wiring")

    ctl.stow = stow_fails  # type: ignore[method-assign]
    sup.apply_action(None, 2.0)
    assert said[-1] == ("Recovery from limp: stow failed, arm limp: servo 2 does not answer "
                        "(timeout after 3 tries): check its wiring")
    assert ctl.calls[-1][0] == "limp"


def test_a_dead_thread_raises_the_internal_fault_failsafe_once(tmp_path) -> None:
    sup, ctl, said, _events = supervision(tmp_path)
    fault = ThreadFault("imu-loop", "ValueError: boom", "", restarted=True)
    sup.on_thread_fault(fault, 3.0)
    assert Cause.INTERNAL_FAULT in sup.failsafe.active and sup.action == "hold"
    assert said[0].startswith("imu-loop died, restarted") and ctl.calls[-1][0] == "hold"
    n = len(ctl.calls)
    sup.on_thread_fault(fault, 3.5)  # already active: no second action
    assert len(ctl.calls) == n


def test_gcs_loss_holds_only_a_move_whose_commander_is_silent(tmp_path) -> None:
    sup, ctl, _said, _events = supervision(tmp_path)
    assert sup.hold_commanded_motion("GCS link lost", lambda _s: True) is None  # no move
    reporter = Reporter()
    sup.actions.start_motion_action(reporter, 1)  # type: ignore[arg-type]
    assert sup.hold_commanded_motion("GCS link lost", lambda _s: False) is False
    assert reporter.result is None
    assert sup.hold_commanded_motion("GCS link lost", lambda _s: True) is True
    assert ctl.calls[-1][0] == "hold"
    assert reporter.result == (CommandResult.CANCELLED, "GCS link lost")


def test_an_autopilot_never_heard_is_said_once(tmp_path, caplog: pytest.LogCaptureFixture
                                                ) -> None:
    sup, _ctl, _said, _events = supervision(tmp_path)
    sup.link_started_s = 0.0
    st = SimpleNamespace(connected=True, autopilot_up=False, last_error="")
    with caplog.at_level(logging.INFO, logger="payload_app"):
        for t in (1.0, 6.0, 7.0):
            sup.watch_link(t, st)  # type: ignore[arg-type]
    said = [r.getMessage() for r in caplog.records]
    assert sum("no autopilot heard" in m for m in said) == 1
    assert sum("link udpout:127.0.0.1:14560 open" in m for m in said) == 1
