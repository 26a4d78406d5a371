"""The service's TOML config: one schema, validated up front.

Every section is a frozen dataclass whose fields are the user-facing keys, each with a
default and its unit in its name. :func:`load_config` parses a file, :func:`parse_config` a
mapping; both raise :class:`ConfigError` naming the offending key (``section.key``) and what is
wrong with it, so the CLI can exit with code 2 and a message the user can act on.

The ``[arm]`` section is parsed by :meth:`arm.ArmParams.from_mapping` (the model owns its keys)
and ``[imu]`` is :class:`estimation.imu.ImuConfig` (the IMU layer owns its keys); the other
sections are here. All are declared and parsed with :mod:`continuum_payload.schema`, whose
:class:`ConfigError` this module re-exports.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from arm import ArmParams
from arm.errors import InvalidParameterError
from arm.params import ARM_KEY_RANGES, DEFAULT_SPEED_FRACTION
from continuum_payload.schema import ConfigError, KeySchema, key_schema, kind_of, parse_section
from continuum_payload.schema import setting as _f
from continuum_payload.schema import value_range as _rng
from estimation.imu import ImuConfig
from mavlink_bridge.link import LinkUrlError, serial_device_missing, split_url
from mavlink_bridge.params import ParamSpec, param_table

SafeAction = Literal["hold", "stow", "limp"]


# ------------------------------------------------------------------------------------------
# Sections
# ------------------------------------------------------------------------------------------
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
    # on and off; 0.01 meets issue 12's ≤ 50 ms latency but read a false contact in a
    # fresh-clone suite run (README, Free moves)
    contact_debounce_s: float = _f(0.15, 0.0, 10.0)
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


def config_key_schema(key: str) -> KeySchema:
    """Range, default and choices of the config key ``"section.key"`` (KeyError if the schema
    does not declare them; of ``[arm]`` only the keys of :data:`arm.params.ARM_KEY_RANGES`)."""
    section, _, name = key.partition(".")
    if section == "arm":
        return KeySchema(ARM_KEY_RANGES[name], ArmParams().to_mapping()[name])
    return key_schema(SECTIONS[section], name)


#: The product's MAVLink parameters: each mirrors a config key and has its range and default.
PARAM_TABLE: tuple[ParamSpec, ...] = param_table(config_key_schema)


# ------------------------------------------------------------------------------------------
# Parsing
# ------------------------------------------------------------------------------------------
def load_config(path: str | Path) -> Config:
    """Read and validate a TOML config file. Raises :class:`ConfigError`."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(str(p), f"cannot read the config file ({exc.strerror})") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(str(p), "the config file is not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), f"not valid TOML: {exc}") from None
    return parse_config(data, source=str(p), base_dir=p.parent)


def parse_config(
    data: Mapping[str, Any], *, source: str | None = None, base_dir: Path | None = None
) -> Config:
    """Validate a mapping shaped like the TOML file. Raises :class:`ConfigError`.

    Relative paths (``log.directory``, ``imu.replay_file``, ``mavlink.signing_key_file``) are
    resolved against ``base_dir`` (the config file's directory) when given.
    """
    for name, value in data.items():
        if name not in ALL_SECTIONS:
            raise ConfigError(
                name, f"unknown section [{name}]; expected one of {', '.join(ALL_SECTIONS)}"
            )
        if not isinstance(value, Mapping):
            raise ConfigError(name, f"must be a table [{name}], got {kind_of(value)}")
    try:
        arm = ArmParams.from_mapping(data.get("arm", {}), where="arm")
    except InvalidParameterError as exc:
        raise ConfigError(_arm_key(str(exc)), str(exc)) from None
    sections = {
        name: parse_section(name, cls, data.get(name, {})) for name, cls in SECTIONS.items()
    }
    if base_dir is not None:
        sections["servos"] = dataclasses.replace(
            sections["servos"],
            calibration_file=_resolve(base_dir, sections["servos"].calibration_file),
        )
        sections["log"] = dataclasses.replace(
            sections["log"], directory=_resolve(base_dir, sections["log"].directory)
        )
        sections["imu"] = dataclasses.replace(
            sections["imu"], replay_file=_resolve(base_dir, sections["imu"].replay_file),
            calibration_file=_resolve(base_dir, sections["imu"].calibration_file),
        )
        sections["mavlink"] = dataclasses.replace(
            sections["mavlink"],
            signing_key_file=_resolve(base_dir, sections["mavlink"].signing_key_file),
            param_file=_resolve(base_dir, sections["mavlink"].param_file),
        )
    cfg = Config(arm=arm, source=source, **sections)
    _check_cross(cfg)
    return cfg


