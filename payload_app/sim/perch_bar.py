"""A perch bar fixed in the world (the autopilot's local NED frame), and its force on the tip.

The base-frame bar of :class:`~payload_app.sim.world.SimWorld` (a plane ``x = bar_x_m`` that a
scripted approach moves) knows nothing of where the vehicle is. This one does not move: it is a
horizontal bar across the approach at a fixed place (``demo --sitl`` puts it at the perch
waypoint), and the tip reaches it only where the vehicle really flew.

Geometry (all SI, local NED, the autopilot's LOCAL_POSITION_NED frame): the bar's near face is
a vertical rectangle centred on ``face_ned_m``, ``width_m`` long across the approach and
``height_m`` tall, facing the vehicle that flies towards it along ``approach_bearing_deg``
(from north, clockwise); the bar is ``depth_m`` deep behind its face. A tip behind the face
(penetration ``pen`` along the approach, ``0 < pen <= depth_m``) and within the face's
rectangle is pushed back against the approach with a linear spring, ``k·pen``, the same law as
the base-frame bar's. Elsewhere (beside, above, below, in front of or beyond the bar) there is
no force.

The tip in NED: ``p_tip_ned = p_base_ned + R_ned_base · p_tip_base``, with the arm's base at
the vehicle's reported position (the base's offset from the autopilot's origin is not
modelled) and ``R_ned_base = R_ned_body · R_body_base``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True, slots=True)
class WorldBar:
    """A horizontal perch bar across the approach, fixed in local NED (m, deg, N/m)."""

    face_ned_m: tuple[float, float, float]
    approach_bearing_deg: float = 0.0
    width_m: float = 1.0
    height_m: float = 0.2
    depth_m: float = 0.05
    stiffness_n_per_m: float = 60.0

    @property
    def approach_ned(self) -> NDArray[np.float64]:
        """Unit vector (NED) of the approach: into the bar's face."""
        b = math.radians(self.approach_bearing_deg)
        return np.array([math.cos(b), math.sin(b), 0.0])

    @property
    def along_ned(self) -> NDArray[np.float64]:
        """Unit vector (NED) along the bar: horizontal, across the approach."""
        b = math.radians(self.approach_bearing_deg)
        return np.array([-math.sin(b), math.cos(b), 0.0])


def bar_force_ned(bar: WorldBar, p_tip_ned_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Force of ``bar`` on a tip at ``p_tip_ned_m`` (3,), N in NED (pure)."""
    r = np.asarray(p_tip_ned_m, dtype=float) - np.asarray(bar.face_ned_m, dtype=float)
    a = bar.approach_ned
    pen = float(r @ a)
    if not 0.0 < pen <= bar.depth_m:
        return np.zeros(3)
    if abs(float(r @ bar.along_ned)) > 0.5 * bar.width_m or abs(float(r[2])) > 0.5 * bar.height_m:
        return np.zeros(3)
    return -bar.stiffness_n_per_m * pen * a


def tip_ned_m(p_tip_base_m: NDArray[np.float64], p_base_ned_m: NDArray[np.float64],
              R_ned_base: NDArray[np.float64]) -> NDArray[np.float64]:
    """The tip at ``p_tip_base_m`` (base frame) in NED, the base at ``p_base_ned_m``."""
    return (np.asarray(p_base_ned_m, dtype=float)
            + np.asarray(R_ned_base, dtype=float) @ np.asarray(p_tip_base_m, dtype=float))


def bar_force_base(bar: WorldBar, p_tip_base_m: NDArray[np.float64],
                   p_base_ned_m: NDArray[np.float64], R_ned_base: NDArray[np.float64]
                   ) -> NDArray[np.float64]:
    """Force of ``bar`` on the tip, N in the arm's base frame (what the plant is given)."""
    f_ned = bar_force_ned(bar, tip_ned_m(p_tip_base_m, p_base_ned_m, R_ned_base))
    return np.asarray(R_ned_base, dtype=float).T @ f_ned
