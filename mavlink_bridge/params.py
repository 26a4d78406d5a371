"""The parameter table of our component and its persistent store.

Each parameter mirrors one key of the app's TOML config (``config_key``), and its range and
default are that key's (the config schema is the one place they are written): this module
declares the parameters (:data:`PARAM_DEFS`: name, key, type, unit, meaning) and
:func:`param_table` completes them from the schema, which the app passes in (the bridge does
not import the app; :data:`payload_app.config.PARAM_TABLE` is the product's table). Values start
from the defaults, are overridden by the app's config, then by the persisted file (what a GCS
set last). The file is JSON, written atomically (temp file in the same directory, fsync,
rename, fsync of the directory), so a power loss leaves either the old or the new file, never a
mix.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path
from typing import Any

from continuum_payload.atomic_file import atomic_write_text
from continuum_payload.errors import ContinuumPayloadError, PayloadInitError, PayloadOperationError
from continuum_payload.schema import KeyRange, KeySchema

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


class ParamTableError(ParamError, PayloadInitError):
    """A parameter table the schema cannot back (a bug of the table or of the schema): names,
    ranges, choices or decimal places that do not fit."""


class ParamFileError(ParamError, PayloadInitError):
    """The persisted parameter file cannot be read (it is then ignored)."""


@dataclass(frozen=True, slots=True)
class ParamDef:
    """A parameter as declared: which config key it mirrors and how it travels. ``choices``
    (for an INT32 enum) are the config values of 0, 1, 2, ... (the wire encoding)."""

    name: str
    config_key: str
    type: ParamType
    unit: str
    description: str
    choices: tuple[str, ...] = ()
    decimal_places: int | None = None  # how a ground station shows a REAL32 (INT32: 0)


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter with its range and default (see :func:`param_table`). ``minimum_open``:
    the minimum itself is refused (``(0, 180]``); ``decimal_places`` is how a ground station
    shows a REAL32 (INT32: 0)."""

    name: str
    config_key: str
    type: ParamType
    unit: str
    minimum: float
    maximum: float
    default: float
    description: str
    choices: tuple[str, ...] = ()
    minimum_open: bool = False
    decimal_places: int | None = None

    @property
    def range(self) -> KeyRange:
        return KeyRange(self.minimum, self.maximum, lo_open=self.minimum_open)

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
        if not self.range.contains(value):
            raise ParamRangeError(
                f"{self.name} = {value:g} {self.unit} is outside "
                f"{self.range.text()} {self.unit}".rstrip()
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


def _p(name: str, key: str, unit: str, text: str, ptype: ParamType = ParamType.REAL32,
       choices: tuple[str, ...] = (), dp: int | None = None) -> ParamDef:
    return ParamDef(name, key, ptype, unit, text, choices,
                    0 if ptype is ParamType.INT32 else dp)


#: The parameters, in PARAM_VALUE index order (names ≤ 16 characters); ranges and defaults
#: are the config keys' (:func:`param_table`).
PARAM_DEFS: tuple[ParamDef, ...] = (
    _p("ARM_THETA_MAX", "arm.theta_max_deg", "deg",
       "Largest bending angle commands may ask for.", dp=1),
    _p("CMD_MOVE_T_MAX", "mavlink.max_move_time_s", "s",
       "Longest move time a command may ask for.", dp=1),
    _p("EST_KIND", "estimator.kind", "",
       "Force estimator: 0 paper, 1 directional, 2 observer.", ParamType.INT32,
       ("paper", "directional", "observer")),
    _p("EST_CONT_THR", "estimator.contact_threshold_n", "N",
       "Force magnitude above which the estimator reports contact.", dp=3),
    _p("EST_FILT_HZ", "estimator.filter_cutoff_hz", "Hz",
       "Low-pass cut-off of the force estimate.", dp=1),
    _p("PERCH_TIMEOUT", "perch.timeout_s", "s",
       "Perch sequence gives up (and returns to hold) after this time without contact.", dp=0),
    _p("PERCH_CONT_THR", "perch.contact_threshold_n", "N",
       "Default contact threshold of ARM_PERCH / DO_GRIPPER grab.", dp=2),
    _p("PERCH_APPR_TH", "perch.approach_theta_deg", "deg",
       "Default approach bending angle of a perch.", dp=1),
    _p("PERCH_APPR_DL", "perch.approach_delta_deg", "deg",
       "Default approach bending-plane angle of a perch.", dp=1),
    _p("PERCH_GRIP_TH", "perch.grip_theta_deg", "deg",
       "Bending angle the arm wraps to once in contact.", dp=1),
    _p("TEL_FORCE_HZ", "mavlink.force_rate_hz", "Hz",
       "DEBUG_VECT ARM_FORCE rate (0 = off).", dp=1),
    _p("TEL_ANGLE_HZ", "mavlink.angles_rate_hz", "Hz",
       "NAMED_VALUE_FLOAT ARM_THETA, ARM_DELTA, ARM_FMAG rate.", dp=1),
    _p("TEL_STATE_HZ", "mavlink.state_rate_hz", "Hz",
       "NAMED_VALUE_FLOAT ARM_CONT, ARM_STATE rate.", dp=1),
    _p("TEL_STATUS_HZ", "mavlink.status_rate_hz", "Hz",
       "ARM_STATUS (dialect message 31010) rate.", dp=1),
    _p("LINK_TIMEOUT", "mavlink.link_timeout_s", "s",
       "Heartbeat silence after which a link (autopilot, GCS, commander) is lost.", dp=1),
    _p("ATT_RATE_HZ", "mavlink.attitude_rate_hz", "Hz",
       "ATTITUDE_QUATERNION rate requested from the autopilot.", dp=0),
)


def param_table(schema: Callable[[str], KeySchema],
                defs: tuple[ParamDef, ...] = PARAM_DEFS) -> tuple[ParamSpec, ...]:
    """The parameters of ``defs`` with the range and default of the config key each mirrors;
    ``schema(config_key)`` is what the config schema says of that key. An enum takes the
    index range of its ``choices`` (which must be the key's choices) and its default's index.
    Raises :class:`ParamTableError` if the schema cannot bound a parameter (a schema bug)."""
    table = []
    for d in defs:
        key = schema(d.config_key)
        if d.choices:
            if set(d.choices) != set(key.choices):
                raise ParamTableError(f"{d.name}: choices {d.choices} are not the choices "
                                 f"{key.choices} of {d.config_key}")
            table.append(ParamSpec(d.name, d.config_key, d.type, d.unit, 0.0,
                                   float(len(d.choices) - 1), float(d.choices.index(key.default)),
                                   d.description, d.choices, decimal_places=d.decimal_places))
            continue
        lo, hi = key.range.lo, key.range.hi
        if lo is None or hi is None:
            raise ParamTableError(f"{d.name}: config key {d.config_key} has no range {key.range}")
        table.append(ParamSpec(d.name, d.config_key, d.type, d.unit, float(lo), float(hi),
                               float(key.default), d.description,
                               minimum_open=key.range.lo_open,
                               decimal_places=d.decimal_places))
    out = tuple(table)
    _check_table(out)
    return out


def _check_table(table: tuple[ParamSpec, ...]) -> None:
    names = [s.name for s in table]
    if len(set(names)) != len(names):
        raise ParamTableError("duplicate parameter names in the table")
    for spec in table:
        if not 0 < len(spec.name) <= PARAM_ID_LEN or not spec.name.isascii():
            raise ParamTableError(f"parameter name {spec.name!r} must be 1..16 ASCII characters")
        spec.check(spec.default)
        dp = spec.decimal_places
        if dp is None or not 0 <= dp <= 7 or any(
                round(v, dp) != v for v in (spec.minimum, spec.maximum, spec.default)):
            raise ParamTableError(f"{spec.name}: decimal places must show its range and default")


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
    """Current values of the parameters of ``table`` (the product's is
    :data:`payload_app.config.PARAM_TABLE`), persisted to ``path`` (JSON) on every set."""

    def __init__(
        self,
        table: tuple[ParamSpec, ...],
        path: Path | None = None,
        config_values: Mapping[str, Any] | None = None,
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
