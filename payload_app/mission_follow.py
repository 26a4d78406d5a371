"""Mission following: which payload actions a downloaded mission makes due, and when.

Autopilots reject our USER commands in missions and never forward DO items to a companion
(``AUTOPILOTS.md``), so the app downloads the mission and follows MISSION_CURRENT: when NAV item
``k`` starts, the payload items between ``k`` and the next NAV item are due (ArduPilot runs
those DO items as ``k`` starts), and ``k`` itself if it is one of ours (NAV_SCRIPT_TIME).

What is read is what the autopilot *stored* (a download), so every field we use is designed for
ArduPilot's storage widths (AP_Mission's packed items):

- DO_SEND_SCRIPT_MESSAGE (217), ArduPilot: p1 (stored uint16) = one of our command ids
  31010..31014, p2..p4 (stored float) = that command's p1..p3 → that command. A perch start
  (31012, p2 = 1) reads p3 threshold / p4 approach θ 0 as "configured", as the perch item.
  - 36 perch reached while a perch runs (started on the way in by such a DO item): it joins
    that perch and only sets its release (:class:`payload_app.perch.StartPerch`).
- NAV_SCRIPT_TIME (42702), ArduPilot: ``command`` (stored **uint8**) = an action code, the low
  byte of our command id (:data:`NAV_SCRIPT_TIME_ACTIONS`: 34 set configuration, 36 perch,
  37 tare, 38 mode); ``timeout_s`` (uint8, ≤ 255 s); arg1/arg2 (float16) the action's
  arguments. A full-width autopilot may also send the command id itself (31012): accepted, and
  ArduPilot turns an uploaded 31012 into its low byte 36 anyway.

  - 36 perch: timeout = perch time s, arg1 contact threshold N (0 = configured), arg2 approach
    θ deg (0 = configured) → perch start, released by itself at timeout − release time.
  - 34 set configuration: arg1 θ deg, arg2 δ deg (the mission waits the timeout).
  - 37 tare; 38 mode: arg1 = 0 limp, 1 hold, 2 stow.
- DO_GRIPPER (211), both: p2 (uint8) = 1 grab / 0 release → perch start / release.
- DO_SET_ACTUATOR (187), PX4: p1 = θ/θ_max, p2 = δ/180° (NaN = unchanged) → set configuration.

This module is pure: it takes items and MISSION_CURRENT values, returns commands.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

# ``all`` (which includes ardupilotmega.xml): mavutil has loaded it anyway; ardupilotmega's
# own module would be 6 MB more
from pymavlink.dialects.v20 import all as _mav

from mavlink_bridge.commands import (
    CMD_ARM_MODE,
    CMD_ARM_PERCH,
    CMD_ARM_SET_CONFIGURATION,
    CMD_ARM_SET_TIP_POSITION,
    CMD_ARM_TARE,
)
from mavlink_bridge.mission import MAV_CMD_NAV_SCRIPT_TIME, is_nav_command

__all__ = [
    "NAV_SCRIPT_TIME_ACTIONS", "NAV_SCRIPT_TIME_MAX_TIMEOUT_S", "OUR_COMMANDS",
    "MissionEntry", "MissionFollower", "PayloadCommand", "due_commands",
    "nav_script_time_code", "payload_command_for_item",
]

OUR_COMMANDS = frozenset({CMD_ARM_SET_CONFIGURATION, CMD_ARM_SET_TIP_POSITION, CMD_ARM_PERCH,
                          CMD_ARM_TARE, CMD_ARM_MODE})

MAV_CMD_DO_SET_ACTUATOR = _mav.MAV_CMD_DO_SET_ACTUATOR
MAV_CMD_DO_GRIPPER = _mav.MAV_CMD_DO_GRIPPER
MAV_CMD_DO_SEND_SCRIPT_MESSAGE = _mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE

MISSION_STATE_ACTIVE = 3

PERCH_ABORT, PERCH_START, PERCH_RELEASE = 0.0, 1.0, 2.0

#: ArduPilot stores NAV_SCRIPT_TIME's timeout as uint8: a longer one wraps (300 s → 44 s).
NAV_SCRIPT_TIME_MAX_TIMEOUT_S = 255


def nav_script_time_code(command: int) -> int:
    """The NAV_SCRIPT_TIME action code of one of our commands: its low byte (ArduPilot stores
    the field as uint8, so an uploaded 31012 comes back as 36 = 31012 & 0xFF)."""
    return command & 0xFF


#: NAV_SCRIPT_TIME ``command`` (uint8) → our command it stands for.
NAV_SCRIPT_TIME_ACTIONS: dict[int, int] = {
    nav_script_time_code(c): c
    for c in (CMD_ARM_SET_CONFIGURATION, CMD_ARM_PERCH, CMD_ARM_TARE, CMD_ARM_MODE)
}
assert len(NAV_SCRIPT_TIME_ACTIONS) == 4 and max(NAV_SCRIPT_TIME_ACTIONS) < 256


def _script_time_action(p1: float) -> int | None:
    """Our command for a NAV_SCRIPT_TIME ``command`` field: the action code as stored by
    ArduPilot, or (an autopilot that keeps the full width) the command id itself."""
    if not math.isfinite(p1) or p1 != int(p1):
        return None
    code = int(p1)
    if code in NAV_SCRIPT_TIME_ACTIONS:
        return NAV_SCRIPT_TIME_ACTIONS[code]
    if code in NAV_SCRIPT_TIME_ACTIONS.values():
        return code
    return None


@dataclass(frozen=True, slots=True)
class MissionEntry:
    """The parts of a mission item we look at."""

    seq: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0


@dataclass(frozen=True, slots=True)
class PayloadCommand:
    """One of our commands to run, with its COMMAND_LONG params p1..p4 (NaN = default).

    ``hold_s``: for a perch started by NAV_SCRIPT_TIME, release after this long perched.
    ``seq``: the mission item it came from (None for a COMMAND_LONG).
    """

    command: int
    params: tuple[float, float, float, float]
    source: str
    seq: int | None = None
    hold_s: float | None = None
    #: which params may be NaN for "not given" (the current value or the configured default);
    #: a NaN anywhere else came from the item itself and is refused like a COMMAND_LONG's
    defaultable: tuple[bool, bool, bool, bool] = (True, True, True, True)

    def same_action(self, other: PayloadCommand) -> bool:
        def eq(a: float, b: float) -> bool:  # NaN = "not given": matches anything
            return math.isnan(a) or math.isnan(b) or abs(a - b) < 1e-3
        return self.command == other.command and all(
            eq(a, b) for a, b in zip(self.params, other.params, strict=True))


NAN = float("nan")


def payload_command_for_item(
    item: MissionEntry, *, theta_max_deg: float, release_time_s: float = 0.0
) -> PayloadCommand | None:
    """Our command for one mission item, or None if the item is not for the payload.

    ``release_time_s``: how long release + stow take, subtracted from a NAV_SCRIPT_TIME
    timeout so the arm is clear when the autopilot moves on.
    """
    src = f"mission item {item.seq}"
    c = item.command
    if c == MAV_CMD_DO_SEND_SCRIPT_MESSAGE and item.param1 == CMD_ARM_PERCH \
            and item.param2 == PERCH_START:
        # a perch start, as the perch item reads it: threshold / θ 0 = the payload's own
        thr = item.param3 if item.param3 > 0 else NAN
        theta = item.param4 if item.param4 > 0 else NAN
        return PayloadCommand(CMD_ARM_PERCH, (PERCH_START, thr, theta, NAN), src, item.seq)
    if c == MAV_CMD_DO_SEND_SCRIPT_MESSAGE and int(item.param1) in OUR_COMMANDS \
            and item.param1 == int(item.param1):
        return PayloadCommand(int(item.param1), (item.param2, item.param3, item.param4, NAN),
                              src, item.seq, defaultable=(False, False, False, True))
    if c == MAV_CMD_NAV_SCRIPT_TIME:
        action = _script_time_action(item.param1)
        if action == CMD_ARM_PERCH:
            hold = max(0.1, item.param2 - release_time_s) if item.param2 > 0 else None
            thr = item.param3 if item.param3 > 0 else NAN
            theta = item.param4 if item.param4 > 0 else NAN
            return PayloadCommand(CMD_ARM_PERCH, (PERCH_START, thr, theta, NAN), src, item.seq,
                                  hold_s=hold)
        if action == CMD_ARM_SET_CONFIGURATION:
            return PayloadCommand(CMD_ARM_SET_CONFIGURATION,
                                  (item.param3, item.param4, NAN, NAN), src, item.seq)
        if action == CMD_ARM_TARE:
            return PayloadCommand(CMD_ARM_TARE, (NAN, NAN, NAN, NAN), src, item.seq)
        if action == CMD_ARM_MODE:
            return PayloadCommand(CMD_ARM_MODE, (item.param3, NAN, NAN, NAN), src, item.seq)
        return None
    if c == MAV_CMD_DO_GRIPPER:
        action = PERCH_START if item.param2 >= 0.5 else PERCH_RELEASE
        return PayloadCommand(CMD_ARM_PERCH, (action, NAN, NAN, NAN), src, item.seq)
    if c == MAV_CMD_DO_SET_ACTUATOR:
        theta = item.param1 * theta_max_deg if math.isfinite(item.param1) else NAN
        delta = item.param2 * 180.0 if math.isfinite(item.param2) else NAN
        if math.isnan(theta) and math.isnan(delta):
            return None
        return PayloadCommand(CMD_ARM_SET_CONFIGURATION, (theta, delta, NAN, NAN), src, item.seq)
    return None


def due_commands(
    mission: Sequence[MissionEntry], nav_seq: int, *, theta_max_deg: float,
    release_time_s: float = 0.0,
) -> list[PayloadCommand]:
    """The payload commands that become due when NAV item ``nav_seq`` starts, in order."""
    by_seq = {it.seq: it for it in mission}
    out: list[PayloadCommand] = []
    first = by_seq.get(nav_seq)
    if first is not None:
        cmd = payload_command_for_item(first, theta_max_deg=theta_max_deg,
                                       release_time_s=release_time_s)
        if cmd is not None:
            out.append(cmd)
    seq = nav_seq + 1
    while seq in by_seq and not is_nav_command(by_seq[seq].command):
        cmd = payload_command_for_item(by_seq[seq], theta_max_deg=theta_max_deg,
                                       release_time_s=release_time_s)
        if cmd is not None:
            out.append(cmd)
        seq += 1
    return out


@dataclass
class MissionFollower:
    """Tracks the downloaded mission and MISSION_CURRENT; says what is due and when to
    (re-)download.

    Nothing is triggered for the NAV item already running when we first see the mission
    active (joining mid-item: we do not know how long ago its items were due); items become
    due when MISSION_CURRENT moves to a new NAV item or the mission becomes active.

    Autopilots that stream MISSION_CURRENT (ArduPilot, PX4: we ask for 1 Hz) show it within a
    second or two of the download. One that sends it only when the item changes (MAVSDK's
    mission server) shows nothing until the mission moves: if ``quiet_after_download_s``
    passed after the download with no MISSION_CURRENT at all, the first one is such a change,
    and its items are due (else the first item of a mission started after we came up would be
    skipped as "joined mid-item"). The quiet time counts from the first download of the
    mission as it stands: a periodic refresh that brings the same items back does not restart
    it (with ``refresh_s`` = 3 s it would otherwise be open only 0.5 s in every 3 s, and the
    first change would be missed at random).
    """

    theta_max_deg: float
    release_time_s: float = 0.0
    refresh_s: float = 30.0
    dedupe_window_s: float = 2.0
    quiet_after_download_s: float = 2.5  # > 2 periods of a 1 Hz MISSION_CURRENT stream
    mission: list[MissionEntry] | None = None
    downloaded_at_s: float | None = None
    first_downloaded_at_s: float | None = None  # of the mission as it stands (refreshes kept)
    _last: tuple[int, bool] | None = None
    _want_download: bool = True
    _recent: list[tuple[float, PayloadCommand]] = field(default_factory=list)
    _block: set[int] = field(default_factory=set)  # seqs run since the last NAV item began
    #: PX4 personality (see the section at the end): DO items are due when reached
    do_items_when_reached: bool = False

    def set_mission(self, items: Iterable[MissionEntry], now_s: float) -> None:
        mission = sorted(items, key=lambda i: i.seq)
        if mission != self.mission or self.first_downloaded_at_s is None:
            self.first_downloaded_at_s = now_s
        self.mission = mission
        self.downloaded_at_s = now_s
        self._want_download = False

    def invalidate(self) -> None:
        """Forget the mission (autopilot rebooted / link lost): download again."""
        self._want_download = True

    def needs_download(self, now_s: float) -> bool:
        if self._want_download or self.mission is None:
            return True
        return self.refresh_s > 0 and self.downloaded_at_s is not None and \
            now_s - self.downloaded_at_s >= self.refresh_s

    def on_mission_current(
        self, seq: int, total: int, mission_state: int, now_s: float
    ) -> list[PayloadCommand]:
        """Feed one MISSION_CURRENT; returns the commands newly due (usually none).

        ``mission_state`` 0 (unknown, old autopilots) counts as active when the vehicle is on
        an item other than 0.
        """
        active = mission_state == MISSION_STATE_ACTIVE or (mission_state == 0 and seq > 0)
        if self.mission is not None and total > 0 and total != len(self.mission):
            self._want_download = True
            self._last = (-1, False)  # a new mission: its next active item is due
        if self.mission is None or self._want_download:
            # Keep the state from before the download so a change during it is not lost.
            if self._last is None:
                self._last = (seq, active)
            return []
        previous = self._last
        self._last = (seq, active)
        if previous is None and self.first_downloaded_at_s is not None and \
                now_s - self.first_downloaded_at_s >= self.quiet_after_download_s:
            previous = (-1, False)  # silent until now: this message is a change
        if previous is None or not active or previous == (seq, True):
            return []
        if self.do_items_when_reached:
            due = due_commands_reached(self.mission, previous, seq,
                                       theta_max_deg=self.theta_max_deg,
                                       release_time_s=self.release_time_s)
            self._recent.extend((now_s, cmd) for cmd in due)
            return due
        due = due_commands(self.mission, seq, theta_max_deg=self.theta_max_deg,
                           release_time_s=self.release_time_s)
        current = next((it for it in self.mission if it.seq == seq), None)
        if current is not None and not is_nav_command(current.command):
            # PX4 / MAVSDK step MISSION_CURRENT onto DO items too: those were due (and run)
            # when their NAV item started, so do not run them a second time.
            due = [c for c in due if c.seq not in self._block]
            self._block.update(c.seq for c in due)
        else:
            self._block = {c.seq for c in due}
        for cmd in due:
            self._recent.append((now_s, cmd))
        return due

    def is_duplicate(self, cmd: PayloadCommand, now_s: float) -> bool:
        """True if ``cmd`` (e.g. a COMMAND_LONG that PX4 re-sent for a mission item) repeats a
        command the mission triggered within the dedupe window."""
        self._recent = [(t, c) for t, c in self._recent if now_s - t <= self.dedupe_window_s]
        return any(c.same_action(cmd) for _t, c in self._recent)


# ---------------------------------------------------------------------------- PX4 personality
# Seen on PX4 SITL (README, "Missions: payload items"): a DO item runs only once the NAV item
# before it is reached (ArduPilot runs them as that NAV item starts), MISSION_CURRENT steps
# onto DO items, but two items run in the same cycle show only the later one (4 → 6 over a
# DO_GRIPPER at 5). So on PX4 the payload items from just after the previous MISSION_CURRENT
# up to the new one are due, in order.


def due_commands_reached(
    mission: Sequence[MissionEntry], previous: tuple[int, bool], seq: int, *,
    theta_max_deg: float, release_time_s: float = 0.0,
) -> list[PayloadCommand]:
    """PX4: the payload commands due when MISSION_CURRENT moves from ``previous`` (seq,
    active) to ``seq``: items after the previous one up to ``seq`` if the mission moved on,
    else (it just became active, or went back) item ``seq`` alone."""
    prev_seq, prev_active = previous
    first = prev_seq + 1 if prev_active and seq > prev_seq else seq
    out: list[PayloadCommand] = []
    for item in sorted(mission, key=lambda i: i.seq):
        if first <= item.seq <= seq:
            cmd = payload_command_for_item(item, theta_max_deg=theta_max_deg,
                                           release_time_s=release_time_s)
            if cmd is not None:
                out.append(cmd)
    return out
