"""The config's sections: one frozen dataclass per TOML table, and :class:`Config`, the whole.

A new config key goes here: a field of its section with its default, its range
(:func:`continuum_payload.schema.setting`) and its unit in its name. Rules between keys go to
:mod:`payload_app.config_checks`; parsing a file to :mod:`payload_app.config_parse`. The
``[arm]`` section is :class:`arm.ArmParams` (the model owns its keys) and ``[imu]`` is
:class:`estimation.imu.ImuConfig` (the IMU layer owns its keys).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from arm import ArmParams
from arm.params import DEFAULT_SPEED_FRACTION
from continuum_payload.schema import setting as _f
from continuum_payload.schema import value_range as _rng
from estimation.imu import ImuConfig

SafeAction = Literal["hold", "stow", "limp"]


@dataclass(frozen=True, slots=True)
class ServosConfig:
    """``[servos]``: the tendon drive (4 Dynamixel XL430 on one bus, or the emulator)."""

    driver: Literal["dynamixel", "emulated"] = "emulated"
    port: str = ""  # serial device of the U2D2 (driver = "dynamixel"); ignored when emulated
    baud: int = _f(57600, 9600, 4_500_000)
    ids: tuple[int, ...] = _f((1, 2, 3, 4), 0, 252)
    pulley_radius_m: float = _f(0.01, 0.0, 0.1, lo_open=True)
    directions: tuple[int, ...] = (1, 1, 1, 1)  # +1/-1 per servo: sign of "tendon pulled in"
    control_rate_hz: float = _f(50.0, 1.0, 500.0)
    pretension_n: float = _f(0.5, 0.0, 20.0)
    move_time_default_s: float = _f(2.0, 0.0, 120.0, lo_open=True)
    # how much of the XL430's no-load speed a move may use: a move asked faster is stretched
    speed_fraction: float = _f(DEFAULT_SPEED_FRACTION, 0.0, 1.0, lo_open=True)
    # tendon zero offsets written by `continuum-payload calibrate-tendons`; required with the
    # dynamixel driver (the just-taut pulley positions differ on every assembled arm)
    calibration_file: str = ""


@dataclass(frozen=True, slots=True)
class EstimatorConfig:
    """``[estimator]``: tip-force estimation and contact detection."""

    kind: Literal["paper", "directional", "observer"] = "observer"
    average_samples: int = _f(3, 1, 1000)  # paper/directional: readings averaged
    imu_sigma_deg: float = _f(0.1, 0.0, 10.0)
    unseen_sigma_n: float = _f(2.0, 0.0, 100.0)
    prior: Literal["none", "gravity"] = "none"  # directional/observer force-direction prior
    filter_cutoff_hz: float = _f(10.0, 0.1, 100.0)  # low-pass on the reported force
    contact_threshold_n: float = _f(0.3, 0.01, 20.0)  # ARM_CONT flag (param EST_CONT_THR)
    # on, for what the confident path below does not trust (and the perch's CONTACT); 0.01
    # made the demo count two contacts on a loaded companion (README, Contact debounce)
    contact_debounce_s: float = _f(0.15, 0.0, 10.0)
    contact_release_debounce_s: float = _f(0.15, 0.0, 10.0)  # off
    # a confident contact turns on after contact_fast_debounce_s instead: the unfiltered
    # estimate at least this many σ over the threshold (0 = off; README, Contact debounce)
    contact_fast_sigma: float = _f(4.0, 0.0, 100.0)
    contact_fast_debounce_s: float = _f(0.01, 0.0, 10.0)
    release_threshold_n: float = _f(0.15, 0.0, 50.0)
    valid_timeout_s: float = _f(1.0, 0.01, 60.0)
    tare_samples: int = _f(50, 1, 10000)
    # the autopilot's acceleration older than this is not used: the estimate's covariance
    # widens instead (an arm with mass only; see README, Self-load)
    accel_stale_s: float = _f(0.2, 0.01, 10.0)


@dataclass(frozen=True, slots=True)
class MavlinkConfig:
    """``[mavlink]``: the link to the autopilot and our component's identity and telemetry."""

    connection: str = "udpout:127.0.0.1:14550"
    baud: int = _f(921600, 1200, 12_000_000)  # serial connections without ",baud"
    system_id: int | Literal["auto"] = field(default="auto", metadata=_rng(1, 255))
    component_id: int = _f(191, 1, 255)
    signing_key_file: str = ""  # 32-byte key, or 64 hex chars; empty = signing off
    allowed_commanders: tuple[str, ...] = ()  # "sysid" or "sysid:compid"; empty = any
    param_file: str = "params.json"  # parameters a GCS set, persisted; "" = not persisted
    heartbeat_rate_hz: float = _f(1.0, 0.1, 10.0)
    force_rate_hz: float = _f(10.0, 0.0, 200.0)  # DEBUG_VECT ARM_FORCE
    angles_rate_hz: float = _f(2.0, 0.0, 50.0)  # NAMED_VALUE_FLOAT ARM_THETA/DELTA/FMAG
    state_rate_hz: float = _f(1.0, 0.0, 50.0)  # NAMED_VALUE_FLOAT ARM_CONT/ARM_STATE
    status_rate_hz: float = _f(1.0, 0.0, 50.0)  # ARM_STATUS (dialect)
    force_on_sample: bool = False  # also send ARM_FORCE on every estimate (lowest latency)
    attitude_rate_hz: float = _f(50.0, 1.0, 200.0)  # ATTITUDE_QUATERNION we request
    link_timeout_s: float = _f(3.0, 0.5, 60.0)  # autopilot/GCS heartbeat silence = lost
    max_move_time_s: float = _f(30.0, 0.1, 120.0)
    mission_refresh_s: float = _f(30.0, 0.0, 3600.0)  # 0 = only on change


