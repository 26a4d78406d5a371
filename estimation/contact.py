"""Contact detection on the force estimate: hysteresis plus debounce.

Contact turns on when the force magnitude (or its component along a given direction) stays
at or above ``on_threshold_n`` for ``debounce_on_s``; it turns off when it stays below
``off_threshold_n`` (< on) for ``debounce_off_s``. Invalid estimates do not advance either
timer (on doubt, the state holds; the caller decides what a long run of invalid estimates
means, see :attr:`ContactDetector.invalid_for_s`).

A *confident* contact turns on sooner: when the unfiltered estimate's lower bound,
``|F| − fast_sigma·σ`` (σ: the estimate's standard deviation along ``F``), stays at or above
``on_threshold_n`` for ``fast_debounce_s``. A contact pressed on the arm at rest is many σ
above the threshold within a sample or two, while what a free move or a stale reading makes
comes with the σ the estimator gives it (the reference uncertainty, a tip acceleration not
measured, an unseen direction) and waits for the slow path's debounce like any other doubt.
The path trusts that σ: the caller passes no unfiltered measure (``fast_n`` NaN) where the
covariance is not known to bound the error (the service: the arm moving, an estimator not
validated, a tip mass without its accelerometer; see
:meth:`estimation.estimators.ForceEstimator.covariance_trusted`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from estimation.estimators import ForceEstimate
from estimation.force_errors import InvalidSampleError

__all__ = ["ContactDetector", "ContactEvent", "contact_detector_from_config", "measured_with_sigma"]


@dataclass(frozen=True, slots=True)
class ContactEvent:
    t_s: float
    in_contact: bool
    force_n: float


class ContactDetector:
    """Hysteresis + debounce contact detector.

    Args:
        on_threshold_n: force at or above which contact may start (N).
        off_threshold_n: force below which contact may end (N); must be < on_threshold_n.
        debounce_on_s / debounce_off_s: how long the condition must hold (s).
        direction_base: if given, use the force component along this base-frame direction
            (e.g. a perch surface's normal) instead of the magnitude.
        fast_sigma: how many standard deviations the unfiltered estimate must clear the
            threshold by to turn contact on after ``fast_debounce_s`` instead (0 = never).
        fast_debounce_s: how long that confident condition must hold (s).
    """

    def __init__(self, on_threshold_n: float = 0.3, off_threshold_n: float = 0.15, *,
                 debounce_on_s: float = 0.05, debounce_off_s: float = 0.1,
                 direction_base: ArrayLike | None = None, fast_sigma: float = 0.0,
                 fast_debounce_s: float = 0.0) -> None:
        for key, value in (("on_threshold_n", on_threshold_n),
                           ("off_threshold_n", off_threshold_n),
                           ("debounce_on_s", debounce_on_s), ("debounce_off_s", debounce_off_s),
                           ("fast_sigma", fast_sigma), ("fast_debounce_s", fast_debounce_s)):
            if not (math.isfinite(value) and value >= 0.0):
                raise InvalidSampleError(f"contact option {key} must be finite and ≥ 0, "
                                         f"got {value}")
        if not off_threshold_n < on_threshold_n:
            raise InvalidSampleError(
                f"contact off_threshold_n ({off_threshold_n}) must be below on_threshold_n "
                f"({on_threshold_n}) for hysteresis"
            )
        self.on_threshold_n = float(on_threshold_n)
        self.off_threshold_n = float(off_threshold_n)
        self.debounce_on_s = float(debounce_on_s)
        self.debounce_off_s = float(debounce_off_s)
        self.fast_sigma = float(fast_sigma)
        self.fast_debounce_s = float(fast_debounce_s)
        self._fast_since: float | None = None
        self._dir = None
        if direction_base is not None:
            d = np.asarray(direction_base, dtype=float)
            n = float(np.linalg.norm(d))
            if d.shape != (3,) or not math.isfinite(n) or n < 1e-9:
                raise InvalidSampleError(f"contact direction_base must be a non-zero 3-vector, "
                                         f"got {direction_base!r}")
            self._dir = d / n
        self.in_contact = False
        self._since: float | None = None
        self._last_valid_t: float | None = None
        self._last_t: float | None = None

    def reset(self) -> None:
        self.in_contact = False
        self._since = None
        self._fast_since = None

    @property
    def invalid_for_s(self) -> float:
        """Time since the last valid estimate (s); inf before any."""
        if self._last_valid_t is None or self._last_t is None:
            return math.inf
        return self._last_t - self._last_valid_t

    def measure(self, estimate: ForceEstimate) -> float:
        F = estimate.force_base_n
        return float(F @ self._dir) if self._dir is not None else float(np.linalg.norm(F))

    def measure_with_sigma(self, estimate: ForceEstimate) -> tuple[float, float]:
        """What :meth:`measure` gives and its standard deviation from the estimate's
        covariance (N): along the direction, or along ``F`` for the magnitude (inf along no
        direction at all, a zero force)."""
        return measured_with_sigma(estimate.force_base_n, estimate.covariance_n2, self._dir)

    def update(self, estimate: ForceEstimate) -> ContactEvent | None:
        """Feed one estimate (unfiltered: it is also the confident path's); returns an event
        when the contact state changes."""
        if not estimate.valid:
            return self.update_value(estimate.t_s, math.nan, valid=False)
        f, sigma = self.measure_with_sigma(estimate)
        return self.update_value(estimate.t_s, f, fast_n=f, fast_sigma_n=sigma)

    def update_value(self, t: float, f: float, valid: bool = True, *,
                     fast_n: float = math.nan, fast_sigma_n: float = math.inf
                     ) -> ContactEvent | None:
        """Feed one already-measured force ``f`` (N; e.g. a filtered magnitude) at time ``t``
        (s), and optionally the unfiltered measure ``fast_n`` with its standard deviation
        ``fast_sigma_n`` (N) for the confident path; an invalid or non-finite ``f`` changes
        nothing. Returns an event on a change."""
        self._last_t = t
        if not valid or not math.isfinite(f):
            self._since = None
            self._fast_since = None
            return None
        self._last_valid_t = t
        if not self.in_contact and self.fast_sigma > 0.0:
            bound = fast_n - self.fast_sigma * fast_sigma_n
            if math.isfinite(bound) and bound >= self.on_threshold_n:
                if self._fast_since is None:
                    self._fast_since = t
                if t - self._fast_since >= self.fast_debounce_s:
                    return self._change(t, fast_n)
            else:
                self._fast_since = None
        crossing = (f < self.off_threshold_n) if self.in_contact else (f >= self.on_threshold_n)
        if not crossing:
            self._since = None
            return None
        if self._since is None:
            self._since = t
        hold = self.debounce_off_s if self.in_contact else self.debounce_on_s
        if t - self._since >= hold:
            return self._change(t, f)
        return None

    def _change(self, t: float, f: float) -> ContactEvent:
        self.in_contact = not self.in_contact
        self._since = None
        self._fast_since = None
        return ContactEvent(t, self.in_contact, f)


def measured_with_sigma(force_n: ArrayLike, covariance_n2: ArrayLike,
                        direction: ArrayLike | None = None) -> tuple[float, float]:
    """A force's measure for contact and its standard deviation (N): the component along the
    unit ``direction``, else the magnitude with the σ along the force (inf for a zero force:
    no direction is known to be clear of the threshold)."""
    F = np.asarray(force_n, dtype=float)
    C = np.asarray(covariance_n2, dtype=float)
    if direction is not None:
        d = np.asarray(direction, dtype=float)
        return float(F @ d), math.sqrt(max(float(d @ C @ d), 0.0))
    magnitude = float(np.linalg.norm(F))
    if not magnitude > 0.0:
        return magnitude, math.inf
    u = F / magnitude
    return magnitude, math.sqrt(max(float(u @ C @ u), 0.0))


_CONTACT_KEYS = {
    "contact_on_threshold_n": "on_threshold_n",
    "contact_off_threshold_n": "off_threshold_n",
    "contact_debounce_on_s": "debounce_on_s",
    "contact_debounce_off_s": "debounce_off_s",
    "contact_direction_base": "direction_base",
    "contact_fast_sigma": "fast_sigma",
    "contact_fast_debounce_s": "fast_debounce_s",
}


def contact_detector_from_config(section: Mapping[str, Any], *,
                                 where: str = "estimator") -> ContactDetector:
    """Build the detector from the ``contact_*`` keys of an ``[estimator]`` section
    (defaults: on 0.3 N, off 0.15 N, debounce 0.05 s on / 0.1 s off, magnitude)."""
    kwargs: dict[str, Any] = {}
    for key, value in section.items():
        if not key.startswith("contact_"):
            continue
        if key not in _CONTACT_KEYS:
            raise InvalidSampleError(f"unknown key {where}.{key}; expected one of "
                                     f"{', '.join(sorted(_CONTACT_KEYS))}")
        if key != "contact_direction_base" and (isinstance(value, bool)
                                                 or not isinstance(value, int | float)):
            raise InvalidSampleError(f"{where}.{key} must be a number, got {value!r}")
        kwargs[_CONTACT_KEYS[key]] = value
    try:
        return ContactDetector(**kwargs)
    except InvalidSampleError as exc:
        raise InvalidSampleError(f"in [{where}]: {exc}") from None
