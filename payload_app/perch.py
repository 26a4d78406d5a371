"""The perching state machine: pure logic, no I/O, no clock of its own.

States (their numbers are what NAMED_VALUE_FLOAT ``ARM_STATE`` reports)::

    IDLE(0) --start--> DEPLOY(1) --moved--> APPROACH(2) --force>thr for debounce--> CONTACT(3)
    CONTACT --wrapped--> PERCHED(4) --release / hold time over--> RELEASE(5) --unloaded-->
    STOW(6) --stowed--> IDLE;   any state --abort / timeout--> ABORT(7) --safe--> IDLE

Inputs are events (:class:`StartPerch`, :class:`ReleasePerch`, :class:`AbortPerch`) given to
:meth:`PerchMachine.handle` and observations (time, force magnitude, whether the commanded
motion is finished) given to :meth:`PerchMachine.update`. Outputs are lists of actions for the
controller (:class:`MoveTo`, :class:`Hold`, :class:`Stow`, :class:`Limp`) and messages
(:class:`StatusText`, :class:`StateChanged`) for the MAVLink side. Times are seconds on any
monotonic clock the caller uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Literal

from continuum_payload.errors import PayloadOperationError

SafeAction = Literal["hold", "stow", "limp"]

SEVERITY_CRITICAL = 2
SEVERITY_ERROR = 3
SEVERITY_WARNING = 4
SEVERITY_NOTICE = 5
SEVERITY_INFO = 6


class PerchState(IntEnum):
    IDLE = 0
    DEPLOY = 1
    APPROACH = 2
    CONTACT = 3
    PERCHED = 4
    RELEASE = 5
    STOW = 6
    ABORT = 7


#: a perch a mission's perch item joins instead of refusing (StartPerch)
_JOINABLE = frozenset({PerchState.DEPLOY, PerchState.APPROACH, PerchState.CONTACT,
                       PerchState.PERCHED})


class PerchRejected(PayloadOperationError, ValueError):
    """An event that is not allowed in the current state (the command is DENIED)."""


# ------------------------------------------------------------------ settings
@dataclass(frozen=True, slots=True)
class PerchSettings:
    """Perch parameters in SI units, built from ``[perch]`` + ``[estimator]`` +
    ``arm.theta_max_deg`` (:meth:`from_config`): their defaults and ranges are the config's
    alone (these once kept their own, 45° and 0.3 N where the config said 30° and 0.5 N)."""

    approach_theta_rad: float
    approach_delta_rad: float
    wrap_theta_rad: float
    contact_threshold_n: float
    contact_debounce_s: float
    release_threshold_n: float
    move_time_s: float
    deploy_timeout_s: float
    approach_timeout_s: float
    contact_timeout_s: float
    perched_timeout_s: float  # 0 = stay perched until released
    release_timeout_s: float
    stow_timeout_s: float
    abort_action: SafeAction
    theta_max_rad: float
    stow_theta_rad: float = 0.0  # the stow pose: straight

    @classmethod
    def from_config(cls, cfg: object) -> PerchSettings:
        """From a :class:`payload_app.config.Config`."""
        p = cfg.perch  # type: ignore[attr-defined]
        e = cfg.estimator  # type: ignore[attr-defined]
        return cls(
            approach_theta_rad=math.radians(p.approach_theta_deg),
            approach_delta_rad=math.radians(p.approach_delta_deg),
            wrap_theta_rad=math.radians(p.grip_theta_deg),
            contact_threshold_n=p.contact_threshold_n,
            contact_debounce_s=e.contact_debounce_s,
            release_threshold_n=e.release_threshold_n,
            move_time_s=p.move_time_s,
            deploy_timeout_s=p.deploy_timeout_s,
            approach_timeout_s=p.timeout_s,
            contact_timeout_s=p.contact_timeout_s,
            perched_timeout_s=p.perched_timeout_s,
            release_timeout_s=p.release_timeout_s,
            stow_timeout_s=p.stow_timeout_s,
            abort_action=p.abort_action,
            theta_max_rad=cfg.arm.theta_max_rad,  # type: ignore[attr-defined]
        )


# ------------------------------------------------------------------ events (inputs)
@dataclass(frozen=True, slots=True)
class StartPerch:
    """Begin perching. ``None`` fields take the settings' values. ``hold_s`` > 0: release by
    itself at the latest that long after the start (a mission's NAV_SCRIPT_TIME timeout minus
    the release time), instead of ``perched_timeout_s`` counted from PERCHED.

    With ``hold_s`` (a mission's perch item) while a perch already runs (DEPLOY to PERCHED:
    started on the way in, for the vehicle's own approach onto the bar) that perch goes on,
    its threshold and θ unchanged, and only the release time is set from now."""

    contact_threshold_n: float | None = None
    approach_theta_rad: float | None = None
    approach_delta_rad: float | None = None
    hold_s: float | None = None
    source: str = "command"


@dataclass(frozen=True, slots=True)
class ReleasePerch:
    source: str = "command"


@dataclass(frozen=True, slots=True)
class AbortPerch:
    """Abort from any state. ``action`` overrides the configured abort action; ``"none"``
    means someone else (the failsafe manager) takes care of the arm."""

    reason: str = "abort requested"
    action: SafeAction | Literal["none"] | None = None


PerchEvent = StartPerch | ReleasePerch | AbortPerch


# ------------------------------------------------------------------ outputs
@dataclass(frozen=True, slots=True)
class MoveTo:
    theta_rad: float
    delta_rad: float
    duration_s: float
    compliant: bool = False  # low-stiffness tracking: let the tip yield to contact


@dataclass(frozen=True, slots=True)
class Hold:
    compliant: bool = False


@dataclass(frozen=True, slots=True)
class Stow:
    theta_rad: float
    duration_s: float


@dataclass(frozen=True, slots=True)
class Limp:
    pass


@dataclass(frozen=True, slots=True)
class StatusText:
    severity: int
    text: str


@dataclass(frozen=True, slots=True)
class StateChanged:
    old: PerchState
    new: PerchState
    time_s: float
    reason: str


ArmAction = MoveTo | Hold | Stow | Limp
PerchOutput = ArmAction | StatusText | StateChanged


@dataclass(frozen=True, slots=True)
class Observation:
    """What the machine sees each tick: the estimated tip-force magnitude (N), whether that
    estimate is valid, and whether the last commanded motion has finished."""

    force_n: float
    force_valid: bool = True
    motion_done: bool = False


# Progress (percent) reported on COMMAND_ACK IN_PROGRESS for each state of a perch/release.
PROGRESS: dict[PerchState, int] = {
    PerchState.DEPLOY: 10,
    PerchState.APPROACH: 30,
    PerchState.CONTACT: 60,
    PerchState.PERCHED: 100,
    PerchState.RELEASE: 40,
    PerchState.STOW: 70,
    PerchState.IDLE: 100,
}


@dataclass
class PerchMachine:
    settings: PerchSettings = field(default_factory=PerchSettings)
    state: PerchState = PerchState.IDLE
    entered_s: float = 0.0
    contact_time_s: float | None = None
    contact_force_n: float | None = None
    peak_force_n: float = 0.0
    last_force_n: float = 0.0
    _threshold_n: float = 0.0
    _theta_rad: float = 0.0
    _delta_rad: float = 0.0
    _hold_s: float = 0.0
    _release_at_s: float | None = None
    _above_since: float | None = None
    _frozen_since: float | None = None

    def __post_init__(self) -> None:
        self._threshold_n = self.settings.contact_threshold_n

    # ---------------------------------------------------------------- queries
    @property
    def busy(self) -> bool:
        return self.state is not PerchState.IDLE

    @property
    def frozen(self) -> bool:
        return self._frozen_since is not None

    # ---------------------------------------------------------------- events
    def handle(self, event: PerchEvent, now_s: float) -> list[PerchOutput]:
        """Apply an event. Raises :class:`PerchRejected` if it is not allowed now."""
        if isinstance(event, AbortPerch):
            if self.state is PerchState.IDLE and event.action == "none":
                return []
            if self.state in (PerchState.IDLE, PerchState.ABORT) and event.action != "none":
                raise PerchRejected(f"nothing to abort (perch state {self.state.name})")
            return self._abort(event.reason, now_s, event.action)
        if self.frozen:
            raise PerchRejected("perching is suspended by a failsafe")
        if isinstance(event, StartPerch):
            return self._start(event, now_s)
        return self._release(event, now_s)

    def _start(self, ev: StartPerch, now: float) -> list[PerchOutput]:
        if self.state in _JOINABLE and ev.hold_s is not None and ev.hold_s > 0:
            self._release_at_s = now + ev.hold_s
            return [StatusText(SEVERITY_INFO, (
                f"Perch: {self.state.name} goes on, release in {ev.hold_s:.0f} s"))]
        if self.state is not PerchState.IDLE:
            raise PerchRejected(f"already perching (state {self.state.name}); release or abort")
        s = self.settings
        thr = s.contact_threshold_n if _unset(ev.contact_threshold_n) else ev.contact_threshold_n
        theta = s.approach_theta_rad if _unset(ev.approach_theta_rad) else ev.approach_theta_rad
        delta = s.approach_delta_rad if _unset(ev.approach_delta_rad) else ev.approach_delta_rad
        assert thr is not None and theta is not None and delta is not None
        if not thr > 0.0 or not math.isfinite(thr):
            raise PerchRejected(f"contact threshold must be a positive force in N, got {thr}")
        if not 0.0 <= theta <= s.theta_max_rad:
            raise PerchRejected(f"approach theta {math.degrees(theta):.1f} deg outside "
                                f"0..{math.degrees(s.theta_max_rad):.1f}")
        if not math.isfinite(delta):
            raise PerchRejected("approach delta must be finite")
        self._threshold_n = thr
        self._theta_rad, self._delta_rad = theta, delta
        self._hold_s = s.perched_timeout_s
        self._release_at_s = now + ev.hold_s if ev.hold_s and ev.hold_s > 0 else None
        self.contact_time_s = self.contact_force_n = None
        self.peak_force_n = 0.0
        self._above_since = None
        out = self._go(PerchState.DEPLOY, now, f"perch start ({ev.source})")
        out.append(MoveTo(theta, delta, s.move_time_s))
        out.append(StatusText(SEVERITY_INFO, (
            f"Perch: to th {math.degrees(theta):.0f} dl {math.degrees(delta):.0f} deg, "
            f"contact {thr:.2f} N")))
        return out

    def _release(self, ev: ReleasePerch, now: float) -> list[PerchOutput]:
        s = self.settings
        if self.state is PerchState.PERCHED or self.state is PerchState.CONTACT:
            out = self._go(PerchState.RELEASE, now, f"release ({ev.source})")
            out.append(MoveTo(self._theta_rad, self._delta_rad, s.move_time_s))
            return out
        if self.state in (PerchState.DEPLOY, PerchState.APPROACH):
            out = self._go(PerchState.STOW, now, f"release before contact ({ev.source})")
            out.append(Stow(s.stow_theta_rad, s.move_time_s))
            return out
        raise PerchRejected(f"not perched (state {self.state.name})")

    def _abort(self, reason: str, now: float,
               action: SafeAction | Literal["none"] | None) -> list[PerchOutput]:
        act = self.settings.abort_action if action is None else action
        out = self._go(PerchState.ABORT, now, reason, severity=SEVERITY_WARNING)
        if act == "stow":
            out.append(Stow(self.settings.stow_theta_rad, self.settings.move_time_s))
        elif act == "hold":
            out.append(Hold())
            out += self._go(PerchState.IDLE, now, "aborted, holding")
        elif act == "limp":
            out.append(Limp())
            out += self._go(PerchState.IDLE, now, "aborted, limp")
        else:
            out += self._go(PerchState.IDLE, now, "aborted by failsafe")
        self._frozen_since = None
        return out

    # ---------------------------------------------------------------- failsafe hold
    def freeze(self, now_s: float) -> None:
        """A failsafe holds the arm: stop advancing and stop the step timers."""
        if self._frozen_since is None:
            self._frozen_since = now_s

    def thaw(self, now_s: float) -> None:
        """The failsafe cleared: resume where we were; timers skip the frozen time."""
        if self._frozen_since is not None:
            self.entered_s += now_s - self._frozen_since
            if self._release_at_s is not None:
                self._release_at_s += now_s - self._frozen_since
            self._above_since = None
            self._frozen_since = None

    # ---------------------------------------------------------------- observations
    def update(self, now_s: float, obs: Observation) -> list[PerchOutput]:
        """Advance on time and observations; returns actions and messages."""
        if self.frozen or self.state is PerchState.IDLE:
            return []
        s = self.settings
        st = self.state
        f = obs.force_n if obs.force_valid and math.isfinite(obs.force_n) else float("nan")
        if math.isfinite(f):
            self.last_force_n = f
            if st in (PerchState.CONTACT, PerchState.PERCHED):
                self.peak_force_n = max(self.peak_force_n, f)
        t_in = now_s - self.entered_s
        if st is PerchState.DEPLOY:
            if obs.motion_done:
                out = self._go(PerchState.APPROACH, now_s, "deployed")
                out.append(Hold(compliant=True))
                return out
            if t_in > s.deploy_timeout_s:
                return self._abort(f"deploy timed out after {s.deploy_timeout_s:g} s", now_s, None)
        elif st is PerchState.APPROACH:
            if math.isfinite(f) and f >= self._threshold_n:
                if self._above_since is None:
                    self._above_since = now_s
                if now_s - self._above_since >= s.contact_debounce_s:
                    self.contact_time_s = now_s
                    self.contact_force_n = f
                    self.peak_force_n = f
                    out = self._go(PerchState.CONTACT, now_s, f"contact {f:.2f} N")
                    out.append(MoveTo(s.wrap_theta_rad, self._delta_rad, s.move_time_s,
                                      compliant=True))
                    out.append(StatusText(SEVERITY_NOTICE, f"Perch: contact detected, {f:.2f} N"))
                    return out
            else:
                self._above_since = None
            if t_in > s.approach_timeout_s:
                return self._abort(f"no contact within {s.approach_timeout_s:g} s", now_s, None)
        elif st is PerchState.CONTACT:
            if obs.motion_done:
                out = self._go(PerchState.PERCHED, now_s, "wrapped")
                out.append(Hold())
                fs = f"{f:.2f} N" if math.isfinite(f) else "unknown force"
                out.append(StatusText(SEVERITY_NOTICE, f"Perch: perched, {fs}"))
                return out
            if t_in > s.contact_timeout_s:
                return self._abort(f"wrap timed out after {s.contact_timeout_s:g} s", now_s, None)
        elif st is PerchState.PERCHED:
            if self._release_at_s is not None and now_s >= self._release_at_s:
                return self._release(ReleasePerch(source="mission time over"), now_s)
            if self._release_at_s is None and self._hold_s > 0 and t_in >= self._hold_s:
                return self._release(ReleasePerch(source=f"hold time {self._hold_s:g} s over"),
                                     now_s)
        elif st is PerchState.RELEASE:
            unloaded = math.isfinite(f) and f <= s.release_threshold_n
            if obs.motion_done and unloaded:
                out = self._go(PerchState.STOW, now_s, "released")
                out.append(Stow(s.stow_theta_rad, s.move_time_s))
                return out
            if t_in > s.release_timeout_s:
                out = self._go(PerchState.STOW, now_s,
                               f"release timed out after {s.release_timeout_s:g} s; stowing",
                               severity=SEVERITY_WARNING)
                out.append(Stow(s.stow_theta_rad, s.move_time_s))
                return out
        elif st is PerchState.STOW:
            if obs.motion_done:
                return self._go(PerchState.IDLE, now_s, "stowed")
            if t_in > s.stow_timeout_s:
                out = self._go(PerchState.IDLE, now_s,
                               f"stow timed out after {s.stow_timeout_s:g} s; holding",
                               severity=SEVERITY_ERROR)
                out.append(Hold())
                return out
        elif st is PerchState.ABORT:
            if obs.motion_done:
                return self._go(PerchState.IDLE, now_s, "safe after abort")
            if t_in > s.stow_timeout_s:
                out = self._go(PerchState.IDLE, now_s, "abort stow timed out; limp",
                               severity=SEVERITY_ERROR)
                out.append(Limp())
                return out
        return []

    def _go(self, new: PerchState, now: float, reason: str,
            severity: int = SEVERITY_INFO) -> list[PerchOutput]:
        old = self.state
        self.state = new
        self.entered_s = now
        self._above_since = None
        return [StateChanged(old, new, now, reason),
                StatusText(severity, f"Perch: {old.name} -> {new.name}: {reason}"[:50])]


def _unset(v: float | None) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))