@dataclass(frozen=True, slots=True)
class PerchConfig:
    """``[perch]``: the perching sequence (see :mod:`payload_app.perch`)."""

    approach_theta_deg: float = _f(30.0, 0.0, 180.0)
    approach_delta_deg: float = _f(0.0, -180.0, 180.0)
    grip_theta_deg: float = _f(80.0, 0.0, 180.0)  # bend to after contact (grip the bar)
    contact_threshold_n: float = _f(0.5, 0.05, 20.0)  # default of ARM_PERCH / DO_GRIPPER
    move_time_s: float = _f(2.0, 0.0, 120.0, lo_open=True)
    deploy_timeout_s: float = _f(10.0, 0.1, 600.0)
    timeout_s: float = _f(60.0, 1.0, 600.0)  # approach without contact gives up
    # compliant APPROACH (payload_app.compliance): the reference yields along the arm's own
    # deflection, making it (1 + this) times as compliant; 0 = a stiff hold
    approach_compliance: float = _f(1.0, 0.0, 5.0)
    approach_max_yield_deg: float = _f(10.0, 0.0, 45.0)  # how far the reference may yield
    contact_timeout_s: float = _f(10.0, 0.1, 600.0)
    perched_timeout_s: float = _f(0.0, 0.0, 86400.0)  # 0 = until released
    release_timeout_s: float = _f(10.0, 0.1, 600.0)
    stow_timeout_s: float = _f(10.0, 0.1, 600.0)
    abort_action: SafeAction = "stow"


@dataclass(frozen=True, slots=True)
class FailsafeConfig:
    """``[failsafe]``: causes, their thresholds and the safe action taken for each."""

    heartbeat_lost_action: SafeAction = "hold"
    imu_stale_s: float = _f(0.5, 0.01, 60.0)
    # before the IMU's first sample: how long after the IMU loop starts before imu_stale
    imu_startup_grace_s: float = _f(3.0, 0.0, 600.0)
    imu_stale_action: SafeAction = "hold"
    servo_fault_action: SafeAction = "limp"
    # consecutive missed replies of one servo that make a servo fault (the servo keeps its
    # last goal meanwhile); a hardware error, or a servo dropped from the bus, counts at once
    servo_fault_after_failures: int = _f(3, 1, 1000)
    estimator_invalid_action: SafeAction = "hold"
    force_limit_n: float = _f(3.0, 0.0, 100.0, lo_open=True)
    force_limit_debounce_s: float = _f(0.1, 0.0, 10.0)
    force_limit_action: SafeAction = "limp"
    recovery_s: float = _f(2.0, 0.0, 600.0)  # cause absent this long -> failsafe cleared
    shutdown_action: Literal["stow", "limp"] = "stow"
    shutdown_timeout_s: float = _f(5.0, 0.0, 60.0)


