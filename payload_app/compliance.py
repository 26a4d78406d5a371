"""Compliant APPROACH: the arm's reference yields to the contact it feels (an admittance law).

XL430s are position-controlled and stiff, so the tendon-driven arm is only as soft as its own
backbone (≈ 40–55 N/m at the tip). While the perch machine approaches the bar, the service
moves the arm's *reference* along its own elastic deflection, so the tip gives way like a
softer arm and a touch does not become a shove before CONTACT is declared.

In the regular coordinates ``w = (u, v) = (θ cos δ, θ sin δ)`` (rad; smooth through the straight
pose; :func:`arm.controller.psi_to_w` and :func:`arm.controller.w_to_psi` convert) let
``w_approach`` be the configuration the arm was deployed to, ``w_ref`` the reference it holds
now, and ``w_meas`` the configuration the IMU measures (the estimator's tared
``psi_measured``). ``e = w_meas − w_ref`` is the elastic deflection under the tip load. The law

    w_target = w_approach + gain · e,   |w_target − w_approach| ≤ max_yield
    w_ref ← w_ref + relax · (w_target − w_ref)           (once per control tick)

makes the arm ``1 + gain`` times as compliant as it is at steady state, in every direction the
deflection has (pull-only tendons make the backbone the restoring spring either way), and never
moves the reference more than ``max_yield`` from where the perch put it. With the load a linear
spring (contact stiffness ``k_c`` against the arm's ``k_a``) the update is a contraction for any
``k_c`` as long as ``relax·(1 + gain) < 2``: :data:`MAX_GAIN` and the default ``relax`` keep it
below 1.2. Pure functions; the service calls :meth:`ApproachCompliance.step` from its
supervisor loop and hands the result to :meth:`arm.controller.ArmController.track`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from continuum_payload.errors import PayloadInitError

MAX_GAIN = 5.0  # [perch] approach_compliance upper bound (relax·(1+gain) ≤ 1.2 at relax 0.2)
DEFAULT_RELAX = 0.2  # per control tick: ≈ 0.1 s time constant at 50 Hz


class ComplianceSettingError(PayloadInitError, ValueError):
    """An approach compliance setting (gain, max yield, relax) is out of its range."""


@dataclass(frozen=True, slots=True)
class ApproachCompliance:
    """The admittance law of the module docstring.

    Attributes:
        gain: extra compliance as a multiple of the arm's own (0 = a stiff hold).
        max_yield_rad: how far (in ``w``, rad) the reference may move from the approach
            configuration.
        relax: fraction of the way to the target taken per control tick (0 < relax ≤ 1).
    """

    gain: float = 1.0
    max_yield_rad: float = math.radians(10.0)
    relax: float = DEFAULT_RELAX

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gain) and 0.0 <= self.gain <= MAX_GAIN):
            raise ComplianceSettingError(
                f"approach compliance gain must be within 0..{MAX_GAIN:g}, got {self.gain!r}")
        if not (math.isfinite(self.max_yield_rad) and self.max_yield_rad >= 0.0):
            raise ComplianceSettingError(
                f"max yield must be a finite angle >= 0 rad, got {self.max_yield_rad!r}")
        if not (0.0 < self.relax <= 1.0 and self.relax * (1.0 + self.gain) < 2.0):
            raise ComplianceSettingError(
                f"relax must be within 0..1 with relax*(1+gain) < 2, "
                f"got relax={self.relax!r}, gain={self.gain!r}")

    @property
    def active(self) -> bool:
        return self.gain > 0.0 and self.max_yield_rad > 0.0

    def step(self, w_approach: tuple[float, float], w_ref: tuple[float, float],
             w_meas: tuple[float, float]) -> tuple[float, float]:
        """The next reference ``(u, v)`` (rad). Non-finite inputs leave ``w_ref`` unchanged."""
        values = (*w_approach, *w_ref, *w_meas)
        if not all(math.isfinite(x) for x in values):
            return w_ref
        a_u, a_v = w_approach
        r_u, r_v = w_ref
        t_u = a_u + self.gain * (w_meas[0] - r_u)
        t_v = a_v + self.gain * (w_meas[1] - r_v)
        d_u, d_v = t_u - a_u, t_v - a_v
        d = math.hypot(d_u, d_v)
        if d > self.max_yield_rad:
            scale = self.max_yield_rad / d
            t_u, t_v = a_u + d_u * scale, a_v + d_v * scale
        return r_u + self.relax * (t_u - r_u), r_v + self.relax * (t_v - r_v)
