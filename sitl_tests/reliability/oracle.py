"""What the specification (INTERFACES.md) says must happen to a command, written independently
of the bridge's own checks, plus the recording payload handler the campaign drives.

A command "reaches the arm" only if it is addressed to our component, is one of the motion
commands, and every parameter the command uses is finite and in range. Everything else must
be DENIED/UNSUPPORTED (if addressed to us) or ignored, and never reach the handler.
"""

from __future__ import annotations

import math
import threading
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from mavlink_bridge import dialect
from mavlink_bridge.api import (
    ActionReporter,
    CommandOutcome,
    CommandRequest,
    ModeRequest,
    PayloadHandlerBase,
    PerchAction,
    PerchRequest,
    SetConfigurationRequest,
    SetTipPositionRequest,
    TareRequest,
)

OUR_SYSTEM_ID = 1
OUR_COMPONENT_ID = 191
THETA_MAX_DEG = 90.0  # ARM_THETA_MAX default
MOVE_TIME_MAX_S = 30.0  # CMD_MOVE_T_MAX default
ARM_LENGTH_MM = 222.0  # ArmParams().length_m
CONTACT_MAX_N = 50.0

# the numbers are the dialect's (one place); which commands move the arm is the oracle's own
_mav = dialect.load()
ARM_SET_CONFIGURATION: int = _mav.ARM_CMD_SET_CONFIGURATION
ARM_SET_TIP_POSITION: int = _mav.ARM_CMD_SET_TIP_POSITION
ARM_PERCH: int = _mav.ARM_CMD_PERCH
ARM_TARE: int = _mav.ARM_CMD_TARE
ARM_MODE: int = _mav.ARM_CMD_MODE
ARM_CONTROL: int = _mav.ARM_CMD_CONTROL
DO_GRIPPER: int = _mav.MAV_CMD_DO_GRIPPER
SET_MESSAGE_INTERVAL: int = _mav.MAV_CMD_SET_MESSAGE_INTERVAL
REQUEST_MESSAGE: int = _mav.MAV_CMD_REQUEST_MESSAGE
DIALECT = {ARM_SET_CONFIGURATION, ARM_SET_TIP_POSITION, ARM_PERCH, ARM_TARE, ARM_MODE,
           ARM_CONTROL}
MOTION = {ARM_SET_CONFIGURATION, ARM_SET_TIP_POSITION, ARM_PERCH, ARM_TARE, ARM_MODE,
          DO_GRIPPER}


def addressed_to_us(target_system: int, target_component: int, command: int) -> bool:
    if target_system not in (0, OUR_SYSTEM_ID):
        return False
    return target_component == OUR_COMPONENT_ID or (target_component == 0 and command in DIALECT)


def _fin(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _enum(value: float, n: int) -> bool:
    return math.isfinite(value) and value == int(value) and 0 <= int(value) < n


def motion_is_valid(command: int, p: tuple[float, ...]) -> bool:
    """Would a correct implementation move the arm for this (addressed) command?"""
    p1, p2, p3, p4 = p[:4]
    if command == ARM_SET_CONFIGURATION:
        return _fin(p1, p2, p3) and 0.0 <= p1 <= THETA_MAX_DEG and 0.0 < p3 <= MOVE_TIME_MAX_S
    if command == ARM_SET_TIP_POSITION:
        return (_fin(p1, p2, p3, p4) and math.hypot(p1, p2, p3) <= ARM_LENGTH_MM * (1 + 1e-9)
                and 0.0 < p4 <= MOVE_TIME_MAX_S)
    if command == ARM_PERCH:
        if not _enum(p1, 3):
            return False
        if int(p1) != 1:
            return True
        return (_fin(p2, p3, p4) and 0.0 < p2 <= CONTACT_MAX_N
                and 0.0 <= p3 <= THETA_MAX_DEG)
    if command == ARM_TARE:
        return True
    if command == ARM_MODE:
        return _enum(p1, 3)
    if command == DO_GRIPPER:
        return _enum(p2, 2)
    return False


def request_in_spec(request: CommandRequest) -> bool:
    """The request the app got must itself be in range (a second, content-level check)."""
    if isinstance(request, SetConfigurationRequest):
        return (_fin(request.theta_deg, request.delta_deg, request.move_time_s)
                and 0.0 <= request.theta_deg <= THETA_MAX_DEG
                and -180.0 < request.delta_deg <= 180.0
                and 0.0 < request.move_time_s <= MOVE_TIME_MAX_S)
    if isinstance(request, SetTipPositionRequest):
        return (_fin(request.x_mm, request.y_mm, request.z_mm, request.move_time_s)
                and math.hypot(request.x_mm, request.y_mm, request.z_mm)
                <= ARM_LENGTH_MM * (1 + 1e-9) and 0.0 < request.move_time_s <= MOVE_TIME_MAX_S)
    if isinstance(request, PerchRequest):
        if request.action is not PerchAction.START or request.via_gripper:
            return True
        values = (request.contact_threshold_n, request.approach_theta_deg,
                  request.approach_delta_deg)
        return (all(v is not None for v in values)
                and _fin(*(float(v) for v in values if v is not None))
                and 0.0 < float(request.contact_threshold_n or 0.0) <= CONTACT_MAX_N
                and 0.0 <= float(request.approach_theta_deg or 0.0) <= THETA_MAX_DEG)
    return isinstance(request, TareRequest | ModeRequest)


@dataclass
class CommandTally:
    """Per command id: addressed commands the reference parser saw, and how many are valid."""

    addressed: Counter[int] = field(default_factory=Counter)
    valid: Counter[int] = field(default_factory=Counter)
    malformed: Counter[int] = field(default_factory=Counter)

    def add(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind not in ("COMMAND_LONG", "COMMAND_INT"):
            return
        if not addressed_to_us(msg.target_system, msg.target_component, msg.command):
            return
        self.addressed[msg.command] += 1
        if kind == "COMMAND_INT":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y),
                 msg.z)
        else:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                 msg.param7)
        if msg.command in MOTION:
            if motion_is_valid(msg.command, p):
                self.valid[msg.command] += 1
            else:
                self.malformed[msg.command] += 1


class RecordingHandler(PayloadHandlerBase):
    """Accepts every command it is given and records it: each call is an arm motion."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.commands: list[tuple[int, CommandRequest, tuple[int, int]]] = []
        self.params: list[tuple[str, float]] = []
        self.missions = 0
        self.attitudes = 0
        self.links_lost: list[Any] = []
        self.links_restored: list[Any] = []

    def on_command(self, request: CommandRequest, action: ActionReporter) -> CommandOutcome:
        with self._lock:
            self.commands.append((action.command_id, request, action.sender))
        return CommandOutcome.accepted()

    def on_param_changed(self, name: str, value: float) -> bool:
        with self._lock:
            self.params.append((name, value))
        return True

    def on_mission(self, mission: Any) -> None:
        self.missions += 1

    def on_attitude(self, sample: Any) -> None:
        self.attitudes += 1

    def on_link_lost(self, peer: Any) -> None:
        self.links_lost.append(peer)

    def on_link_restored(self, peer: Any) -> None:
        self.links_restored.append(peer)

    def calls_by_command(self) -> Counter[int]:
        with self._lock:
            return Counter(cid for cid, _r, _s in self.commands)

    def out_of_spec(self) -> int:
        with self._lock:
            return sum(1 for _c, r, _s in self.commands if not request_in_spec(r))
