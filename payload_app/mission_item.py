"""A mission item to upload or store, as MISSION_ITEM_INT carries it: what plan files load
into (:mod:`payload_app.mission_plans`), ArduPilot's storage keeps
(:mod:`payload_app.ardupilot_storage`) and the mocked autopilots hold. Its own module because
all three use it and the plans check themselves against the storage."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.mission import GLOBAL_FRAMES, item_from_message

__all__ = ["MissionItem"]


@dataclass(frozen=True, slots=True)
class MissionItem:
    """A mission item as MISSION_ITEM_INT carries it (x, y lat/lon ·1e7 for global frames)."""

    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    frame: int = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    autocontinue: int = 1

    @classmethod
    def from_message(cls, m: Any) -> MissionItem:
        """From a received MISSION_ITEM_INT (or legacy MISSION_ITEM), decoded as the bridge's
        mission download decodes it (:func:`mavlink_bridge.mission.item_from_message`)."""
        it = item_from_message(m)
        return cls(command=it.command, param1=it.param1, param2=it.param2, param3=it.param3,
                   param4=it.param4, x=it.x, y=it.y, z=it.z, frame=it.frame,
                   autocontinue=it.autocontinue)

    @classmethod
    def from_plan_fields(cls, frame: int, command: int, params: Sequence[float],
                         autocontinue: int = 1) -> MissionItem:
        """From p1..p7 as plan files hold them (p5/p6 lat/lon in degrees for global frames)."""
        p = [math.nan if v is None else float(v) for v in params]
        scale = 1e7 if frame in GLOBAL_FRAMES else 1.0
        x, y = (0 if not math.isfinite(v) else round(v * scale) for v in (p[4], p[5]))
        z = p[6] if math.isfinite(p[6]) else 0.0
        return cls(command=command, param1=p[0], param2=p[1], param3=p[2], param4=p[3],
                   x=x, y=y, z=z, frame=frame, autocontinue=autocontinue)
