"""The parameter table of our component and its persistent store.

Each parameter maps to one key of the app's TOML config (``config_key``). Values start from the
table defaults, are overridden by the app's config, then by the persisted file (what a GCS set
last). The file is JSON, written atomically (temp file in the same directory, fsync, rename,
fsync of the directory), so a power loss leaves either the old or the new file, never a mix.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path
from typing import Any

from arm.atomic_file import atomic_write_text
from continuum_payload.errors import ContinuumPayloadError, PayloadInitError, PayloadOperationError

PARAM_ID_LEN = 16
PARAM_FILE_FORMAT = 1


class ParamType(IntEnum):
    """MAV_PARAM_TYPE values we use."""

    INT32 = 6
    REAL32 = 9


class ParamError(ContinuumPayloadError, ValueError):
    """Base class of parameter errors."""


class UnknownParamError(ParamError, PayloadOperationError, KeyError):
    """No parameter of that name (or index) in the table."""

    def __str__(self) -> str:  # KeyError quotes its message otherwise
        return str(self.args[0]) if self.args else ""


class ParamRangeError(ParamError, PayloadOperationError):
    """A value that is NaN, not integral for an integer parameter, or outside its range."""


class ParamFileError(ParamError, PayloadInitError):
    """The persisted parameter file cannot be read (it is then ignored)."""


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter. ``choices`` (for INT32 enums) are the config values of 0, 1, 2, ..."""

    name: str
    config_key: str
    type: ParamType
    unit: str
    minimum: float
    maximum: float
    default: float
    description: str
    choices: tuple[str, ...] = ()

    def check(self, value: float) -> float:
        """The value as stored (int-valued floats for INT32), or ParamRangeError."""
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise ParamRangeError(f"{self.name} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ParamRangeError(f"{self.name} must be finite, got {value!r}")
        if self.type is ParamType.INT32:
            if value != math.floor(value):
                raise ParamRangeError(f"{self.name} must be an integer, got {value!r}")
            value = float(int(value))
        if not self.minimum <= value <= self.maximum:
            raise ParamRangeError(
                f"{self.name} = {value:g} {self.unit} is outside "
                f"[{self.minimum:g}, {self.maximum:g}] {self.unit}".rstrip()
            )
        return float(value)

    def to_config(self, value: float) -> Any:
        """The value as it appears in the app's config (enum string, int or float)."""
        if self.choices:
            return self.choices[int(value)]
        if self.type is ParamType.INT32:
            return int(value)
        return float(value)

    def from_config(self, config_value: Any) -> float:
        if self.choices:
            if config_value not in self.choices:
                raise ParamRangeError(
                    f"{self.config_key} must be one of {', '.join(self.choices)}, "
                    f"got {config_value!r}"
                )
            return float(self.choices.index(config_value))
        return self.check(config_value)


def _p(name: str, key: str, unit: str, lo: float, hi: float, default: float, text: str,
       ptype: ParamType = ParamType.REAL32, choices: tuple[str, ...] = ()) -> ParamSpec:
    return ParamSpec(name, key, ptype, unit, lo, hi, default, text, choices)


#: The fixed parameter table, in PARAM_VALUE index order. Names ≤ 16 characters.
PARAM_TABLE: tuple[ParamSpec, ...] = (
    _p("ARM_THETA_MAX", "arm.theta_max_deg", "deg", 0.1, 180.0, 90.0,
       "Largest bending angle commands may ask for."),
    _p("CMD_MOVE_T_MAX", "mavlink.max_move_time_s", "s", 0.1, 120.0, 30.0,
       "Longest move time a command may ask for."),
    _p("EST_KIND", "estimator.kind", "", 0, 2, 0,
       "Force estimator: 0 paper, 1 directional, 2 observer.", ParamType.INT32,
       ("paper", "directional", "observer")),
    _p("EST_CONT_THR", "estimator.contact_threshold_n", "N", 0.001, 50.0, 0.3,
       "Force magnitude above which the estimator reports contact."),
    _p("EST_FILT_HZ", "estimator.filter_cutoff_hz", "Hz", 0.1, 100.0, 10.0,
       "Low-pass cut-off of the force estimate."),
    _p("PERCH_TIMEOUT", "perch.timeout_s", "s", 1.0, 600.0, 60.0,
       "Perch sequence gives up (and returns to hold) after this time without contact."),
    _p("PERCH_CONT_THR", "perch.contact_threshold_n", "N", 0.05, 20.0, 0.5,
       "Default contact threshold of ARM_PERCH / DO_GRIPPER grab."),
    _p("PERCH_APPR_TH", "perch.approach_theta_deg", "deg", 0.0, 180.0, 30.0,
       "Default approach bending angle of a perch."),
    _p("PERCH_APPR_DL", "perch.approach_delta_deg", "deg", -180.0, 180.0, 0.0,
       "Default approach bending-plane angle of a perch."),
    _p("PERCH_GRIP_TH", "perch.grip_theta_deg", "deg", 0.0, 180.0, 80.0,
       "Bending angle the arm wraps to once in contact."),
    _p("TEL_FORCE_HZ", "mavlink.force_rate_hz", "Hz", 0.0, 200.0, 10.0,
       "DEBUG_VECT ARM_FORCE rate (0 = off)."),
    _p("TEL_ANGLE_HZ", "mavlink.angles_rate_hz", "Hz", 0.0, 50.0, 2.0,
       "NAMED_VALUE_FLOAT ARM_THETA, ARM_DELTA, ARM_FMAG rate."),
    _p("TEL_STATE_HZ", "mavlink.state_rate_hz", "Hz", 0.0, 50.0, 1.0,
       "NAMED_VALUE_FLOAT ARM_CONT, ARM_STATE rate."),
    _p("TEL_STATUS_HZ", "mavlink.status_rate_hz", "Hz", 0.0, 50.0, 1.0,
       "ARM_STATUS (dialect message 31010) rate."),
    _p("LINK_TIMEOUT", "mavlink.link_timeout_s", "s", 0.5, 60.0, 3.0,
       "Heartbeat silence after which a link (autopilot, GCS, commander) is lost."),
    _p("ATT_RATE_HZ", "mavlink.attitude_rate_hz", "Hz", 1.0, 200.0, 50.0,
       "ATTITUDE_QUATERNION rate requested from the autopilot."),
)


def _check_table(table: tuple[ParamSpec, ...]) -> None:
    names = [s.name for s in table]
    if len(set(names)) != len(names):
        raise ValueError("duplicate parameter names in the table")
    for spec in table:
        if not 0 < len(spec.name) <= PARAM_ID_LEN or not spec.name.isascii():
            raise ValueError(f"parameter name {spec.name!r} must be 1..16 ASCII characters")
        spec.check(spec.default)


_check_table(PARAM_TABLE)


def encode_param_value(spec: ParamSpec, value: float) -> float:
    """PARAM_VALUE.param_value: REAL32 as is, INT32 byte-wise in the float (the MAVLink
    parameter protocol's MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, as PX4/QGC/MAVSDK use)."""
    if spec.type is ParamType.INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def decode_param_set(spec: ParamSpec, param_value: float, param_type: int) -> float:
    """PARAM_SET value: an INT32 sent as INT32 is byte-wise; sent as REAL32 it is a cast
    (ArduPilot/MAVProxy style)."""
    if spec.type is ParamType.INT32 and param_type == ParamType.INT32:
        return float(struct.unpack("<i", struct.pack("<f", param_value))[0])
    return float(param_value)


class ParamStore:
    """Current values of :data:`PARAM_TABLE`, persisted to ``path`` (JSON) on every set."""

    def __init__(
        self,
        path: Path | None = None,
        config_values: Mapping[str, Any] | None = None,
        table: tuple[ParamSpec, ...] = PARAM_TABLE,
    ) -> None:
        self._table = table
        self._by_name = {s.name: s for s in table}
        self._path = path
        self.warnings: list[str] = []
        self._values: dict[str, float] = {s.name: s.default for s in table}
        for spec in table:
            if config_values and spec.config_key in config_values:
                try:
                    self._values[spec.name] = spec.from_config(config_values[spec.config_key])
                except ParamRangeError as exc:
                    raise ParamRangeError(f"config {spec.config_key}: {exc}") from None
        if path is not None and path.exists():
            try:
                persisted = read_param_file(path)
            except ParamFileError as exc:
                self.warnings.append(str(exc))
                persisted = {}
            for name, value in persisted.items():
                spec = self._by_name.get(name)
                if spec is None:
                    self.warnings.append(f"{path}: unknown parameter {name} ignored")
                    continue
                try:
                    self._values[name] = spec.check(value)
                except ParamRangeError as exc:
                    self.warnings.append(f"{path}: {exc}; kept {self._values[name]:g}")

    @property
    def table(self) -> tuple[ParamSpec, ...]:
        return self._table

    def __len__(self) -> int:
        return len(self._table)

    def spec(self, name: str) -> ParamSpec:
        try:
            return self._by_name[name]
        except KeyError:
            raise UnknownParamError(f"no parameter named {name!r}") from None

    def spec_at(self, index: int) -> ParamSpec:
        if not 0 <= index < len(self._table):
            raise UnknownParamError(f"parameter index {index} outside 0..{len(self._table) - 1}")
        return self._table[index]

    def index_of(self, name: str) -> int:
        return self._table.index(self.spec(name))

    def get(self, name: str) -> float:
        return self._values[self.spec(name).name]

    def set(self, name: str, value: float) -> float:
        """Check, persist, then store; returns the stored value. Raises ParamError (and OSError
        if the file cannot be written, in which case the value is unchanged)."""
        spec = self.spec(name)
        checked = spec.check(value)
        values = {**self._values, name: checked}
        if self._path is not None:  # on disk first: a value anyone can read is a saved one
            write_param_file(self._path, values)
        self._values = values
        return checked

    def values(self) -> dict[str, float]:
        return dict(self._values)

    def config_overrides(self) -> dict[str, Any]:
        """{config key: value in config terms} for every parameter."""
        return {s.config_key: s.to_config(self._values[s.name]) for s in self._table}


def read_param_file(path: Path) -> dict[str, float]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ParamFileError(f"cannot read parameter file {path}: {exc}; using config") from None
    if (
        not isinstance(data, dict)
        or data.get("format") != PARAM_FILE_FORMAT
        or not isinstance(data.get("params"), dict)
    ):
        raise ParamFileError(
            f"parameter file {path} is not a format-{PARAM_FILE_FORMAT} file; using config"
        )
    out: dict[str, float] = {}
    for name, value in data["params"].items():
        if isinstance(value, int | float) and not isinstance(value, bool):
            out[str(name)] = float(value)
    return out


def write_param_file(path: Path, values: Mapping[str, float]) -> None:
    """Atomic replace: temp file in the same directory, fsync, rename, fsync the directory."""
    text = json.dumps({"format": PARAM_FILE_FORMAT, "params": dict(values)}, indent=1)
    atomic_write_text(path, text + "\n")
