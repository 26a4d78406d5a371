"""The failsafe manager: each cause raises its configured action and clears by itself."""

from __future__ import annotations

import pytest

from arm.servo_bus import ServoHealth
from payload_app.failsafe import (
    MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL,
    MAV_STATE_EMERGENCY,
    Cause,
    FailsafeCleared,
    FailsafeManager,
    FailsafeRaised,
    FailsafeSettings,
    HealthInputs,
    servo_fault,
)

S = FailsafeSettings(recovery_s=1.0)


def healthy(t: float, **kw: object) -> HealthInputs:
    base = dict(now_s=t, autopilot_age_s=0.1, imu_age_s=0.01, estimate_invalid_s=0.0,
                force_n=0.2, servo_fault=None)
    base.update(kw)
    return HealthInputs(**base)  # type: ignore[arg-type]


def test_healthy_inputs_raise_nothing_and_report_active() -> None:
    m = FailsafeManager(S)
    assert m.update(healthy(0.0)) == []
    assert m.action is None and m.system_status == MAV_STATE_ACTIVE


@pytest.mark.parametrize(("cause", "bad", "action"), [
    (Cause.HEARTBEAT_LOST, {"autopilot_age_s": 3.5}, "hold"),
    (Cause.IMU_STALE, {"imu_age_s": 0.6}, "hold"),
    (Cause.SERVO_FAULT, {"servo_fault": "servo 2: overload"}, "limp"),
    (Cause.ESTIMATOR_INVALID, {"estimate_invalid_s": 1.5}, "hold"),
])
def test_each_cause_raises_its_configured_action(cause: Cause, bad: dict, action: str) -> None:
    m = FailsafeManager(S)
    (ev,) = m.update(healthy(0.0, **bad))
    assert isinstance(ev, FailsafeRaised) and ev.cause is cause and ev.action == action
    assert m.action == action and m.system_status == MAV_STATE_EMERGENCY
    assert len(ev.text) <= 50


def test_a_failsafe_clears_after_the_cause_is_gone_for_the_recovery_time() -> None:
    m = FailsafeManager(S)
    m.update(healthy(0.0, imu_age_s=1.0))
    assert m.update(healthy(0.5)) == []
    assert m.system_status == MAV_STATE_EMERGENCY
    (ev,) = m.update(healthy(1.6))
    assert isinstance(ev, FailsafeCleared) and ev.cause is Cause.IMU_STALE
    assert m.action is None and m.system_status == MAV_STATE_ACTIVE


def test_a_cause_coming_back_restarts_the_recovery_time() -> None:
    m = FailsafeManager(S)
    m.update(healthy(0.0, imu_age_s=1.0))
    m.update(healthy(0.5))
    m.update(healthy(0.9, imu_age_s=1.0))
    assert m.update(healthy(1.6)) == []
    assert Cause.IMU_STALE in m.active


def test_the_force_limit_needs_the_debounce_time() -> None:
    m = FailsafeManager(S)
    assert m.update(healthy(0.0, force_n=5.0)) == []
    assert m.system_status == MAV_STATE_CRITICAL
    (ev,) = m.update(healthy(0.11, force_n=5.0))
    assert ev.cause is Cause.FORCE_LIMIT and ev.action == "limp"


def test_the_force_limit_clears_only_well_below_the_limit() -> None:
    m = FailsafeManager(S)
    m.update(healthy(0.0, force_n=5.0))
    m.update(healthy(0.2, force_n=5.0))
    m.update(healthy(0.3, force_n=2.7))  # 90 % of the limit: still present
    assert m.update(healthy(1.5, force_n=2.7)) == []
    m.update(healthy(1.6, force_n=1.0))
    (ev,) = m.update(healthy(2.7, force_n=1.0))
    assert isinstance(ev, FailsafeCleared)


def test_the_most_drastic_action_wins() -> None:
    m = FailsafeManager(S)
    m.update(healthy(0.0, imu_age_s=1.0, servo_fault="servo 1: no reply"))
    assert m.action == "limp"


def test_actions_come_from_the_config() -> None:
    from payload_app.config import parse_config

    cfg = parse_config({"failsafe": {"imu_stale_action": "stow"}})
    m = FailsafeManager(FailsafeSettings.from_config(cfg))
    m.update(healthy(0.0, imu_age_s=10.0))
    assert m.action == "stow"


def test_no_imu_sample_yet_is_starting_not_stale_until_the_startup_grace() -> None:
    # the issue-15 false alarm: the bring-up before the IMU loop took 0.9-1.3 s, which the
    # old logic counted as IMU staleness (0.5 s) at the supervisor's first look
    m = FailsafeManager(FailsafeSettings(imu_stale_s=0.5, imu_startup_grace_s=3.0))
    for t in (0.0, 0.6, 1.3, 2.9):
        assert m.update(healthy(t, imu_age_s=t, imu_seen=False)) == [], t
        assert m.system_status == MAV_STATE_ACTIVE and m.action is None
    (ev,) = m.update(healthy(3.0, imu_age_s=3.0, imu_seen=False))
    assert isinstance(ev, FailsafeRaised) and ev.cause is Cause.IMU_STALE
    assert ev.action == "hold" and ev.text.endswith("no IMU sample yet 3.0 s")
    assert m.system_status == MAV_STATE_EMERGENCY


def test_once_samples_have_arrived_the_stale_time_applies_again() -> None:
    m = FailsafeManager(FailsafeSettings(imu_stale_s=0.5, imu_startup_grace_s=3.0))
    assert m.update(healthy(1.0, imu_age_s=0.01)) == []
    (ev,) = m.update(healthy(1.6, imu_age_s=0.6))
    assert ev.cause is Cause.IMU_STALE and "yet" not in ev.text


def test_a_grace_shorter_than_the_stale_time_still_waits_the_stale_time() -> None:
    m = FailsafeManager(FailsafeSettings(imu_stale_s=0.5, imu_startup_grace_s=0.0))
    assert m.update(healthy(0.4, imu_age_s=0.4, imu_seen=False)) == []
    (ev,) = m.update(healthy(0.5, imu_age_s=0.5, imu_seen=False))
    assert ev.cause is Cause.IMU_STALE


def test_the_startup_grace_comes_from_the_config() -> None:
    from payload_app.config import parse_config

    cfg = parse_config({"failsafe": {"imu_startup_grace_s": 7.5}})
    assert FailsafeSettings.from_config(cfg).imu_startup_grace_s == 7.5


def _health(servo_id: int, *, failures: int = 0, lost: bool = False,
            error: int = 0) -> ServoHealth:
    names = ("overload",) if error else ()
    return ServoHealth(servo_id, failures == 0 and not lost, True, error, names, 12.0, 35.0,
                       failures, lost)


def test_a_missed_reply_is_not_a_servo_fault_until_it_repeats() -> None:
    ok = [_health(i) for i in (1, 2, 3, 4)]
    assert servo_fault(ok) is None
    once = [*ok[:2], _health(3, failures=1), ok[3]]
    assert servo_fault(once, after_failures=3) is None
    assert servo_fault(once, after_failures=1) == "servo 3: not answering"
    assert servo_fault([_health(3, failures=3)], after_failures=3) == "servo 3: not answering"
    assert servo_fault([_health(2, lost=True)]) == "servo 2: not answering"
    assert servo_fault([_health(1, error=0x20)]) == "servo 1: overload"
