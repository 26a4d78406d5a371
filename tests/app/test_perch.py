"""The perching state machine, driven by events, time and force, without any I/O."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from payload_app.config import parse_config
from payload_app.perch import (
    AbortPerch,
    Hold,
    Limp,
    MoveTo,
    Observation,
    PerchMachine,
    PerchRejected,
    PerchSettings,
    PerchState,
    ReleasePerch,
    StartPerch,
    StateChanged,
    StatusText,
    Stow,
)

#: the product's defaults (the config's), with a shorter sequence for the tests
DEFAULTS = PerchSettings.from_config(parse_config({}))
S = replace(DEFAULTS, contact_threshold_n=0.3, contact_debounce_s=0.1,
            release_threshold_n=0.1, move_time_s=1.0, approach_timeout_s=5.0)


def of(outputs: list, kind: type) -> list:
    return [o for o in outputs if isinstance(o, kind)]


def run(m: PerchMachine, t0: float, t1: float, force: float, done: bool = False,
        dt: float = 0.02) -> tuple[float, list]:
    out: list = []
    t = t0
    while t < t1:
        out += m.update(t, Observation(force_n=force, motion_done=done))
        t += dt
    return t, out


def perched(m: PerchMachine) -> float:
    m.handle(StartPerch(), 0.0)
    m.update(1.0, Observation(0.0, motion_done=True))
    t, _ = run(m, 1.1, 1.4, 0.5)
    m.update(t, Observation(0.5, motion_done=True))
    assert m.state is PerchState.PERCHED
    return t


def releases_at(m: PerchMachine, at: float) -> None:
    """Perched until just before ``at``, releasing just after."""
    m.update(at - 0.1, Observation(0.5))
    assert m.state is PerchState.PERCHED
    m.update(at + 0.01, Observation(0.5))
    assert m.state is PerchState.RELEASE


def test_start_deploys_to_the_approach_configuration() -> None:
    m = PerchMachine(S)
    out = m.handle(StartPerch(approach_theta_rad=math.radians(30)), 0.0)
    assert m.state is PerchState.DEPLOY
    (move,) = of(out, MoveTo)
    assert move.theta_rad == pytest.approx(math.radians(30)) and move.duration_s == 1.0


def test_every_transition_reports_state_and_a_statustext() -> None:
    m = PerchMachine(S)
    out = m.handle(StartPerch(), 0.0)
    assert of(out, StateChanged)[0].new is PerchState.DEPLOY
    assert any("DEPLOY" in s.text for s in of(out, StatusText))
    assert all(len(s.text) <= 50 for s in of(out, StatusText))


def test_the_deployed_arm_approaches_compliantly() -> None:
    m = PerchMachine(S)
    m.handle(StartPerch(), 0.0)
    out = m.update(1.0, Observation(0.0, motion_done=True))
    assert m.state is PerchState.APPROACH
    assert of(out, Hold) == [Hold(compliant=True)]


def test_contact_needs_the_force_over_threshold_for_the_debounce_time() -> None:
    m = PerchMachine(S)
    m.handle(StartPerch(), 0.0)
    m.update(1.0, Observation(0.0, motion_done=True))
    run(m, 1.0, 1.06, 0.5)  # 60 ms over: not yet
    assert m.state is PerchState.APPROACH
    run(m, 1.06, 1.2, 0.1)  # drops: debounce restarts
    run(m, 1.2, 1.28, 0.5)
    assert m.state is PerchState.APPROACH
    _, out = run(m, 1.28, 1.45, 0.5)
    assert m.state is PerchState.CONTACT
    assert m.contact_force_n == pytest.approx(0.5)
    assert of(out, MoveTo)[0].theta_rad == pytest.approx(S.wrap_theta_rad)


def test_the_command_can_lower_the_contact_threshold() -> None:
    m = PerchMachine(S)
    m.handle(StartPerch(contact_threshold_n=0.1), 0.0)
    m.update(1.0, Observation(0.0, motion_done=True))
    run(m, 1.0, 1.3, 0.15)
    assert m.state is PerchState.CONTACT


def test_a_nan_parameter_means_the_configured_value() -> None:
    m = PerchMachine(S)
    m.handle(StartPerch(contact_threshold_n=math.nan, approach_theta_rad=math.nan), 0.0)
    assert m._threshold_n == S.contact_threshold_n
    assert m._theta_rad == S.approach_theta_rad


def test_an_invalid_force_never_counts_as_contact() -> None:
    m = PerchMachine(S)
    m.handle(StartPerch(), 0.0)
    m.update(1.0, Observation(0.0, motion_done=True))
    for i in range(20):
        m.update(1.0 + i * 0.02, Observation(5.0, force_valid=False))
    assert m.state is PerchState.APPROACH


def test_the_wrapped_arm_perches_and_holds() -> None:
    m = PerchMachine(S)
    t = perched(m)
    assert m.peak_force_n >= 0.5
    assert t > 1.0


def test_release_unwraps_then_stows_once_unloaded() -> None:
    m = PerchMachine(S)
    t = perched(m)
    out = m.handle(ReleasePerch(), t)
    assert m.state is PerchState.RELEASE and of(out, MoveTo)
    m.update(t + 1, Observation(0.3, motion_done=True))  # still loaded
    assert m.state is PerchState.RELEASE
    out = m.update(t + 1.1, Observation(0.05, motion_done=True))
    assert m.state is PerchState.STOW and of(out, Stow)
    m.update(t + 2.2, Observation(0.0, motion_done=True))
    assert m.state is PerchState.IDLE


def test_a_mission_hold_time_releases_by_itself_counted_from_the_start() -> None:
    m = PerchMachine(S)
    m.handle(StartPerch(hold_s=5.0), 0.0)
    m.update(1.0, Observation(0.0, motion_done=True))
    t, _ = run(m, 1.0, 1.2, 0.5)
    m.update(t, Observation(0.5, motion_done=True))
    assert m.state is PerchState.PERCHED
    releases_at(m, 5.0)


def test_the_configured_perched_timeout_counts_from_perched() -> None:
    m = PerchMachine(replace(DEFAULTS, perched_timeout_s=2.0, contact_debounce_s=0.0))
    releases_at(m, perched(m) + 2.0)


def test_no_contact_within_the_approach_timeout_aborts_and_stows() -> None:
    m = PerchMachine(S)
    m.handle(StartPerch(), 0.0)
    m.update(1.0, Observation(0.0, motion_done=True))
    out = m.update(6.1, Observation(0.0))
    assert m.state is PerchState.ABORT and of(out, Stow)
    m.update(7.5, Observation(0.0, motion_done=True))
    assert m.state is PerchState.IDLE


def test_a_deploy_that_never_finishes_aborts() -> None:
    m = PerchMachine(S)
    m.handle(StartPerch(), 0.0)
    m.update(S.deploy_timeout_s + 0.1, Observation(0.0))
    assert m.state is PerchState.ABORT


@pytest.mark.parametrize("state_after_start", ["DEPLOY", "APPROACH", "PERCHED"])
def test_abort_works_from_every_busy_state(state_after_start: str) -> None:
    m = PerchMachine(S)
    if state_after_start == "PERCHED":
        perched(m)
    else:
        m.handle(StartPerch(), 0.0)
        if state_after_start == "APPROACH":
            m.update(1.0, Observation(0.0, motion_done=True))
    out = m.handle(AbortPerch("operator"), 10.0)
    assert m.state is PerchState.ABORT and of(out, Stow)


def test_the_abort_action_can_be_limp_or_hold() -> None:
    m = PerchMachine(S)
    m.handle(StartPerch(), 0.0)
    out = m.handle(AbortPerch("x", action="limp"), 0.5)
    assert of(out, Limp) and m.state is PerchState.IDLE
    m.handle(StartPerch(), 1.0)
    out = m.handle(AbortPerch("x", action="hold"), 1.5)
    assert of(out, Hold) and m.state is PerchState.IDLE


def test_starting_twice_is_rejected() -> None:
    m = PerchMachine(S)
    m.handle(StartPerch(), 0.0)
    with pytest.raises(PerchRejected, match="already perching"):
        m.handle(StartPerch(), 0.1)


@pytest.mark.parametrize("running", ["APPROACH", "PERCHED"])
def test_a_mission_perch_item_joins_a_running_perch_and_sets_its_release(running: str) -> None:
    """The vehicle's own approach: a perch started on the way in (a DO item) is joined by the
    perch item reached at the perch point, which only sets when it releases."""
    m = PerchMachine(S)
    if running == "PERCHED":
        t = perched(m)
    else:
        m.handle(StartPerch(contact_threshold_n=0.4), 0.0)
        t = 1.0
        m.update(t, Observation(0.0, motion_done=True))
    assert m.state.name == running
    joined = t
    out = m.handle(StartPerch(contact_threshold_n=0.9, hold_s=3.0, source="item 6"), t)
    assert m.state.name == running and not of(out, MoveTo) and not of(out, StateChanged)
    assert "goes on" in of(out, StatusText)[0].text
    if running == "APPROACH":  # its own threshold, not the item's
        t, _ = run(m, t, t + 0.3, 0.5)
        assert m.state is PerchState.CONTACT
        m.update(t, Observation(0.5, motion_done=True))
    assert m.state is PerchState.PERCHED
    releases_at(m, joined + 3.0)


def test_a_start_without_a_mission_time_still_refuses_a_running_perch() -> None:
    m = PerchMachine(S)
    m.handle(StartPerch(), 0.0)
    with pytest.raises(PerchRejected, match="already perching"):
        m.handle(StartPerch(hold_s=None), 0.1)


def test_releasing_when_idle_is_rejected() -> None:
    with pytest.raises(PerchRejected, match="not perched"):
        PerchMachine(S).handle(ReleasePerch(), 0.0)


def test_an_approach_angle_beyond_theta_max_is_rejected() -> None:
    with pytest.raises(PerchRejected, match="approach theta"):
        PerchMachine(S).handle(StartPerch(approach_theta_rad=math.radians(120)), 0.0)


def test_a_frozen_machine_stops_its_timers_and_resumes_after_thaw() -> None:
    m = PerchMachine(S)
    m.handle(StartPerch(), 0.0)
    m.update(1.0, Observation(0.0, motion_done=True))
    m.freeze(2.0)
    assert m.update(100.0, Observation(5.0)) == []
    m.thaw(100.0)
    m.update(100.5, Observation(0.0))  # 1.5 s of approach time used, far below 5 s
    assert m.state is PerchState.APPROACH


def test_a_failsafe_abort_leaves_the_arm_to_the_failsafe() -> None:
    m = PerchMachine(S)
    m.handle(StartPerch(), 0.0)
    out = m.handle(AbortPerch("servo fault", action="none"), 0.5)
    assert not of(out, MoveTo) and not of(out, Stow) and not of(out, Limp)
    assert m.state is PerchState.IDLE


def test_settings_come_from_the_config() -> None:
    from payload_app.config import parse_config

    cfg = parse_config({"perch": {"approach_theta_deg": 30.0, "contact_threshold_n": 0.6}})
    s = PerchSettings.from_config(cfg)
    assert s.approach_theta_rad == pytest.approx(math.radians(30.0))
    assert s.contact_threshold_n == 0.6
