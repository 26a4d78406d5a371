"""The failsafe manager: pure logic from health inputs to safe actions and status.

Causes and when they are present:

- ``heartbeat_lost``: no autopilot HEARTBEAT for ``mavlink.link_timeout_s``;
- ``imu_stale``: no IMU sample for ``failsafe.imu_stale_s`` once samples have arrived; before
  the first sample (the sensor and its link still starting) only after
  ``failsafe.imu_startup_grace_s`` since the IMU loop started (see :class:`HealthInputs`);
- ``servo_fault``: a servo reports a hardware error (overload, overheating, voltage, ...),
  was dropped from the bus, or missed ``failsafe.servo_fault_after_failures`` replies in a row
  (:func:`servo_fault`);
- ``estimator_invalid``: the force estimate has been invalid for ``estimator.valid_timeout_s``;
- ``force_limit``: the estimated force is at or over ``failsafe.force_limit_n`` for
  ``force_limit_debounce_s``; it counts as absent again below 80 % of the limit;
- ``internal_fault``: a thread of the service died of an uncaught exception
  (:mod:`payload_app.thread_guard`); raised at once by :meth:`FailsafeManager.raise_fault`, its
  action is always hold; it clears ``recovery_s`` after the last such death (the part was
  restarted) — or the process ends, per the thread rule.

A present cause raises its failsafe (with its configured action: hold, stow or limp); a
failsafe clears once its cause has been absent for ``failsafe.recovery_s`` — no restart needed.
With several failsafes active the most drastic action wins (limp > stow > hold). HEARTBEAT
``system_status``: EMERGENCY while any failsafe is active, CRITICAL while a cause is present but
not yet raised or a cleared cause is still in its recovery time, ACTIVE otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Literal

from arm.servo_bus import ServoHealth
from mavlink_bridge import dialect

SafeAction = Literal["hold", "stow", "limp"]

_mav = dialect.load()
MAV_STATE_ACTIVE: int = _mav.MAV_STATE_ACTIVE
MAV_STATE_CRITICAL: int = _mav.MAV_STATE_CRITICAL
MAV_STATE_EMERGENCY: int = _mav.MAV_STATE_EMERGENCY

_SEVERITY_ORDER: dict[str, int] = {"hold": 0, "stow": 1, "limp": 2}
FORCE_CLEAR_FRACTION = 0.8


class Cause(StrEnum):
    HEARTBEAT_LOST = "heartbeat_lost"
    IMU_STALE = "imu_stale"
    SERVO_FAULT = "servo_fault"
    ESTIMATOR_INVALID = "estimator_invalid"
    FORCE_LIMIT = "force_limit"
    INTERNAL_FAULT = "internal_fault"


@dataclass(frozen=True, slots=True)
class FailsafeSettings:
    heartbeat_timeout_s: float = 3.0
    imu_stale_s: float = 0.5
    imu_startup_grace_s: float = 3.0
    estimator_invalid_s: float = 1.0
    force_limit_n: float = 3.0
    force_limit_debounce_s: float = 0.1
    recovery_s: float = 2.0
    actions: dict[Cause, SafeAction] = field(default_factory=lambda: {
        Cause.HEARTBEAT_LOST: "hold",
        Cause.IMU_STALE: "hold",
        Cause.SERVO_FAULT: "limp",
        Cause.ESTIMATOR_INVALID: "hold",
        Cause.FORCE_LIMIT: "limp",
        Cause.INTERNAL_FAULT: "hold",
    })

    @classmethod
    def from_config(cls, cfg: object) -> FailsafeSettings:
        f = cfg.failsafe  # type: ignore[attr-defined]
        return cls(
            heartbeat_timeout_s=cfg.mavlink.link_timeout_s,  # type: ignore[attr-defined]
            imu_stale_s=f.imu_stale_s,
            imu_startup_grace_s=f.imu_startup_grace_s,
            estimator_invalid_s=cfg.estimator.valid_timeout_s,  # type: ignore[attr-defined]
            force_limit_n=f.force_limit_n,
            force_limit_debounce_s=f.force_limit_debounce_s,
            recovery_s=f.recovery_s,
            actions={
                Cause.HEARTBEAT_LOST: f.heartbeat_lost_action,
                Cause.IMU_STALE: f.imu_stale_action,
                Cause.SERVO_FAULT: f.servo_fault_action,
                Cause.ESTIMATOR_INVALID: f.estimator_invalid_action,
                Cause.FORCE_LIMIT: f.force_limit_action,
                Cause.INTERNAL_FAULT: "hold",
            },
        )


@dataclass(frozen=True, slots=True)
class HealthInputs:
    """One look at the system's health.

    Ages are seconds since the last autopilot heartbeat / IMU sample / valid force estimate
    (the runtime passes the time since start-up if there has never been one). For the IMU,
    ``imu_seen`` False means no sample has arrived yet and ``imu_age_s`` is then the time
    since the IMU loop started: that is start-up, not staleness, until the start-up grace.
    """

    now_s: float
    autopilot_age_s: float
    imu_age_s: float
    estimate_invalid_s: float
    force_n: float
    servo_fault: str | None = None
    imu_seen: bool = True


@dataclass(frozen=True, slots=True)
class FailsafeRaised:
    cause: Cause
    action: SafeAction
    detail: str

    @property
    def text(self) -> str:
        return f"Failsafe {self.cause.value}: {self.action}; {self.detail}"[:50]


@dataclass(frozen=True, slots=True)
class FailsafeCleared:
    cause: Cause
    detail: str

    @property
    def text(self) -> str:
        return f"Failsafe {self.cause.value} cleared"[:50]


FailsafeEvent = FailsafeRaised | FailsafeCleared


def servo_fault(health: Iterable[ServoHealth], after_failures: int = 3) -> str | None:
    """What is wrong with the servos, for :attr:`HealthInputs.servo_fault`, or None.

    A hardware error, or a servo the bus dropped (lost), is a fault at once. Missed replies
    are one only after ``after_failures`` in a row: a servo whose status packet was lost
    keeps holding its last goal, and one CRC error on a long cable must not limp the arm."""
    for h in health:
        if h.hardware_error:
            return f"servo {h.servo_id}: {', '.join(h.hardware_error_names)}"
        if h.lost or h.consecutive_failures >= after_failures:
            return f"servo {h.servo_id}: not answering"
    return None


@dataclass
class FailsafeManager:
    settings: FailsafeSettings = field(default_factory=FailsafeSettings)
    active: dict[Cause, SafeAction] = field(default_factory=dict)
    _present_since: dict[Cause, float] = field(default_factory=dict)
    _absent_since: dict[Cause, float] = field(default_factory=dict)
    _present: set[Cause] = field(default_factory=set)

    def update(self, h: HealthInputs) -> list[FailsafeEvent]:
        s = self.settings
        present: dict[Cause, str] = {}
        if h.autopilot_age_s >= s.heartbeat_timeout_s:
            present[Cause.HEARTBEAT_LOST] = f"no autopilot heartbeat {h.autopilot_age_s:.1f} s"
        if h.imu_seen:
            if h.imu_age_s >= s.imu_stale_s:
                present[Cause.IMU_STALE] = f"no IMU sample {h.imu_age_s:.2f} s"
        elif h.imu_age_s >= max(s.imu_stale_s, s.imu_startup_grace_s):
            present[Cause.IMU_STALE] = f"no IMU sample yet {h.imu_age_s:.1f} s"
        if h.servo_fault:
            present[Cause.SERVO_FAULT] = h.servo_fault
        if h.estimate_invalid_s >= s.estimator_invalid_s:
            present[Cause.ESTIMATOR_INVALID] = f"estimate invalid {h.estimate_invalid_s:.1f} s"
        limit = s.force_limit_n
        over = math.isfinite(h.force_n) and h.force_n >= limit
        still = Cause.FORCE_LIMIT in self.active and math.isfinite(h.force_n) and \
            h.force_n >= FORCE_CLEAR_FRACTION * limit
        if over or still:
            present[Cause.FORCE_LIMIT] = f"force {h.force_n:.2f} N over {limit:g} N"
        debounce = {Cause.FORCE_LIMIT: s.force_limit_debounce_s}
        events: list[FailsafeEvent] = []
        self._present = set(present)
        for cause in Cause:
            if cause in present:
                self._absent_since.pop(cause, None)
                since = self._present_since.setdefault(cause, h.now_s)
                if cause not in self.active and h.now_s - since >= debounce.get(cause, 0.0):
                    action = s.actions[cause]
                    self.active[cause] = action
                    events.append(FailsafeRaised(cause, action, present[cause]))
            else:
                self._present_since.pop(cause, None)
                if cause in self.active:
                    since = self._absent_since.setdefault(cause, h.now_s)
                    if h.now_s - since >= s.recovery_s:
                        del self.active[cause]
                        del self._absent_since[cause]
                        events.append(FailsafeCleared(cause, "cause cleared"))
        return events

    def raise_fault(self, cause: Cause, detail: str, now_s: float) -> FailsafeRaised | None:
        """Raise ``cause`` now, for an event rather than a condition (a thread that died): it
        is active at once, and clears once ``recovery_s`` has passed without another such
        event. Returns the event if the failsafe was not already active."""
        self._absent_since[cause] = now_s
        if cause in self.active:
            return None
        action = self.settings.actions.get(cause, "hold")
        self.active[cause] = action
        return FailsafeRaised(cause, action, detail)

    @property
    def action(self) -> SafeAction | None:
        """The most drastic action among the active failsafes, or None."""
        if not self.active:
            return None
        return max(self.active.values(), key=lambda a: _SEVERITY_ORDER[a])

    @property
    def system_status(self) -> int:
        if self.active:
            return MAV_STATE_EMERGENCY
        if self._present:
            return MAV_STATE_CRITICAL
        return MAV_STATE_ACTIVE

    def describe(self) -> str:
        if not self.active:
            return "ok"
        return ", ".join(f"{c.value}->{a}" for c, a in self.active.items())
