"""The arm base's linear acceleration, from the autopilot's accelerometer (issue 12).

What the autopilot streams (``README``, *Autopilot inputs*): HIGHRES_IMU (ArduPilot on boards
with more than 1 MB of flash and SITL, PX4) or SCALED_IMU (every ArduPilot), both the
accelerometer's **specific force** in the vehicle's body frame (FRD), gravity included. An
accelerometer at rest and level reads ``(0, 0, −g)``: it measures what holds it up, not
gravity. With the attitude ``R_ned_body`` (ATTITUDE_QUATERNION, body FRD → local NED)::

    f_body = R_ned_bodyᵀ·(a_ned − g·e_z)        a_ned = R_ned_body·f_body + g·e_z

where ``a_ned`` is the linear acceleration in NED **without** gravity (z down), the
``ForceSample.accel_world_mps2`` the self-load model (:mod:`estimation.selfload`) takes.

Neglected: the lever arm between the autopilot's IMU and the arm base (ω̇×r + ω×(ω×r): at
ω ≤ 1 rad/s, ω̇ ≤ 5 rad/s² and r ≤ 0.1 m, ≤ 0.6 m/s²), as the self-load model neglects the
base's angular motion.

Time alignment: the acceleration is rotated with the attitude *at the instant it was
measured*. Both messages carry the autopilot's boot time (HIGHRES_IMU ``time_usec``,
SCALED_IMU and ATTITUDE_QUATERNION ``time_boot_ms``); :class:`AutopilotClock` maps that onto
the host's monotonic clock (the attitudes' arrival times, which is how the
:class:`~estimation.frames.AttitudeBuffer` is keyed) by the smallest arrival − boot offset
seen recently, i.e. the least delayed message. :class:`BaseAccelInput` converts each sample
and answers, for an IMU sample's host time, the acceleration then, or ``None`` when the
newest one is older than its staleness limit: the estimators then widen the covariance
instead of assuming a = 0 silently.
"""

from __future__ import annotations

import bisect
import math
import threading
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from estimation.force_errors import EstimatorParameterError
from estimation.frames import AttitudeBuffer, quat_wxyz_to_matrix
from estimation.selfload import GRAVITY_M_S2

__all__ = [
    "AccelQuery",
    "AutopilotClock",
    "BaseAccelInput",
    "accel_ned_from_specific_force",
    "specific_force_from_accel_ned",
]

_GZ = np.array([0.0, 0.0, GRAVITY_M_S2])


def accel_ned_from_specific_force(R_ned_body: ArrayLike, f_body_mps2: ArrayLike
                                  ) -> NDArray[np.float64]:
    """``a_ned = R_ned_body·f_body + g·e_z`` (m/s², NED, without gravity) from an
    accelerometer's specific force in the body frame (m/s², FRD). Broadcasts over leading
    axes (``R`` (..., 3, 3), ``f`` (..., 3))."""
    R = np.asarray(R_ned_body, dtype=float)
    f = np.asarray(f_body_mps2, dtype=float)
    return np.einsum("...ij,...j->...i", R, f) + _GZ


def specific_force_from_accel_ned(R_ned_body: ArrayLike, accel_ned_mps2: ArrayLike
                                  ) -> NDArray[np.float64]:
    """``f_body = R_ned_bodyᵀ·(a_ned − g·e_z)``: what an accelerometer on the body reads
    (m/s², FRD) when the body accelerates by ``a_ned`` (m/s², NED, without gravity)."""
    R = np.asarray(R_ned_body, dtype=float)
    a = np.asarray(accel_ned_mps2, dtype=float)
    return np.einsum("...ji,...j->...i", R, a - _GZ)


class AutopilotClock:
    """Autopilot boot time → host monotonic time, from (boot, arrival) pairs of one stream.

    ``offset = min(arrival − boot)`` over the last ``window`` pairs: the least delayed
    message defines the mapping (transport delay only ever adds). A reboot of the autopilot
    (boot time going backwards by more than ``reset_s``) starts over.
    """

    def __init__(self, window: int = 100, reset_s: float = 1.0) -> None:
        if window < 1:
            raise EstimatorParameterError(f"AutopilotClock window must be ≥ 1, got {window}")
        self._offsets: deque[float] = deque(maxlen=window)
        self._last_boot_s: float | None = None
        self.reset_s = float(reset_s)
        self._lock = threading.Lock()

    def observe(self, boot_s: float, arrival_s: float) -> None:
        if not (math.isfinite(boot_s) and math.isfinite(arrival_s)):
            return
        with self._lock:
            if self._last_boot_s is not None and boot_s < self._last_boot_s - self.reset_s:
                self._offsets.clear()
            self._last_boot_s = boot_s
            self._offsets.append(arrival_s - boot_s)

    @property
    def offset_s(self) -> float | None:
        with self._lock:
            return min(self._offsets) if self._offsets else None

    def to_host(self, boot_s: float) -> float | None:
        """The host time of autopilot boot time ``boot_s``; None before any pair."""
        off = self.offset_s
        return None if off is None else boot_s + off