@dataclass(frozen=True, slots=True)
class LogConfig:
    """``[log]``: tlog of all MAVLink and the compact CSV sample log, rotated and bounded."""

    directory: str = "logs"
    tlog: bool = True
    samples_csv: bool = True
    max_file_mb: float = _f(50.0, 0.01, 100_000.0)
    max_total_mb: float = _f(500.0, 0.01, 1_000_000.0)
    flush_interval_s: float = _f(1.0, 0.05, 60.0)


@dataclass(frozen=True, slots=True)
class RealtimeConfig:
    """``[realtime]``: how the service asks Linux for CPU time (:mod:`payload_app.realtime`),
    applied to the whole process at the start of ``run``, before its threads start (they
    inherit it). Defaults leave everything as the process was started (e.g. by systemd)."""

    # "inherit" = as started; "other" = the normal time-sharing policy; "fifo"/"rr" = real-time
    # (needs CAP_SYS_NICE: root, or the systemd unit's CPUSchedulingPolicy=)
    sched_policy: Literal["inherit", "other", "fifo", "rr"] = "inherit"
    # with "fifo"/"rr"; below the threaded IRQs (50) that deliver the serial bytes
    sched_priority: int = _f(10, 1, 99)
    cpu_affinity: tuple[int, ...] = _f((), 0, 1023)  # CPU numbers; empty = as started
    nice: int = _f(0, -20, 19)  # 0 = as started; below 0 needs CAP_SYS_NICE (or systemd's Nice=)
    # how long a thread may hold the interpreter's lock while another waits for it (Python's
    # own default is 5 ms: half an IMU period that a loop woken by its frame would wait)
    switch_interval_ms: float = _f(1.0, 0.1, 100.0)


@dataclass(frozen=True, slots=True)
class SimConfig:
    """``[sim]``: the emulated world used with emulated servos/IMU (demo, tests, bench).

    The perch is a vertical bar ahead of the arm, modelled as a plane ``x = bar_x_m`` in the
    arm base frame (with the vehicle at its hover point) pushing back along −x with a linear
    spring of ``bar_stiffness_n_per_m`` on penetration. When a perch reaches APPROACH the
    vehicle flies ``approach_distance_m`` forward (base x) in ``approach_time_s``; on RELEASE
    or ABORT it backs off again.
    """

    bar: bool = True
    bar_x_m: float = _f(0.22, -2.0, 2.0)
    bar_stiffness_n_per_m: float = _f(60.0, 0.1, 1e5)
    approach_distance_m: float = _f(0.179, 0.0, 5.0)
    approach_time_s: float = _f(3.0, 0.1, 120.0)
    wobble_deg: float = _f(1.0, 0.0, 20.0)
    report_true_force: bool = True  # NAMED_VALUE_FLOAT SIM_FTRU (the plant's true force)
    # Fault injection (s after start; 0 = never): the IMU port vanishes and comes back, a
    # servo stops answering and answers again.
    imu_vanish_after_s: float = _f(0.0, 0.0, 86400.0)
    imu_return_after_s: float = _f(0.0, 0.0, 86400.0)
    servo_silent_after_s: float = _f(0.0, 0.0, 86400.0)
    servo_silent_for_s: float = _f(0.0, 0.0, 86400.0)
    servo_silent_id: int = _f(1, 0, 252)


@dataclass(frozen=True, slots=True)
class Config:
    """The whole service config. ``source`` is the file it came from (None = defaults)."""

    arm: ArmParams = field(default_factory=ArmParams)
    servos: ServosConfig = field(default_factory=ServosConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    perch: PerchConfig = field(default_factory=PerchConfig)
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)
    log: LogConfig = field(default_factory=LogConfig)
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    source: str | None = None


SECTIONS: dict[str, type] = {
    "servos": ServosConfig,
    "imu": ImuConfig,
    "estimator": EstimatorConfig,
    "mavlink": MavlinkConfig,
    "perch": PerchConfig,
    "failsafe": FailsafeConfig,
    "log": LogConfig,
    "realtime": RealtimeConfig,
    "sim": SimConfig,
}
ALL_SECTIONS = ("arm", *SECTIONS)
