"""The ground side's view of what the payload sends, with no I/O.

- :class:`TelemetryDecoder`: the payload's telemetry messages into an :class:`ArmTelemetry`;
- :class:`StatusTexts`: its STATUSTEXTs with chunks reassembled;
- :func:`param_value_of`: a PARAM_VALUE decoded by the payload's own rule; :func:`param_spec`,
  a parameter of the payload's table by name.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass
from typing import Any

from mavlink_bridge.api import Health
from mavlink_bridge.commands import COMMAND_NAMES
from mavlink_bridge.params import (
    ParamSpec,
    ParamType,
    UnknownParamError,
    decode_param_set,
)
from mavlink_bridge.telemetry import (
    FORCE_VECT_NAME,
    NVF_CONTACT,
    NVF_DELTA,
    NVF_FMAG,
    NVF_PERCH_STATE,
    NVF_THETA,
)
from payload_app.config import PARAM_TABLE
from payload_app.perch import SEVERITY_WARNING, PerchState

PAYLOAD_COMPONENT_ID = 191


@dataclass(frozen=True, slots=True)
class ArmTelemetry:
    """The payload's latest state as the ground sees it. ``force_base_n`` (Fx, Fy, Fz) is the
    estimated tip force in the arm base frame, N. ``perch_state`` is a :class:`PerchState`
    (an int if the payload reports a state this client does not know). ``health`` is the
    payload HEARTBEAT's MAV_STATE (a :class:`Health` where it is one). Ages are seconds since
    the last telemetry / heartbeat arrived (``inf``: never)."""

    force_base_n: tuple[float, float, float]
    fmag_n: float
    contact: bool
    theta_deg: float
    delta_deg: float
    perch_state: PerchState | int
    health: Health | int | None
    system_id: int | None
    component_id: int
    telemetry_age_s: float
    heartbeat_age_s: float
    messages_in: int
    drops: int
    complete: bool = False  # force, angles, |F|, contact and perch state all heard once

    @property
    def perch_state_name(self) -> str:
        s = self.perch_state
        return s.name if isinstance(s, PerchState) else str(s)

    @property
    def health_name(self) -> str:
        h = self.health
        return "unknown" if h is None else h.name if isinstance(h, Health) else str(h)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready, names with units."""
        def num(v: float) -> float | None:
            return v if math.isfinite(v) else None
        return {
            "force_base_n": [num(v) for v in self.force_base_n], "fmag_n": num(self.fmag_n),
            "contact": self.contact, "theta_deg": num(self.theta_deg),
            "delta_deg": num(self.delta_deg), "perch_state": int(self.perch_state),
            "perch_state_name": self.perch_state_name,
            "health": None if self.health is None else int(self.health),
            "health_name": self.health_name, "system_id": self.system_id,
            "component_id": self.component_id,
            "telemetry_age_s": num(self.telemetry_age_s),
            "heartbeat_age_s": num(self.heartbeat_age_s),
            "messages_in": self.messages_in, "drops": self.drops, "complete": self.complete,
        }


def _perch_state(value: float) -> PerchState | int:
    n = int(value) if math.isfinite(value) else -1
    try:
        return PerchState(n)
    except ValueError:
        return n


def _health(value: int) -> Health | int:
    try:
        return Health(value)
    except ValueError:
        return value


# --- telemetry ----------------------------------------------------------------------------------
class TelemetryDecoder:
    """The payload's telemetry messages (ARM_STATUS, DEBUG_VECT ``ARM_FORCE``, the
    NAMED_VALUE_FLOATs, HEARTBEAT) into its latest state. Feed only messages from the payload."""

    def __init__(self) -> None:
        self.force_base_n = (math.nan, math.nan, math.nan)
        self.fmag_n = math.nan
        self.contact = False
        self.theta_deg = math.nan
        self.delta_deg = math.nan
        self.perch_state: PerchState | int = PerchState.IDLE
        self.health: Health | int | None = None
        self.telemetry_s = -math.inf
        self.heartbeat_s = -math.inf
        self.updates = 0
        self._heard: set[str] = set()

    def feed(self, msg: Any, now_s: float) -> bool:
        """True if ``msg`` changed the telemetry (a heartbeat updates health only)."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self.heartbeat_s = now_s
            self.health = _health(msg.system_status)
            return False
        if kind == "ARM_STATUS":
            self.force_base_n = (float(msg.force[0]), float(msg.force[1]), float(msg.force[2]))
            self.theta_deg, self.delta_deg, self.fmag_n = msg.theta, msg.delta, msg.fmag
            self.contact = bool(msg.contact)
            self.perch_state = _perch_state(msg.perch_state)
            self._heard |= _TELEMETRY_PARTS
        elif kind == "DEBUG_VECT" and msg.name == FORCE_VECT_NAME:
            self.force_base_n = (msg.x, msg.y, msg.z)
            self._heard.add(FORCE_VECT_NAME)
        elif kind == "NAMED_VALUE_FLOAT" and msg.name in _TELEMETRY_PARTS:
            name, v = msg.name, float(msg.value)
            if name == NVF_THETA:
                self.theta_deg = v
            elif name == NVF_DELTA:
                self.delta_deg = v
            elif name == NVF_FMAG:
                self.fmag_n = v
            elif name == NVF_CONTACT:
                self.contact = v >= 0.5
            else:
                self.perch_state = _perch_state(v)
            self._heard.add(name)
        else:
            return False
        self.telemetry_s = now_s
        self.updates += 1
        return True

    def snapshot(self, now_s: float, ids: tuple[int, int] | None, messages_in: int = 0,
                 drops: int = 0) -> ArmTelemetry:
        return ArmTelemetry(
            force_base_n=self.force_base_n, fmag_n=self.fmag_n, contact=self.contact,
            theta_deg=self.theta_deg, delta_deg=self.delta_deg, perch_state=self.perch_state,
            health=self.health, system_id=ids[0] if ids else None,
            component_id=ids[1] if ids else PAYLOAD_COMPONENT_ID,
            telemetry_age_s=now_s - self.telemetry_s, heartbeat_age_s=now_s - self.heartbeat_s,
            messages_in=messages_in, drops=drops, complete=self._heard >= _TELEMETRY_PARTS)


@dataclass(slots=True)
class StatusTexts:
    """STATUSTEXT of the payload, chunks reassembled (MAVLink 2 id / chunk_seq)."""

    done: deque[tuple[float, int, str]] = dataclasses.field(
        default_factory=lambda: deque(maxlen=64))
    partial: dict[int, list[str]] = dataclasses.field(default_factory=dict)
    count: int = 0

    def add(self, now_s: float, severity: int, text: str, chunk_id: int, seq: int) -> None:
        if chunk_id == 0:
            self._emit(now_s, severity, text)
            return
        parts = self.partial.setdefault(chunk_id, [])
        if seq != len(parts):  # a lost chunk: keep what came, in order
            parts.append("…")
        parts.append(text)
        if len(text.encode("utf-8")) < 50:
            self._emit(now_s, severity, "".join(self.partial.pop(chunk_id)))

    def _emit(self, now_s: float, severity: int, text: str) -> None:
        self.done.append((now_s, severity, text))
        self.count += 1

    def since(self, count: int) -> list[tuple[float, int, str]]:
        """The texts that arrived after the ``count``-th (oldest first)."""
        n = max(0, min(len(self.done), self.count - count))
        return list(self.done)[len(self.done) - n:]

    def about(self, command: int, since: int) -> str:
        """The payload's latest warning (or worse) about ``command`` after text number
        ``since`` ("" if none): it starts them with the command's name. Its INFO texts
        ("ARM_SET_CONFIGURATION: done") are no explanation of a failure."""
        name = COMMAND_NAMES.get(command, str(command))
        return next((t for _s, sev, t in reversed(self.since(since))
                     if sev <= SEVERITY_WARNING and t.startswith(name)), "")


def text_of(msg: Any) -> str:
    """STATUSTEXT.text as a str."""
    raw = msg.text
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("utf-8", errors="replace")
    return str(raw).split("\x00", 1)[0]


def param_name_of(msg: Any) -> str:
    """PARAM_VALUE.param_id as a str."""
    raw = msg.param_id
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


def param_value_of(msg: Any) -> tuple[str, float]:
    """A PARAM_VALUE's (name, value): the payload's INT32 parameters travel byte-wise in the
    float (its own :func:`~mavlink_bridge.params.decode_param_set` rule)."""
    name = param_name_of(msg)
    spec = _SPECS.get(name)
    if spec is not None and spec.type is ParamType.INT32:
        return name, decode_param_set(spec, msg.param_value, msg.param_type)
    return name, float(msg.param_value)


_SPECS: dict[str, ParamSpec] = {s.name: s for s in PARAM_TABLE}


def param_spec(name: str) -> ParamSpec:
    """The payload's parameter of that name (from its own table)."""
    try:
        return _SPECS[name.upper()]
    except KeyError:
        raise UnknownParamError(f"the payload has no parameter {name!r} (it has "
                                f"{', '.join(_SPECS)})") from None


#: What a complete snapshot has heard (ARM_STATUS carries all of it at once).
_TELEMETRY_PARTS = frozenset({FORCE_VECT_NAME, NVF_THETA, NVF_DELTA, NVF_FMAG, NVF_CONTACT,
                              NVF_PERCH_STATE})
