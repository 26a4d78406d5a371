"""Scripted vehicle motion for the mocked autopilot: pure functions of time.

The vehicle's attitude is ``R_ned_body`` (body FRD → local NED), reported as the MAVLink
ATTITUDE_QUATERNION quaternion in (w, x, y, z) order. Hover wobble is a sum of a few
incommensurate sinusoids per axis (what a tuned multicopter in light wind looks like: ≈1–2°
roll/pitch at 0.3–2 Hz, slow yaw wander), so the signal is smooth, deterministic and repeatable.

The acceleration ``accel_ned_mps2`` is the analytic second derivative of the scripted position
(NED, without gravity). Wobble and leans (:attr:`HoverMotion.leans`, the approach's
``approach_lean_deg``) tilt the airframe without moving it: what a multicopter does in gusts
and in a steady wind, where drag, not acceleration, balances the tilted thrust. So a lean
changes the direction of gravity in the arm's base frame while the acceleration stays 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

# (amplitude fraction, frequency Hz, phase rad) per term; amplitudes sum to 1.
_WOBBLE_TERMS: tuple[tuple[tuple[float, float, float], ...], ...] = (
    ((0.55, 0.37, 0.3), (0.30, 1.13, 1.9), (0.15, 2.71, 4.2)),  # roll
    ((0.50, 0.29, 2.2), (0.35, 0.97, 0.7), (0.15, 2.33, 5.1)),  # pitch
    ((0.80, 0.05, 0.0), (0.20, 0.41, 3.3)),  # yaw
)


@dataclass(frozen=True, slots=True)
class VehicleState:
    """The vehicle at one instant (SI units)."""

    time_s: float
    q_ned_body_wxyz: NDArray[np.float64]  # (4,), scalar first
    rates_body_rad_s: NDArray[np.float64]  # (3,) roll, pitch, yaw rate (body frame)
    position_ned_m: NDArray[np.float64]  # (3,) relative to home
    velocity_ned_m_s: NDArray[np.float64]  # (3,)
    accel_ned_mps2: NDArray[np.float64]  # (3,) m/s², NED, without gravity (d²position/dt²)

    @property
    def roll_pitch_yaw_rad(self) -> tuple[float, float, float]:
        return euler_zyx_from_quaternion_wxyz(self.q_ned_body_wxyz)


@dataclass(frozen=True, slots=True)
class HoverMotion:
    """Hover at a fixed point with wobble; optionally fly a straight leg towards a perch bar.

    Attributes:
        wobble_deg: peak roll/pitch wobble (deg); yaw wanders by ``yaw_wander_deg``.
        hover_ned_m: hover position (m, NED from home; z negative = up).
        heading_deg: mean heading (deg).
        approach: if set, ``(t_start_s, t_end_s, (dn, de, dd))``: between the two times the
            vehicle moves by that displacement (m) with a smooth (cosine) velocity profile and
            pitches forward proportionally to its acceleration.
        approach_lean_deg: ``(start, end)``: the vehicle also pitches nose-down by this much
            (deg; negative = nose-up), ``start`` before and ``end`` after the approach leg,
            blended with the leg's progress in between (leaning into a headwind at the bar).
        leans: scripted tilts without motion, each ``(t_start_s, duration_s, roll_deg,
            pitch_deg)``: a raised-cosine excursion to that roll and pitch and back.
    """

    wobble_deg: float = 1.5
    yaw_wander_deg: float = 3.0
    hover_ned_m: tuple[float, float, float] = (0.0, 0.0, -5.0)
    heading_deg: float = 0.0
    approach: tuple[float, float, tuple[float, float, float]] | None = None
    approach_lean_deg: tuple[float, float] = (0.0, 0.0)
    leans: tuple[tuple[float, float, float, float], ...] = ()

    def state(self, t_s: float) -> VehicleState:
        """The vehicle state at time ``t_s`` (s since the scenario started)."""
        amp = (math.radians(self.wobble_deg), math.radians(self.wobble_deg),
               math.radians(self.yaw_wander_deg))
        angles = [0.0, 0.0, math.radians(self.heading_deg)]
        rates = [0.0, 0.0, 0.0]
        for axis, terms in enumerate(_WOBBLE_TERMS):
            for frac, f_hz, phase in terms:
                w = 2.0 * math.pi * f_hz
                angles[axis] += amp[axis] * frac * math.sin(w * t_s + phase)
                rates[axis] += amp[axis] * frac * w * math.cos(w * t_s + phase)
        for t0, span, roll_deg, pitch_deg in self.leans:
            if t0 < t_s < t0 + span:
                u = (t_s - t0) / span
                s = 0.5 - 0.5 * math.cos(2.0 * math.pi * u)  # 0 → 1 → 0
                ds = math.pi * math.sin(2.0 * math.pi * u) / span
                angles[0] += math.radians(roll_deg) * s
                angles[1] += math.radians(pitch_deg) * s
                rates[0] += math.radians(roll_deg) * ds
                rates[1] += math.radians(pitch_deg) * ds
        pos = np.array(self.hover_ned_m, dtype=float)
        vel = np.zeros(3)
        acc = np.zeros(3)
        if self.approach is not None:
            t0, t1, disp = self.approach
            d = np.asarray(disp, dtype=float)
            lean0, lean1 = (math.radians(x) for x in self.approach_lean_deg)
            if t_s <= t0:
                angles[1] -= lean0
            elif t_s >= t1:
                pos = pos + d
                angles[1] -= lean1
            else:
                span = t1 - t0
                u = (t_s - t0) / span
                s = 0.5 - 0.5 * math.cos(math.pi * u)  # smooth 0→1
                ds = 0.5 * math.pi * math.sin(math.pi * u) / span
                dds = 0.5 * math.pi**2 * math.cos(math.pi * u) / span**2
                pos = pos + s * d
                vel = ds * d
                acc = dds * d
                # Accelerating forward (north at heading 0) needs nose-down pitch.
                yaw = math.radians(self.heading_deg)
                a_fwd = dds * (d[0] * math.cos(yaw) + d[1] * math.sin(yaw))
                angles[1] += -math.atan2(a_fwd, 9.80665)
                angles[1] -= lean0 + (lean1 - lean0) * s
                rates[1] -= (lean1 - lean0) * ds
        q = quaternion_wxyz_from_euler_zyx(angles[0], angles[1], angles[2])
        return VehicleState(
            time_s=t_s,
            q_ned_body_wxyz=q,
            rates_body_rad_s=np.array(rates),
            position_ned_m=pos,
            velocity_ned_m_s=vel,
            accel_ned_mps2=acc,
        )


def quaternion_wxyz_from_euler_zyx(roll: float, pitch: float, yaw: float) -> NDArray[np.float64]:
    """Aerospace Z-Y'-X'' (yaw, then pitch, then roll) angles → unit quaternion (w, x, y, z)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def euler_zyx_from_quaternion_wxyz(q: NDArray[np.float64]) -> tuple[float, float, float]:
    """Unit quaternion (w, x, y, z) → (roll, pitch, yaw) rad, Z-Y'-X''."""
    w, x, y, z = (float(v) for v in q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw
