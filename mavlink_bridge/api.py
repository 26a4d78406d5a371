"""The boundary between the MAVLink bridge and the payload app.

The bridge decodes MAVLink, checks ranges and permissions, and calls a :class:`PayloadHandler`
the app provides. The app never sees MAVLink messages; the bridge never imports the arm
controller or the estimators.

Threading: every handler method is called from the bridge's single I/O thread and must return
quickly (start a motion, do not wait for it). :class:`ActionReporter` methods and the
:class:`~mavlink_bridge.bridge.MavlinkBridge` "send" methods may be called from any thread.

Units: SI inside, degrees/mm only in fields whose names say so (``theta_deg``, ``x_mm``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Protocol, runtime_checkable


class Health(IntEnum):
    """Payload health; mapped to HEARTBEAT.system_status (MAV_STATE)."""

    BOOT = 1  # MAV_STATE_BOOT
    STANDBY = 3  # MAV_STATE_STANDBY: running, torque off / idle
    ACTIVE = 4  # MAV_STATE_ACTIVE
    CRITICAL = 5  # MAV_STATE_CRITICAL: a fault
    EMERGENCY = 6  # MAV_STATE_EMERGENCY: failsafe


class CommandResult(IntEnum):
    """MAV_RESULT values."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6


class DenyReason(IntEnum):
    """COMMAND_ACK.result_param2 when the result is not ACCEPTED (ARM_DENY_REASON in the
    dialect)."""

    NONE = 0
    NOT_A_NUMBER = 1
    THETA_RANGE = 2
    MOVE_TIME_RANGE = 3
    WORKSPACE = 4
    BAD_ENUM = 5
    THRESHOLD_RANGE = 6
    NOT_AUTHORIZED = 7
    LOCKED = 8
    BUSY = 9
    FAULT = 10
    FAILSAFE = 11
    NOT_READY = 12
    UNKNOWN_MESSAGE = 13
    INTERVAL_RANGE = 14
    UNREACHABLE = 15
    WRONG_STATE = 16
    LOADED = 17
    INTERNAL = 18


class PerchAction(IntEnum):
    ABORT = 0
    START = 1
    RELEASE = 2


class DriveMode(IntEnum):
    LIMP = 0
    HOLD = 1
    STOW = 2


# --- command requests (already range-checked by the bridge) --------------------------------
@dataclass(frozen=True, slots=True)
class SetConfigurationRequest:
    """ARM_SET_CONFIGURATION (31010). θ ∈ [0, θ_max], δ wrapped to (−180, 180]."""

    theta_deg: float
    delta_deg: float
    move_time_s: float


@dataclass(frozen=True, slots=True)
class SetTipPositionRequest:
    """ARM_SET_TIP_POSITION (31011). Finite, within the sphere of radius L about the base;
    exact reachability is for the app to decide (deny with :attr:`DenyReason.UNREACHABLE`)."""

    x_mm: float
    y_mm: float
    z_mm: float
    move_time_s: float

    @property
    def p_base_m(self) -> tuple[float, float, float]:
        return (self.x_mm / 1000.0, self.y_mm / 1000.0, self.z_mm / 1000.0)


@dataclass(frozen=True, slots=True)
class PerchRequest:
    """ARM_PERCH (31012) or MAV_CMD_DO_GRIPPER (grab = START, release = RELEASE).

    ``None`` fields mean "use the configured default" (DO_GRIPPER carries no thresholds).
    """

    action: PerchAction
    contact_threshold_n: float | None = None
    approach_theta_deg: float | None = None
    approach_delta_deg: float | None = None
    via_gripper: bool = False


@dataclass(frozen=True, slots=True)
class TareRequest:
    """ARM_TARE (31013): zero the force estimate."""


@dataclass(frozen=True, slots=True)
class ModeRequest:
    """ARM_MODE (31014)."""

    mode: DriveMode


CommandRequest = (
    SetConfigurationRequest | SetTipPositionRequest | PerchRequest | TareRequest | ModeRequest
)


@dataclass(frozen=True, slots=True)
class CommandOutcome:
    """What the app answers to a command. ``IN_PROGRESS`` means: running, the app will report
    progress and the final result through the :class:`ActionReporter` it was given."""

    result: CommandResult
    reason: DenyReason = DenyReason.NONE
    progress_pct: int = 0
    message: str = ""

    @classmethod
    def accepted(cls) -> CommandOutcome:
        return cls(CommandResult.ACCEPTED)

    @classmethod
    def in_progress(cls, progress_pct: int = 0) -> CommandOutcome:
        return cls(CommandResult.IN_PROGRESS, progress_pct=progress_pct)

    @classmethod
    def denied(cls, reason: DenyReason, message: str = "") -> CommandOutcome:
        return cls(CommandResult.DENIED, reason, message=message)

    @classmethod
    def rejected(cls, reason: DenyReason, message: str = "") -> CommandOutcome:
        return cls(CommandResult.TEMPORARILY_REJECTED, reason, message=message)

    @classmethod
    def failed(cls, reason: DenyReason = DenyReason.INTERNAL, message: str = "") -> CommandOutcome:
        return cls(CommandResult.FAILED, reason, message=message)


class ActionReporter(Protocol):
    """Handle of one long action (an IN_PROGRESS command). Thread-safe; calls after the final
    result are ignored."""

    @property
    def command_id(self) -> int: ...

    @property
    def sender(self) -> tuple[int, int]:
        """(system id, component id) of the commander."""
        ...

    @property
    def finished(self) -> bool: ...

    def progress(self, progress_pct: int) -> None:
        """Send COMMAND_ACK IN_PROGRESS with this progress (0..100)."""
        ...

    def finish(
        self,
        result: CommandResult,
        reason: DenyReason = DenyReason.NONE,
        message: str = "",
    ) -> None:
        """Send the final COMMAND_ACK (ACCEPTED, FAILED, CANCELLED, ...)."""
        ...


# --- telemetry ------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class TelemetryState:
    """What the bridge streams. ``force_base_n`` is (Fx, Fy, Fz) in the arm base frame, N.
    ``sample_time_s``: the IMU sample the estimate comes from, ``time.monotonic()`` seconds
    (time since the companion computer booted, the bridge's time base): DEBUG_VECT ARM_FORCE
    and ARM_STATUS carry it as ``time_usec``, so they line up with the sample log's
    ``t_host_s``. ``None``: no sample yet (the send time is used)."""

    force_base_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    theta_deg: float = 0.0
    delta_deg: float = 0.0
    fmag_n: float = 0.0
    contact: bool = False
    perch_state: int = 0
    health: Health = Health.ACTIVE
    sample_time_s: float | None = None


# --- events from the autopilot / links ------------------------------------------------------
class PeerKind(IntEnum):
    AUTOPILOT = 1
    GCS = 2


@dataclass(frozen=True, slots=True)
class AttitudeSample:
    """ATTITUDE_QUATERNION of the vehicle: q_wxyz rotates body (FRD) vectors into local NED."""

    t_monotonic_s: float
    q_wxyz: tuple[float, float, float, float]
    rates_body_rad_s: tuple[float, float, float]
    time_boot_ms: int


@dataclass(frozen=True, slots=True)
class AccelerometerSample:
    """The autopilot's accelerometer (HIGHRES_IMU, or SCALED_IMU where HIGHRES_IMU is not
    sent): the **specific force** in the vehicle's body frame (FRD, m/s², gravity included: it
    reads (0, 0, −9.81) at rest and level). ``time_boot_s``: when the autopilot sampled it, on
    its boot clock (the clock of ATTITUDE_QUATERNION's ``time_boot_ms``); ``source``: the
    message name."""

    t_monotonic_s: float
    specific_force_body_mps2: tuple[float, float, float]
    time_boot_s: float
    source: str


@dataclass(frozen=True, slots=True)
class AutopilotState:
    armed: bool
    mode: str
    custom_mode: int
    base_mode: int
    system_status: int
    autopilot: int
    vehicle_type: int


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One item of the autopilot's mission, with MISSION_ITEM_INT's fields (x, y as int32
    degE7 for global frames, z in m)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float


@dataclass(frozen=True, slots=True)
class Mission:
    items: tuple[MissionItem, ...]
    mission_id: int = 0  # MISSION_COUNT.opaque_id when the autopilot reports one, else 0


@dataclass(frozen=True, slots=True)
class MissionCurrent:
    seq: int
    total: int = 0
    mission_state: int = 0
    mission_id: int = 0


@runtime_checkable
class PayloadHandler(Protocol):
    """What the app implements. Subclass :class:`PayloadHandlerBase` to get no-op events."""

    def on_command(self, request: CommandRequest, action: ActionReporter) -> CommandOutcome:
        """A checked command from an authorized commander. Return ACCEPTED/DENIED/... at once,
        or IN_PROGRESS and later ``action.progress(...)`` / ``action.finish(...)``."""
        ...

    def on_cancel(self, action: ActionReporter) -> bool:
        """COMMAND_CANCEL for a running action. Return True if it was stopped; the bridge then
        sends the final ACK CANCELLED (unless the app already finished the action)."""
        ...

    def telemetry_snapshot(self) -> TelemetryState: ...

    def on_param_changed(self, name: str, value: float) -> bool:
        """A parameter was set (already range-checked). Return False to refuse it (the old value
        is kept and reported)."""
        ...

    def on_link_lost(self, peer: PeerKind) -> None: ...

    def on_link_restored(self, peer: PeerKind) -> None: ...

    def on_attitude(self, sample: AttitudeSample) -> None: ...

    def on_acceleration(self, sample: AccelerometerSample) -> None: ...

    def on_autopilot_state(self, state: AutopilotState) -> None: ...

    def on_mission(self, mission: Mission) -> None: ...

    def on_mission_current(self, current: MissionCurrent) -> None: ...


class PayloadHandlerBase:
    """Convenience base: every event is a no-op; commands are UNSUPPORTED until overridden."""

    def on_command(self, request: CommandRequest, action: ActionReporter) -> CommandOutcome:
        return CommandOutcome(CommandResult.UNSUPPORTED)

    def on_cancel(self, action: ActionReporter) -> bool:
        return False

    def telemetry_snapshot(self) -> TelemetryState:
        return TelemetryState()

    def on_param_changed(self, name: str, value: float) -> bool:
        return True

    def on_link_lost(self, peer: PeerKind) -> None:
        return None

    def on_link_restored(self, peer: PeerKind) -> None:
        return None

    def on_attitude(self, sample: AttitudeSample) -> None:
        return None

    def on_acceleration(self, sample: AccelerometerSample) -> None:
        return None

    def on_autopilot_state(self, state: AutopilotState) -> None:
        return None

    def on_mission(self, mission: Mission) -> None:
        return None

    def on_mission_current(self, current: MissionCurrent) -> None:
        return None


@dataclass(slots=True)
class LinkCounters:
    """Traffic counters of the link (monotonic, since start)."""

    messages_in: int = 0
    messages_out: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    parse_errors: int = 0
    drops: int = 0  # sequence gaps summed over every (sysid, compid) stream
    reconnects: int = 0
    rejected_signature: int = 0
    last_seq: dict[tuple[int, int], int] = field(default_factory=dict, repr=False)

    def as_dict(self) -> dict[str, int]:
        return {
            "messages_in": self.messages_in,
            "messages_out": self.messages_out,
            "bytes_in": self.bytes_in,
            "bytes_out": self.bytes_out,
            "parse_errors": self.parse_errors,
            "drops": self.drops,
            "reconnects": self.reconnects,
            "rejected_signature": self.rejected_signature,
        }


def wrap_deg(angle_deg: float) -> float:
    """Wrap an angle to (−180, 180] degrees."""
    wrapped = math.fmod(angle_deg, 360.0)
    if wrapped <= -180.0:
        wrapped += 360.0
    elif wrapped > 180.0:
        wrapped -= 360.0
    return wrapped

