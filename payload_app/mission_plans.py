"""Mission plan files users load into their GCS, and what the payload makes of them.

Two formats, both as the ground stations write them:

- QGroundControl ``.plan`` (JSON; ``mission.items`` of ``SimpleItem``; ``params`` are p1..p7
  with ``null`` for NaN; the home position is ``plannedHomePosition``, not an item);
- Mission Planner ``.waypoints`` (``QGC WPL 110``: one tab-separated line per item, ``seq
  current frame command p1 p2 p3 p4 lat lon alt autocontinue``; line 0 is home).

:func:`load_plan` returns the items as a GCS uploads them (MISSION_ITEM_INT: lat/lon · 1e7 in
x/y for global frames; seq 0 = home), :func:`payload_actions` the payload commands the app
reads from them (:mod:`payload_app.mission_follow`'s mapping), and :func:`check_plan` what would
not survive ArduPilot's storage (:mod:`payload_app.ardupilot_storage`) or changes meaning there.
The example plans shipped in ``configs/missions/`` are loaded by the tests and by the demo.

:func:`perching_mission` builds a perching mission for a bar (ArduPilot: a ``NAV_SCRIPT_TIME``
perch item; PX4: ``DO_GRIPPER`` grab/release around a waypoint hold), and :func:`to_qgc_plan` /
:func:`to_waypoints` write items back into the two file formats (what ``parse_*`` reads).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from continuum_payload.errors import PayloadInitError
from mavlink_bridge.commands import CMD_ARM_MODE, CMD_ARM_PERCH
from mavlink_bridge.mission import GLOBAL_FRAMES
from payload_app.ardupilot_storage import store
from payload_app.mission_follow import (
    NAV_SCRIPT_TIME_MAX_TIMEOUT_S,
    PERCH_START,
    MissionEntry,
    PayloadCommand,
    nav_script_time_code,
    payload_command_for_item,
)
from payload_app.mission_item import MissionItem

__all__ = ["AUTOPILOTS", "MissionItem", "PlanError", "check_plan", "load_plan",
           "parse_qgc_plan", "parse_waypoints", "payload_actions", "perch_script_time_item",
           "perching_mission", "to_qgc_plan", "to_waypoints"]



class PlanError(PayloadInitError, ValueError):
    """A plan file that cannot be read (the message names the file and the item)."""


def _num(v: Any, where: str) -> float:
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise PlanError(f"{where}: {v!r} is not a number")
    return float(v)


def parse_qgc_plan(text: str, name: str = "<plan>") -> list[MissionItem]:
    """A QGroundControl ``.plan``; item 0 is the planned home position."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise PlanError(f"{name}: not JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise PlanError(f"{name}: not a QGroundControl plan (fileType != 'Plan')")
    mission = doc.get("mission") or {}
    home = mission.get("plannedHomePosition") or [0.0, 0.0, 0.0]
    if len(home) != 3:
        raise PlanError(f"{name}: plannedHomePosition must be [lat, lon, alt]")
    items = [MissionItem.from_plan_fields(
        mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_NAV_WAYPOINT,
        [0, 0, 0, 0, *(_num(v, f"{name}: home") for v in home)])]
    for i, it in enumerate(mission.get("items") or [], start=1):
        where = f"{name}: item {i}"
        if it.get("type") != "SimpleItem":
            raise PlanError(f"{where}: {it.get('type')!r} items are not supported "
                            "(only SimpleItem)")
        params = it.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise PlanError(f"{where}: params must be a list of 7 numbers or null")
        items.append(MissionItem.from_plan_fields(
            int(_num(it.get("frame"), where)), int(_num(it.get("command"), where)),
            [_num(v, where) for v in params], int(bool(it.get("autoContinue", True)))))
    return items