@dataclass(frozen=True, slots=True)
class AccelQuery:
    """The base acceleration at one host time: ``accel_ned_mps2`` (3,) or None when there is
    none fresh enough (``reason`` says why); ``age_s``: how old the newest one is (None:
    none received)."""

    accel_ned_mps2: NDArray[np.float64] | None
    age_s: float | None
    reason: str

    @property
    def fresh(self) -> bool:
        return self.accel_ned_mps2 is not None


class BaseAccelInput:
    """Converts accelerometer samples to the base's NED acceleration and answers queries.

    Args:
        attitude: the attitude history the samples are rotated with (host-time keyed).
        clock: maps the samples' autopilot boot time to host time (fed from the attitude
            stream); a sample without a usable boot time is placed at its arrival.
        stale_s: a query more than this after the newest sample answers None.
        history_s: samples kept (s behind the newest).
        max_clock_skew_s: a boot time that maps further than this from the sample's arrival
            is not trusted (another time base, e.g. a UNIX-epoch ``time_usec``): the arrival
            time is used instead.

    Thread-safe: the MAVLink thread pushes, the IMU loop queries.
    """

    def __init__(self, attitude: AttitudeBuffer, clock: AutopilotClock, *,
                 stale_s: float = 0.2, history_s: float = 1.0,
                 max_clock_skew_s: float = 0.5) -> None:
        for name, value in (("stale_s", stale_s), ("history_s", history_s),
                            ("max_clock_skew_s", max_clock_skew_s)):
            if not (math.isfinite(value) and value > 0.0):
                raise EstimatorParameterError(
                    f"BaseAccelInput {name} must be a positive number, got {value}")
        self.attitude = attitude
        self.clock = clock
        self.stale_s = float(stale_s)
        self.history_s = float(history_s)
        self.max_clock_skew_s = float(max_clock_skew_s)
        self._times: list[float] = []
        self._values: list[NDArray[np.float64]] = []
        self._lock = threading.Lock()
        self.accepted = 0
        self.rejected = 0  # no attitude at the sample's time, or a non-finite reading
        self.last_reject_reason = ""

    def push(self, arrival_s: float, boot_s: float | None,
             f_body_mps2: ArrayLike) -> bool:
        """One accelerometer sample (specific force, m/s², body FRD) that arrived at host
        time ``arrival_s``, measured at autopilot boot time ``boot_s`` (or None). Returns
        False (and counts it) when it cannot be converted."""
        try:  # floats: this runs for every accelerometer sample (50 Hz)
            f0, f1, f2 = (float(c) for c in f_body_mps2)  # type: ignore[union-attr]
        except (TypeError, ValueError):
            return self._reject("accelerometer reading not finite")
        if not (math.isfinite(f0) and math.isfinite(f1) and math.isfinite(f2)
                and math.isfinite(arrival_s)):
            return self._reject("accelerometer reading not finite")
        t = arrival_s
        if boot_s is not None and math.isfinite(boot_s):
            mapped = self.clock.to_host(boot_s)
            if mapped is not None and abs(mapped - arrival_s) <= self.max_clock_skew_s:
                t = mapped
        aq = self.attitude.query(t)
        if aq.q_ned_body_wxyz is None:
            return self._reject(f"no attitude to rotate it with: {aq.reason}")
        a = accel_ned_from_specific_force(quat_wxyz_to_matrix(aq.q_ned_body_wxyz),
                                          (f0, f1, f2))
        with self._lock:
            i = bisect.bisect_right(self._times, t)
            self._times.insert(i, t)
            self._values.insert(i, a)
            k = bisect.bisect_left(self._times, self._times[-1] - self.history_s)
            if k > 0:
                del self._times[:k]
                del self._values[:k]
            self.accepted += 1
        return True

    def _reject(self, reason: str) -> bool:
        self.rejected += 1
        self.last_reject_reason = reason
        return False

    def latest_time_s(self) -> float | None:
        with self._lock:
            return self._times[-1] if self._times else None

    def query(self, t_s: float) -> AccelQuery:
        """The base acceleration at host time ``t_s``: interpolated between the two samples
        around it, the newest one held up to ``stale_s`` after it, else None."""
        with self._lock:
            times, values = list(self._times), list(self._values)
        if not times:
            return AccelQuery(None, None, "no acceleration received")
        age = t_s - times[-1]
        if age > self.stale_s:
            return AccelQuery(None, age, f"acceleration stale: newest is {age:.3f} s old")
        if t_s >= times[-1]:
            return AccelQuery(values[-1].copy(), age, "ok (held newest)")
        if t_s <= times[0]:
            if times[0] - t_s > self.stale_s:
                return AccelQuery(None, age, "acceleration stale: sample before the history")
            return AccelQuery(values[0].copy(), age, "ok (held oldest)")
        i = bisect.bisect_right(times, t_s)
        t0, t1 = times[i - 1], times[i]
        if t1 - t0 > self.stale_s:
            return AccelQuery(None, age, f"acceleration gap: {t1 - t0:.3f} s around the sample")
        u = 0.0 if t1 <= t0 else (t_s - t0) / (t1 - t0)
        return AccelQuery((1.0 - u) * values[i - 1] + u * values[i], age, "ok")