def _resolve(base: Path, value: str) -> str:
    if not value:
        return value
    p = Path(value).expanduser()
    return str(p if p.is_absolute() else (base / p))


def _arm_key(message: str) -> str:
    for token in message.replace("[", " ").replace("]", " ").replace(":", " ").split():
        if token.startswith("arm.") and len(token) > 4:
            return token.rstrip(";,")
    for name in ArmParams.__dataclass_fields__:
        if name in message:
            key = {"theta_max_rad": "theta_max_deg", "tendon_phase_rad": "tendon_phase_deg"}
            return "arm." + key.get(name, name)
    return "arm"


def _check_cross(cfg: Config) -> None:
    n = cfg.arm.n_tendons
    s = cfg.servos
    if len(s.ids) != n:
        raise ConfigError(
            "servos.ids", f"needs one servo id per tendon: {n} (arm.n_tendons), got {len(s.ids)}"
        )
    if len(set(s.ids)) != len(s.ids):
        raise ConfigError("servos.ids", f"ids must be distinct, got {list(s.ids)}")
    if len(s.directions) != n:
        raise ConfigError(
            "servos.directions", f"needs one direction per tendon: {n}, got {len(s.directions)}"
        )
    for i, d in enumerate(s.directions):
        if d not in (1, -1):
            raise ConfigError(f"servos.directions[{i}]", f"must be 1 or -1, got {d}")
    if s.driver == "dynamixel" and not s.port:
        raise ConfigError("servos.port", 'is required with driver = "dynamixel" (e.g. '
                          '"/dev/ttyUSB0" or "/dev/serial/by-id/usb-FTDI_...")')
    if s.driver == "dynamixel":
        from arm.dynamixel.control_table import BAUD_VALUE_BY_RATE
        from arm.servo_bus import SDK_BAUD_RATES  # the bus's own rule: run refuses the rest

        usable = [r for r in SDK_BAUD_RATES if r in BAUD_VALUE_BY_RATE]
        if s.baud not in usable:
            raise ConfigError("servos.baud", f"{s.baud} is not a rate both the XL430 and the "
                              f"Dynamixel SDK support; use one of {', '.join(map(str, usable))} "
                              "(the servos' Baud Rate register must match)")
    if s.driver == "dynamixel" and not s.calibration_file:
        raise ConfigError(
            "servos.calibration_file",
            'is required with driver = "dynamixel": the tendon zero offsets of this arm; set '
            'it (e.g. "tendons.json") and run `continuum-payload calibrate-tendons --config '
            'FILE` once to write it')
    imu = cfg.imu
    imu.check()  # the [imu] section's own cross-checks (driver, port, baud, rate, mounting)
    if imu.driver == "replay" and not Path(imu.replay_file).is_file():
        raise ConfigError("imu.replay_file", f"no such file: {imu.replay_file}")
    p = cfg.perch
    for key in ("approach_theta_deg", "grip_theta_deg"):
        if getattr(p, key) > cfg.arm.theta_max_deg:
            raise ConfigError(f"perch.{key}",
                              f"must not exceed arm.theta_max_deg ({cfg.arm.theta_max_deg:g})")
    e = cfg.estimator
    if e.release_threshold_n >= e.contact_threshold_n:
        raise ConfigError(
            "estimator.release_threshold_n",
            f"must be below estimator.contact_threshold_n ({e.contact_threshold_n:g} N)")
    if cfg.failsafe.force_limit_n <= p.contact_threshold_n:
        raise ConfigError(
            "failsafe.force_limit_n",
            f"must be above perch.contact_threshold_n ({p.contact_threshold_n:g} N)")
    if e.release_threshold_n >= p.contact_threshold_n:
        raise ConfigError(
            "estimator.release_threshold_n",
            f"must be below perch.contact_threshold_n ({p.contact_threshold_n:g} N)")
    if imu.calibration_file and not Path(imu.calibration_file).is_file():
        raise ConfigError("imu.calibration_file", f"no such file: {imu.calibration_file}")
    m = cfg.mavlink
    if not m.connection.strip():
        raise ConfigError("mavlink.connection", "must not be empty (e.g. "
                          '"/dev/ttyAMA0,921600" or "udpout:127.0.0.1:14550")')
    try:
        split_url(m.connection, m.baud)  # the link's own parser: run refuses exactly this
    except LinkUrlError as exc:
        raise ConfigError("mavlink.connection", str(exc)) from None
    for i, c in enumerate(m.allowed_commanders):
        parse_commander(f"mavlink.allowed_commanders[{i}]", c)
    if m.signing_key_file:
        kp = Path(m.signing_key_file)
        if not kp.is_file():
            raise ConfigError("mavlink.signing_key_file", f"no such file: {kp}")
        try:
            read_signing_key(kp)
        except ValueError as exc:
            raise ConfigError("mavlink.signing_key_file", str(exc)) from None