def parse_waypoints(text: str, name: str = "<waypoints>") -> list[MissionItem]:
    """A Mission Planner ``.waypoints`` (QGC WPL 110); line 0 after the header is home."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines or not lines[0].startswith("QGC WPL 110"):
        raise PlanError(f"{name}: the first line must be 'QGC WPL 110'")
    items: list[MissionItem] = []
    for n, line in enumerate(lines[1:], start=2):
        f = line.split("\t")
        if len(f) != 12:
            raise PlanError(f"{name}: line {n}: expected 12 tab-separated fields, got {len(f)}")
        try:
            seq, frame, command, autocontinue = int(f[0]), int(f[2]), int(f[3]), int(f[11])
            params = [float(v) for v in f[4:11]]
        except ValueError as e:
            raise PlanError(f"{name}: line {n}: {e}") from None
        if seq != len(items):
            raise PlanError(f"{name}: line {n}: seq {seq}, expected {len(items)}")
        items.append(MissionItem.from_plan_fields(frame, command, params, autocontinue))
    if not items:
        raise PlanError(f"{name}: no items (not even home)")
    return items


def load_plan(path: str | Path) -> list[MissionItem]:
    """Read a ``.plan`` or ``.waypoints`` file (by its suffix); seq 0 = home."""
    p = Path(path)
    text = p.read_text(encoding="utf-8")
    if p.suffix == ".plan":
        return parse_qgc_plan(text, p.name)
    if p.suffix in (".waypoints", ".txt", ".mission"):
        return parse_waypoints(text, p.name)
    raise PlanError(f"{p.name}: unknown plan format (use .plan or .waypoints)")


def payload_actions(items: Sequence[MissionItem], *, theta_max_deg: float,
                    release_time_s: float = 0.0) -> list[PayloadCommand]:
    """The payload command each item stands for (items not for the payload left out)."""
    out = []
    for seq, it in enumerate(items):
        cmd = payload_command_for_item(
            MissionEntry(seq, it.command, it.param1, it.param2, it.param3, it.param4),
            theta_max_deg=theta_max_deg, release_time_s=release_time_s)
        if cmd is not None:
            out.append(cmd)
    return out


def check_plan(items: Sequence[MissionItem], *, theta_max_deg: float = 90.0) -> list[str]:
    """Problems ArduPilot's storage would cause, one line each (empty: the plan is fine).

    An item ArduPilot refuses, a NAV_SCRIPT_TIME timeout over 255 s (it wraps), and a payload
    item whose action reads differently after storage (e.g. an argument beyond float16).
    """

    problems = []
    for seq, it in enumerate(items[1:], start=1):
        stored = store(it)
        if isinstance(stored, int):
            problems.append(f"item {seq}: command {it.command} refused by ArduPilot "
                            f"(MAV_MISSION_RESULT {stored})")
            continue
        if it.command == mav.MAV_CMD_NAV_SCRIPT_TIME and \
                not 0 <= it.param2 <= NAV_SCRIPT_TIME_MAX_TIMEOUT_S:
            problems.append(f"item {seq}: NAV_SCRIPT_TIME timeout {it.param2:g} s is not "
                            f"0..{NAV_SCRIPT_TIME_MAX_TIMEOUT_S} s (stored as uint8: "
                            f"{stored.param2:g} s)")
        before = payload_actions([MissionItem(0), it], theta_max_deg=theta_max_deg)
        after = payload_actions([MissionItem(0), stored], theta_max_deg=theta_max_deg)
        if len(before) != len(after) or not all(
                _close_action(a, b) for a, b in zip(before, after, strict=True)):
            problems.append(f"item {seq}: the payload action changes in ArduPilot's storage "
                            f"({_describe(before)} → {_describe(after)})")
    return problems


def _close_action(a: PayloadCommand, b: PayloadCommand) -> bool:
    """Same command, same params within float16 precision (NaN = NaN)."""
    def close(u: float, v: float) -> bool:
        if math.isnan(u) or math.isnan(v):
            return math.isnan(u) and math.isnan(v)
        return math.isclose(u, v, rel_tol=1e-3, abs_tol=1e-3)
    return a.command == b.command and all(
        close(u, v) for u, v in zip(a.params, b.params, strict=True)) and (
        (a.hold_s is None) == (b.hold_s is None)
        and (a.hold_s is None or b.hold_s is None or close(a.hold_s, b.hold_s)))


def _describe(cmds: Sequence[PayloadCommand]) -> str:
    if not cmds:
        return "none"
    return ", ".join(f"{c.command}{tuple(round(p, 3) for p in c.params)}"
                     + (f" for {c.hold_s:g} s" if c.hold_s is not None else "") for c in cmds)


def same_actions(a: Sequence[PayloadCommand], b: Sequence[PayloadCommand]) -> bool:
    """Two action lists equal item by item (seq, command, params within float16 precision)."""
    return len(a) == len(b) and all(
        x.seq == y.seq and _close_action(x, y) for x, y in zip(a, b, strict=True))


# ------------------------------------------------------------------ writing plans
AUTOPILOTS = ("ardupilot", "px4")
#: QGroundControl's firmwareType (MAV_AUTOPILOT) per autopilot.
_FIRMWARE_TYPE = {"ardupilot": mav.MAV_AUTOPILOT_ARDUPILOTMEGA, "px4": mav.MAV_AUTOPILOT_PX4}
EARTH_RADIUS_M = 6378137.0  # WGS-84 equatorial; the legs are metres long, a flat earth is fine
DRIVE_MODE_STOW = 2.0  # ARM_MODE p1 (mavlink_bridge.api.DriveMode.STOW)


def offset_deg(lat_deg: float, lon_deg: float, bearing_deg: float,
               distance_m: float) -> tuple[float, float]:
    """The point ``distance_m`` from (lat, lon) along ``bearing_deg`` (from north, clockwise),
    on a locally flat earth."""
    b = math.radians(bearing_deg)
    dlat = distance_m * math.cos(b) / EARTH_RADIUS_M
    dlon = distance_m * math.sin(b) / (EARTH_RADIUS_M * math.cos(math.radians(lat_deg)))
    return lat_deg + math.degrees(dlat), lon_deg + math.degrees(dlon)


def north_east_m(lat0_deg: float, lon0_deg: float, lat_deg: float,
                 lon_deg: float) -> tuple[float, float]:
    """Where (lat, lon) lies from (lat0, lon0): north and east in metres, on the locally flat
    earth of :func:`offset_deg` (its inverse)."""
    north = math.radians(lat_deg - lat0_deg) * EARTH_RADIUS_M
    east = math.radians(lon_deg - lon0_deg) * EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))
    return north, east


def perch_script_time_item(perch_time_s: float, threshold_n: float = 0.0,
                           approach_theta_deg: float = 0.0) -> MissionItem:
    """ArduPilot's perch item: NAV_SCRIPT_TIME with the perch action code (stored uint8),
    timeout = perch time (uint8 s), arg1 threshold N, arg2 approach θ deg (float16; 0 = the
    payload's configured value). The inverse of :mod:`payload_app.mission_follow`'s reading."""
    return MissionItem(command=mav.MAV_CMD_NAV_SCRIPT_TIME,
                       param1=nav_script_time_code(CMD_ARM_PERCH), param2=perch_time_s,
                       param3=threshold_n, param4=approach_theta_deg,
                       frame=mav.MAV_FRAME_MISSION)


def _nav(command: int, lat_deg: float, lon_deg: float, alt_m: float,
         hold_s: float = 0.0, yaw_deg: float = 0.0) -> MissionItem:
    return MissionItem(command=command, param1=hold_s, param4=yaw_deg, x=round(lat_deg * 1e7),
                       y=round(lon_deg * 1e7), z=alt_m, frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT)


#: ArduPilot plans: the final leg onto the bar, flown with the arm deployed (m/s)
APPROACH_SPEED_M_S = 0.2
#: ArduPilot plans: the hover at the approach point while the arm deploys (s)
DEPLOY_HOVER_S = 5.0
DEFAULT_STANDOFF_M = 1.5
_GROUND_SPEED = 1.0  # DO_CHANGE_SPEED p1


def change_speed_item(speed_m_s: float) -> MissionItem:
    """DO_CHANGE_SPEED: ground speed ``speed_m_s`` for the legs that follow, throttle as is."""
    return MissionItem(command=mav.MAV_CMD_DO_CHANGE_SPEED, param1=_GROUND_SPEED,
                       param2=speed_m_s, param3=-1.0, frame=mav.MAV_FRAME_MISSION)


def perching_mission(*, bar_lat_deg: float, bar_lon_deg: float, bar_alt_m: float,
                     heading_deg: float, perch_time_s: float, threshold_n: float,
                     autopilot: str, approach_theta_deg: float = 0.0,
                     standoff_m: float = DEFAULT_STANDOFF_M, above_bar_m: float = 0.3,
                     release_time_s: float = 6.0, home_alt_amsl_m: float = 0.0,
                     approach_speed_m_s: float = APPROACH_SPEED_M_S,
                     deploy_hover_s: float = DEPLOY_HOVER_S) -> list[MissionItem]:
    """A perching mission, home first (seq 0 = home at the approach point).

    The vehicle takes off, flies to the approach point ``standoff_m`` before the perch point
    (the bar ahead along ``heading_deg``), and on to the perch point ``above_bar_m`` above the
    bar's position (``bar_alt_m`` is relative to home): where the vehicle's base stops,
    the deployed arm's tip reaching ahead of it onto the bar. It perches for
    ``perch_time_s`` and leaves.

    - ArduPilot: the vehicle itself flies the arm onto the bar. At the approach point it hovers
      ``deploy_hover_s`` (NAV_DELAY) while the perch starts (``DO_SEND_SCRIPT_MESSAGE``
      31012: p2 1 = start, p3 threshold, p4 approach θ; 0 = the payload's own; the payload
      runs it as the hover starts): the arm deploys and watches for contact, compliant.
      ``DO_CHANGE_SPEED`` (before it: ArduCopter runs both as the hover ends) sets
      ``approach_speed_m_s`` for the final leg to the perch point, on which the arm meets the
      bar (CONTACT, then the grip: PERCHED). The leg ends at the perch point, so the vehicle
      stops there (the payload sends the autopilot nothing). There ``NAV_SCRIPT_TIME`` action
      36 (:func:`perch_script_time_item`) holds the mission for ``perch_time_s``: it joins
      the running perch, and the payload lets go of the bar (RELEASE) before it ends. The
      vehicle then backs off to the approach point, still at the approach speed, which frees
      the arm from the bar (the perch stows it), and lands there, the arm stowed again
      (``DO_SEND_SCRIPT_MESSAGE`` 31014 p2 = 2, as the landing starts). ArduCopter's own
      speed (WPNAV_SPEED) is back at the next start of AUTO.
    - PX4 (no NAV_SCRIPT_TIME; DO items run once the NAV item before them is reached):
      ``DO_GRIPPER`` grab after the approach point (the arm deploys on the way in), the
      perch point held for ``perch_time_s``, ``DO_GRIPPER`` release, the same point held
      ``release_time_s`` more so the arm is clear before the vehicle leaves. DO_GRIPPER
      carries no threshold or θ: the payload's PERCH_CONT_THR / PERCH_APPR_TH apply.

    Raises :class:`PlanError` for values the autopilot's storage cannot keep.
    """
    if autopilot not in AUTOPILOTS:
        raise PlanError(f"autopilot {autopilot!r}: use one of {', '.join(AUTOPILOTS)}")
    for name, value in (("bar latitude", bar_lat_deg), ("bar longitude", bar_lon_deg)):
        limit = 90.0 if "lat" in name else 180.0
        if not (math.isfinite(value) and -limit <= value <= limit):
            raise PlanError(f"{name} {value:g} deg is not within ±{limit:g} deg")
    for name, value, low in (("bar altitude", bar_alt_m, 0.5), ("standoff", standoff_m, 1.0),
                             ("height above the bar", above_bar_m, 0.0),
                             ("threshold", threshold_n, 0.0),
                             ("approach speed", approach_speed_m_s, 0.05),
                             ("deploy hover", deploy_hover_s, 1.0)):
        if not (math.isfinite(value) and value >= low):
            raise PlanError(f"{name} {value:g} must be at least {low:g}")
    if not math.isfinite(heading_deg):
        raise PlanError("approach heading must be a number of degrees")
    if not (math.isfinite(perch_time_s) and perch_time_s > 0):
        raise PlanError(f"perch time {perch_time_s:g} s must be positive")
    if autopilot == "ardupilot" and not (
            perch_time_s == int(perch_time_s) and 1 <= perch_time_s
            <= NAV_SCRIPT_TIME_MAX_TIMEOUT_S):
        raise PlanError(f"perch time {perch_time_s:g} s: ArduPilot keeps NAV_SCRIPT_TIME's "
                        f"timeout as whole seconds 1..{NAV_SCRIPT_TIME_MAX_TIMEOUT_S} (uint8)")
    alt = bar_alt_m + above_bar_m
    approach = offset_deg(bar_lat_deg, bar_lon_deg, heading_deg + 180.0, standoff_m)
    depart = offset_deg(bar_lat_deg, bar_lon_deg, heading_deg, standoff_m)
    home = MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT, x=round(approach[0] * 1e7),
                       y=round(approach[1] * 1e7), z=home_alt_amsl_m,
                       frame=mav.MAV_FRAME_GLOBAL)
    if autopilot == "ardupilot":
        # ArduCopter takes off where it is (lat/lon 0) and keeps no waypoint yaw
        takeoff = MissionItem(command=mav.MAV_CMD_NAV_TAKEOFF, z=alt,
                              frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT)
        to_approach = _nav(mav.MAV_CMD_NAV_WAYPOINT, *approach, alt)
        items = [
            home, takeoff, to_approach,
            MissionItem(command=mav.MAV_CMD_NAV_DELAY, param1=round(deploy_hover_s),
                        param2=-1.0, param3=-1.0, param4=-1.0, frame=mav.MAV_FRAME_MISSION),
            # first: ArduCopter runs these as the delay ends, and the next leg starts with
            # them; a speed set after the perch start came too late for it (SITL)
            change_speed_item(approach_speed_m_s),
            MissionItem(command=mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, param1=CMD_ARM_PERCH,
                        param2=PERCH_START, param3=threshold_n, param4=approach_theta_deg,
                        frame=mav.MAV_FRAME_MISSION),
            _nav(mav.MAV_CMD_NAV_WAYPOINT, bar_lat_deg, bar_lon_deg, alt),
            perch_script_time_item(perch_time_s, threshold_n, approach_theta_deg),
            _nav(mav.MAV_CMD_NAV_WAYPOINT, *approach, alt),
            _nav(mav.MAV_CMD_NAV_LAND, *approach, 0.0),
            MissionItem(command=mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, param1=CMD_ARM_MODE,
                        param2=DRIVE_MODE_STOW, frame=mav.MAV_FRAME_MISSION),
        ]
        problems = check_plan(items)
        if problems:
            raise PlanError("the plan would not survive ArduPilot's storage: "
                            + "; ".join(problems))
        return items
    # PX4: the take-off where the vehicle stands (the planned home), every leg facing the
    # approach heading (PX4 reads p4 as the yaw: 0 would turn it north)
    yaw = heading_deg % 360.0
    grab, release = (MissionItem(command=mav.MAV_CMD_DO_GRIPPER, param1=1.0, param2=g,
                                 frame=mav.MAV_FRAME_MISSION) for g in (1.0, 0.0))
    return [
        home, _nav(mav.MAV_CMD_NAV_TAKEOFF, *approach, alt, yaw_deg=yaw),
        _nav(mav.MAV_CMD_NAV_WAYPOINT, *approach, alt, yaw_deg=yaw), grab,
        _nav(mav.MAV_CMD_NAV_WAYPOINT, bar_lat_deg, bar_lon_deg, alt, hold_s=perch_time_s,
             yaw_deg=yaw),
        release,
        _nav(mav.MAV_CMD_NAV_WAYPOINT, bar_lat_deg, bar_lon_deg, alt, hold_s=release_time_s,
             yaw_deg=yaw),
        _nav(mav.MAV_CMD_NAV_WAYPOINT, *depart, alt, yaw_deg=yaw),
        _nav(mav.MAV_CMD_NAV_LAND, *depart, 0.0, yaw_deg=yaw),
    ]


def _plan_fields(it: MissionItem) -> list[float | None]:
    """p1..p7 as plan files hold them: lat/lon in degrees for global frames, NaN as null."""
    if it.frame in GLOBAL_FRAMES:  # degrees to the 1e-7 of the int fields (no 0.4999999…)
        x, y = round(it.x * 1e-7, 7), round(it.y * 1e-7, 7)
    else:
        x, y = float(it.x), float(it.y)
    values = [it.param1, it.param2, it.param3, it.param4, x, y, it.z]
    return [None if math.isnan(v) else float(v) for v in values]


def to_qgc_plan(items: Sequence[MissionItem], *, autopilot: str) -> str:
    """A QGroundControl ``.plan`` (item 0 = planned home), as :func:`parse_qgc_plan` reads."""
    home = _plan_fields(items[0])
    doc = {
        "fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "mission": {
            "version": 2, "firmwareType": _FIRMWARE_TYPE[autopilot], "vehicleType": 2,
            "cruiseSpeed": 15, "hoverSpeed": 5, "globalPlanAltitudeMode": 1,
            "plannedHomePosition": home[4:7],
            "items": [{"type": "SimpleItem", "autoContinue": bool(it.autocontinue),
                       "command": it.command, "doJumpId": seq, "frame": it.frame,
                       "params": _plan_fields(it)}
                      for seq, it in enumerate(items[1:], start=1)],
        },
    }
    return json.dumps(doc, indent=4) + "\n"


def to_waypoints(items: Sequence[MissionItem]) -> str:
    """A Mission Planner ``.waypoints`` (QGC WPL 110; line 0 = home), as
    :func:`parse_waypoints` reads."""
    lines = ["QGC WPL 110"]
    for seq, it in enumerate(items):
        fields = ["nan" if v is None else f"{v:.8f}" for v in _plan_fields(it)]
        lines.append("\t".join([str(seq), "1" if seq == 0 else "0", str(it.frame),
                                str(it.command), *fields, str(it.autocontinue)]))
    return "\n".join(lines) + "\n"
