"""Mission following: which payload actions a downloaded mission makes due, and when.

Autopilots reject our USER commands in missions and never forward DO items to a companion
(``AUTOPILOTS.md``), so the app downloads the mission and follows MISSION_CURRENT: when NAV item
``k`` starts, the payload items between ``k`` and the next NAV item are due (ArduPilot runs
those DO items as ``k`` starts), and ``k`` itself if it is one of ours (NAV_SCRIPT_TIME).

Mapping (:func:`payload_command_for_item`), every result expressed as one of our commands
31010–31014 (ARM_SET_CONFIGURATION, ARM_SET_TIP_POSITION, ARM_PERCH, ARM_TARE, ARM_MODE):

- DO_SEND_SCRIPT_MESSAGE (217), ArduPilot: p1 = 31010..31014, p2..p4 = its p1..p3 → that
  command.
- NAV_SCRIPT_TIME (42702), ArduPilot: p1 = 31012, p2 timeout s, p3 contact threshold N,
  p4 approach θ deg → perch start, released by itself at timeout − release time.
- NAV_SCRIPT_TIME (42702), ArduPilot: p1 = 31010, p2 timeout s, p3 θ deg, p4 δ deg → set
  configuration (the mission waits the timeout).
- DO_GRIPPER (211), both: p2 = 1 grab / 0 release → perch start / release.
- DO_SET_ACTUATOR (187), PX4: p1 = θ/θ_max, p2 = δ/180° (NaN = unchanged) → set configuration.

This module is pure: it takes items and MISSION_CURRENT values, returns commands.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

CMD_ARM_SET_CONFIGURATION = 31010
CMD_ARM_SET_TIP_POSITION = 31011
CMD_ARM_PERCH = 31012
CMD_ARM_TARE = 31013
CMD_ARM_MODE = 31014
OUR_COMMANDS = frozenset(range(31010, 31015))

MAV_CMD_NAV_LAST = 95
MAV_CMD_NAV_SCRIPT_TIME = 42702
MAV_CMD_NAV_ATTITUDE_TIME = 42703
MAV_CMD_DO_SET_ACTUATOR = 187
MAV_CMD_DO_GRIPPER = 211
MAV_CMD_DO_SEND_SCRIPT_MESSAGE = 217

MISSION_STATE_ACTIVE = 3

PERCH_ABORT, PERCH_START, PERCH_RELEASE = 0.0, 1.0, 2.0


def is_nav_command(command: int) -> bool:
    """NAV commands (the only ones MISSION_CURRENT shows)."""
    return command <= MAV_CMD_NAV_LAST or command in (MAV_CMD_NAV_SCRIPT_TIME,
                                                       MAV_CMD_NAV_ATTITUDE_TIME)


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
    if c == MAV_CMD_DO_SEND_SCRIPT_MESSAGE and int(item.param1) in OUR_COMMANDS \
            and item.param1 == int(item.param1):
        return PayloadCommand(int(item.param1), (item.param2, item.param3, item.param4, NAN),
                              src, item.seq)
    if c == MAV_CMD_NAV_SCRIPT_TIME and item.param1 == CMD_ARM_PERCH:
        hold = max(0.1, item.param2 - release_time_s) if item.param2 > 0 else None
        thr = item.param3 if item.param3 > 0 else NAN
        theta = item.param4 if item.param4 > 0 else NAN
        return PayloadCommand(CMD_ARM_PERCH, (PERCH_START, thr, theta, NAN), src, item.seq,
                              hold_s=hold)
    if c == MAV_CMD_NAV_SCRIPT_TIME and item.param1 == CMD_ARM_SET_CONFIGURATION:
        return PayloadCommand(CMD_ARM_SET_CONFIGURATION, (item.param3, item.param4, NAN, NAN),
                              src, item.seq)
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