def config_warnings(cfg: Config) -> list[str]:
    """What is valid but will not work as things stand now (said by ``check-config`` and
    logged by ``run``): a serial device for the autopilot link that does not exist yet. Not
    refused, since a USB autopilot or a udev name can appear after the service starts; the
    link keeps trying to open it."""
    out: list[str] = []
    device, _ = split_url(cfg.mavlink.connection, cfg.mavlink.baud)
    if serial_device_missing(device):
        out.append(f"mavlink.connection: serial device {device} does not exist (now); the "
                   "service will keep trying to open it, check the wiring or the device name")
    return out


def parse_commander(where: str, text: str) -> tuple[int, int | None]:
    """``"255:190"`` → (255, 190); ``"255"`` or ``"255:*"`` → (255, None)."""
    parts = text.split(":")
    try:
        if len(parts) > 2:
            raise ValueError
        sysid = int(parts[0])
        compid = None if len(parts) == 1 or parts[1] == "*" else int(parts[1])
    except ValueError:
        raise ConfigError(where, f'must look like "sysid:compid" or "sysid", got {text!r}') \
            from None
    if not 1 <= sysid <= 255 or (compid is not None and not 0 <= compid <= 255):
        raise ConfigError(where, f"ids must be in 1..255 (component 0..255), got {text!r}")
    return sysid, compid


def read_signing_key(path: Path) -> bytes:
    """A MAVLink 2 signing key file: 32 raw bytes, or 64 hex characters (whitespace ignored)."""
    raw = path.read_bytes()
    text = raw.decode("ascii", errors="replace").strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    if len(raw) == 32:
        return raw
    raise ValueError(
        f"a signing key must be 32 raw bytes or 64 hex characters; {path} has {len(raw)} bytes"
    )


# ------------------------------------------------------------------------------------------
# Rendering (check-config)
# ------------------------------------------------------------------------------------------
def effective_mapping(cfg: Config) -> dict[str, dict[str, Any]]:
    """The effective values, section by section, with user-facing key names."""
    out: dict[str, dict[str, Any]] = {"arm": cfg.arm.to_mapping()}
    for name in SECTIONS:
        sec = getattr(cfg, name)
        out[name] = {f.name: getattr(sec, f.name) for f in dataclasses.fields(sec)}
    return out


def with_values(cfg: Config, values: Mapping[str, Any]) -> Config:
    """``cfg`` with ``{"section.key": value}`` (config terms, e.g. a parameter's
    :meth:`~mavlink_bridge.params.ParamSpec.to_config`) in place, checked as a config file is
    (:class:`ConfigError`, with the cross-key rules)."""
    data = effective_mapping(cfg)
    for key, value in values.items():
        section, _, name = key.partition(".")
        if section not in data or not name:
            raise ConfigError(key, f"no config key {key!r}")
        data[section][name] = value
    return parse_config(data)


def to_toml(mapping: Mapping[str, Mapping[str, Any]]) -> str:
    """Render a two-level mapping as TOML (values: str, bool, int, float, tuples of these)."""
    lines: list[str] = []
    for section, values in mapping.items():
        if lines:
            lines.append("")
        lines.append(f"[{section}]")
        for key, value in values.items():
            lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        escaped = value.replace("\\", "\\\\").replace('"', '\\"')
        return f'"{escaped}"'
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot render {value!r} as TOML")
