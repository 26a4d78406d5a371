"""Tendon displacement (m) ↔ servo ticks, Present Load ↔ tendon tension (N), the pretension
calibration and its persistence.

Conventions: tendon displacement ``q`` is positive when the tendon is pulled in (shortened), as
in :func:`arm.kinematics.tendon_displacements`. ``directions[i] = +1`` when increasing ticks
winds tendon ``i`` in, ``-1`` otherwise. ``zero_offsets_ticks[i]`` is the tick reading at which
tendon ``i`` is *just taut* (zero tension) with the arm straight; the actuator displacement
``q_act = direction·(ticks − zero)·2π·r/4096``. With pull-only tendons of axial stiffness
``k = E_T·A/L``, the tension is ``k·max(0, q_act − q(ψ))``; so to hold ψ with tensions τ the
drive commands ``q_act = q(ψ) + τ/k`` (:func:`actuator_displacements`, the stretch
compensation). Present Load sign follows the motor torque: a tendon under tension ``T`` loads
its servo with ``direction·T·r`` (fraction of stall torque).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from arm.dynamixel import control_table as ct
from arm.errors import ArmError, InvalidParameterError
from arm.params import ArmParams
from continuum_payload.atomic_file import atomic_write_text
from continuum_payload.errors import PayloadInitError, PayloadOperationError

CALIBRATION_FORMAT = "continuum-payload/tendon-calibration/1"


class TendonCalibrationError(ArmError, PayloadOperationError, RuntimeError):
    """The pretension calibration could not complete (a tendon never tightened, a servo did
    not answer, the time ran out)."""


class TendonCalibrationFileError(ArmError, PayloadInitError, RuntimeError):
    """A tendon calibration file is missing, unreadable, or made for another arm."""


@dataclass(frozen=True, slots=True)
class TendonMapping:
    """Geometry of the drive: servo i (``ids[i]``) winds tendon i of the arm."""

    ids: tuple[int, ...] = (1, 2, 3, 4)
    pulley_radius_m: float = 0.01
    directions: tuple[int, ...] = (1, 1, 1, 1)
    zero_offsets_ticks: tuple[float, ...] = (2048.0, 2048.0, 2048.0, 2048.0)
    stall_torque_nm: float = ct.STALL_TORQUE_NM
    no_load_speed_rad_s: float = ct.NO_LOAD_SPEED_RPM * 2.0 * math.pi / 60.0

    def __post_init__(self) -> None:
        n = len(self.ids)
        if n == 0:
            raise InvalidParameterError("servos.ids must not be empty")
        if len(self.directions) != n or len(self.zero_offsets_ticks) != n:
            raise InvalidParameterError(
                f"servos.directions and zero offsets need one entry per servo id ({n}), got "
                f"{len(self.directions)} and {len(self.zero_offsets_ticks)}")
        for d in self.directions:
            if d not in (1, -1):
                raise InvalidParameterError(
                    f"servos.directions entries must be +1 or -1, got {d!r}")
        for name in ("pulley_radius_m", "stall_torque_nm", "no_load_speed_rad_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise InvalidParameterError(
                    f"servos.{name} must be a positive number, got {value!r}")
        if not all(math.isfinite(z) for z in self.zero_offsets_ticks):
            raise InvalidParameterError("zero offsets must be finite tick counts")

    @property
    def n(self) -> int:
        return len(self.ids)

    @property
    def metres_per_tick(self) -> float:
        return ct.RAD_PER_TICK * self.pulley_radius_m

    @property
    def max_tendon_speed_m_s(self) -> float:
        """Tendon speed at the servos' no-load speed (m/s)."""
        return self.no_load_speed_rad_s * self.pulley_radius_m

    def _dirs(self) -> NDArray[np.float64]:
        return np.asarray(self.directions, dtype=float)

    def displacements_m(self, ticks: Mapping[int, float] | ArrayLike) -> NDArray[np.float64]:
        """Actuator tendon displacements (m, shape (n,)) from tick positions (by id or array)."""
        t = self._by_id(ticks)
        return self._dirs() * (t - np.asarray(self.zero_offsets_ticks)) * self.metres_per_tick

    def velocities_m_s(self, velocities_rad_s: Mapping[int, float] | ArrayLike
                       ) -> NDArray[np.float64]:
        """Actuator tendon velocities (m/s, shape (n,)) from pulley velocities (rad/s, by id
        or array; Present Velocity)."""
        return self._dirs() * self._by_id(velocities_rad_s) * self.pulley_radius_m

    def ticks(self, displacements_m: ArrayLike) -> dict[int, int]:
        """Goal ticks (rounded) per id for actuator displacements (m, shape (n,))."""
        q = np.asarray(displacements_m, dtype=float)
        if q.shape != (self.n,) or not np.all(np.isfinite(q)):
            raise InvalidParameterError(f"tendon displacements must be {self.n} finite numbers, "
                                        f"got {q!r}")
        t = np.asarray(self.zero_offsets_ticks) + self._dirs() * q / self.metres_per_tick
        return {servo_id: round(float(v)) for servo_id, v in zip(self.ids, t, strict=True)}

    def tensions_n(self, load_fraction: Mapping[int, float] | ArrayLike) -> NDArray[np.float64]:
        """Tendon tensions (N, signed: < 0 means the load pushes the other way, i.e. slack plus
        friction/noise) from Present Load fractions."""
        load = self._by_id(load_fraction)
        return self._dirs() * load * self.stall_torque_nm / self.pulley_radius_m

    def load_fractions(self, tensions_n: ArrayLike) -> NDArray[np.float64]:
        """Inverse of :meth:`tensions_n` (what a servo holding ``tensions_n`` reports)."""
        tension = np.asarray(tensions_n, dtype=float)
        return self._dirs() * tension * self.pulley_radius_m / self.stall_torque_nm

    def _by_id(self, values: Mapping[int, float] | ArrayLike) -> NDArray[np.float64]:
        if isinstance(values, Mapping):
            missing = [i for i in self.ids if i not in values]
            if missing:
                raise InvalidParameterError(f"no value for servo id(s) {missing}")
            return np.array([float(values[i]) for i in self.ids])
        arr = np.asarray(values, dtype=float)
        if arr.shape != (self.n,):
            raise InvalidParameterError(f"expected {self.n} values, got shape {arr.shape}")
        return arr

    def with_zero_offsets(self, zero_offsets_ticks: Sequence[float]) -> TendonMapping:
        return TendonMapping(self.ids, self.pulley_radius_m, self.directions,
                             tuple(float(z) for z in zero_offsets_ticks), self.stall_torque_nm,
                             self.no_load_speed_rad_s)

    @classmethod
    def from_mapping(cls, section: Mapping[str, Any], *, where: str = "servos") -> TendonMapping:
        """From the ``[servos]`` TOML section: ``ids``, ``pulley_radius_m``, ``directions``,
        ``zero_offsets_ticks`` (other keys of the section are ignored here)."""
        ids = tuple(section.get("ids", (1, 2, 3, 4)))
        n = len(ids)
        try:
            return cls(
                ids=ids,
                pulley_radius_m=float(section.get("pulley_radius_m", 0.01)),
                directions=tuple(int(d) for d in section.get("directions", (1,) * n)),
                zero_offsets_ticks=tuple(float(z) for z in
                                         section.get("zero_offsets_ticks", (2048.0,) * n)),
            )
        except (TypeError, ValueError) as exc:
            raise InvalidParameterError(f"in [{where}]: {exc}") from None


def tendon_stretch_m(tensions_n: ArrayLike, params: ArmParams) -> NDArray[np.float64]:
    """Elastic stretch of each tendon under tension: T / (E_T·A/L_t) (m)."""
    return np.maximum(np.asarray(tensions_n, dtype=float), 0.0) / params.tendon_stiffness_n_per_m


def actuator_displacements(psi: ArrayLike, params: ArmParams, *, pretension_n: float = 0.0,
                           compensate_stretch: bool = True,
                           tip_force_base: ArrayLike | None = None) -> NDArray[np.float64]:
    """Actuator displacements (m, (..., n)) that hold configuration ``psi``.

    ``q_act = q(ψ) + τ/k`` with τ from :func:`arm.statics.holding_tensions` (≥ the pretension)
    when ``compensate_stretch``; else the pure kinematic ``q(ψ)`` plus the pretension stretch.
    """
    from arm._arrays import split_psi
    from arm.kinematics import _tendon_trig, tendon_displacements
    from arm.statics import _holding_tensions_one, holding_tensions

    if tip_force_base is None:
        theta, delta, scalar = split_psi(psi)
        if scalar:  # the controller's per-tick path: floats, the same formulas
            if not (math.isfinite(pretension_n) and pretension_n >= 0.0):
                holding_tensions(psi, params, pretension_n=pretension_n)  # raises, with why
            cos_i, _ = _tendon_trig(delta, params)
            tau_one = (_holding_tensions_one(theta, delta, params, pretension_n)
                       if compensate_stretch else [float(pretension_n)] * params.n_tendons)
            k = params.tendon_stiffness_n_per_m
            r_theta = params.pitch_radius_m * theta
            return np.array([r_theta * c + max(t, 0.0) / k
                             for c, t in zip(cos_i, tau_one, strict=True)])
    q = np.asarray(tendon_displacements(psi, params), dtype=float)
    if compensate_stretch:
        wrench = None
        if tip_force_base is not None:
            wrench = np.concatenate([np.asarray(tip_force_base, dtype=float), np.zeros(3)])
        tau = holding_tensions(psi, params, wrench=wrench, pretension_n=pretension_n)
    else:
        tau = np.full(q.shape, float(pretension_n))
    return q + tendon_stretch_m(tau, params)


# --- calibration --------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class CalibrationResult:
    zero_offsets_ticks: tuple[float, ...]
    taut_ticks: tuple[int, ...]
    pretension_ticks: tuple[int, ...]
    pretension_n: float
    measured_tensions_n: tuple[float, ...]


def calibrate_pretension(bus: Any, mapping: TendonMapping, params: ArmParams, *,
                         pretension_n: float = 1.0, detect_tension_n: float | None = None,
                         step_ticks: int = 2, settle_s: float = 0.01, timeout_s: float = 30.0,
                         max_travel_ticks: int = 4096,
                         clock: Callable[[], float] = time.monotonic,
                         sleep: Callable[[float], None] = time.sleep) -> CalibrationResult:
    """Wind every tendon in (all together, so the arm stays straight) until its Present Load
    rises above ``detect_tension_n``, then back each off, a tick at a time, until it holds
    ``pretension_n``. Each back-off step reads the load once its pulleys are at rest on their
    goal (at most :data:`SETTLE_TIMEOUT_S`) and ``settle_s`` more, so a load that lags the
    position (a starved host, a filtered reading) does not make it back off too far.

    ``bus`` is a started :class:`arm.servo_bus.ServoBus` with torque on. The returned zero
    offsets are the just-taut points (pretension point minus the pretension stretch T/k), ready
    for :meth:`TendonMapping.with_zero_offsets`. Raises :class:`TendonCalibrationError` naming
    the servo when a tendon never tightens within ``max_travel_ticks`` or the time runs out.
    """
    if not (math.isfinite(pretension_n) and pretension_n > 0):
        raise InvalidParameterError(
            f"pretension must be a positive force in N, got {pretension_n}")
    detect = 2.0 * pretension_n if detect_tension_n is None else detect_tension_n
    if detect <= pretension_n:
        raise InvalidParameterError("detect_tension_n must exceed pretension_n")
    n = mapping.n
    dirs = mapping.directions
    deadline = clock() + timeout_s
    reading = _read_all(bus, mapping.ids)
    start = [_position(reading, i) for i in mapping.ids]
    goal = list(start)
    taut: list[int | None] = [None] * n

    def tensions() -> tuple[list[float], list[int]]:
        r = _read_all(bus, mapping.ids)
        pos = [_position(r, i) for i in mapping.ids]
        loads = {i: r.servos[i].load_fraction for i in mapping.ids}
        return list(mapping.tensions_n(loads)), pos

    while any(t is None for t in taut):
        if clock() > deadline:
            raise TendonCalibrationError(
                f"pretension calibration timed out after {timeout_s:g} s; servos still winding: "
                f"{[mapping.ids[k] for k in range(n) if taut[k] is None]}")
        for k in range(n):
            if taut[k] is None:
                goal[k] += dirs[k] * step_ticks
                if abs(goal[k] - start[k]) > max_travel_ticks:
                    raise TendonCalibrationError(
                        f"servo {mapping.ids[k]}: tendon {k} never tightened within "
                        f"{max_travel_ticks} ticks of winding; check the tendon is attached and "
                        f"servos.directions[{k}]")
        bus.write_goal_positions(dict(zip(mapping.ids, goal, strict=True)))
        sleep(settle_s)
        tension, pos = tensions()
        for k in range(n):
            if taut[k] is None and tension[k] >= detect:
                taut[k] = pos[k]
                goal[k] = pos[k]
    def settled_tensions(active: list[int]) -> tuple[list[float], list[int]]:
        # The load that decides a back-off step must be read with the pulley at rest where
        # the step put it: a load read while it still moves, or computed before it stopped
        # (a starved host, the servo's own filtering), says "still too tight" a tick later
        # than it is and the back-off overshoots.
        rest_by = min(deadline, clock() + SETTLE_TIMEOUT_S)
        while True:
            r = _read_all(bus, mapping.ids)
            at_rest = all(
                abs(_position(r, mapping.ids[k]) - goal[k]) <= 1
                and r.servos[mapping.ids[k]].velocity_rad_s == 0.0 for k in active)
            if at_rest or clock() > rest_by:  # a loaded servo may hold off its goal: go on
                break
            sleep(settle_s)
        sleep(settle_s)
        return tensions()

    # back off each tendon until it holds the pretension
    done = [False] * n
    while not all(done):
        if clock() > deadline:
            raise TendonCalibrationError(
                f"pretension calibration timed out after {timeout_s:g} s while backing off")
        tension, pos = settled_tensions([k for k in range(n) if not done[k]])
        for k in range(n):
            if not done[k]:
                if tension[k] <= pretension_n:
                    done[k] = True
                    goal[k] = pos[k]
                else:
                    goal[k] -= dirs[k]
        bus.write_goal_positions(dict(zip(mapping.ids, goal, strict=True)))
        sleep(settle_s)
    tension, pos = tensions()
    stretch_ticks = pretension_n / params.tendon_stiffness_n_per_m / mapping.metres_per_tick
    zeros = tuple(float(goal[k] - dirs[k] * stretch_ticks) for k in range(n))
    return CalibrationResult(zeros, tuple(int(t) for t in taut if t is not None),
                             tuple(goal), pretension_n, tuple(float(t) for t in tension))


def calibrate_and_save(bus: Any, mapping: TendonMapping, params: ArmParams,
                       path: str | os.PathLike[str], *, pretension_n: float = 1.0,
                       **kwargs: Any) -> TendonMapping:
    """Run :func:`calibrate_pretension`, persist it atomically to ``path``, return the
    calibrated mapping (the servos are left holding the pretension)."""
    result = calibrate_pretension(bus, mapping, params, pretension_n=pretension_n, **kwargs)
    calibrated = mapping.with_zero_offsets(result.zero_offsets_ticks)
    save_calibration(path, calibrated, result)
    return calibrated


#: Longest a back-off step waits for its pulleys to come to rest before reading the load (s).
SETTLE_TIMEOUT_S = 0.5

#: Reads of the whole bus before a servo that keeps missing fails the calibration: one lost
#: reply (line noise, a starved host missing the reply window) is not a missing servo.
CALIBRATION_READ_TRIES = 3


def _read_all(bus: Any, ids: tuple[int, ...] | list[int]) -> Any:
    """A reading of the bus in which every servo of ``ids`` answered, within
    :data:`CALIBRATION_READ_TRIES` reads (the last one, incomplete, otherwise: the caller
    names the servo that did not answer)."""
    reading = bus.read()
    for _ in range(CALIBRATION_READ_TRIES - 1):
        if all(i in reading.servos for i in ids):
            break
        reading = bus.read()
    return reading


def _position(reading: Any, servo_id: int) -> int:
    servo = reading.servos.get(servo_id)
    if servo is None:
        raise TendonCalibrationError(
            f"servo {servo_id} did not answer during calibration ({CALIBRATION_READ_TRIES} "
            f"reads of the bus in a row); check its power, wiring and servos.ids")
    return int(servo.position_ticks)


# --- persistence --------------------------------------------------------------------------
def save_calibration(path: str | os.PathLike[str], mapping: TendonMapping,
                     result: CalibrationResult | None = None) -> None:
    """Write the mapping's calibration atomically: temp file in the same directory, fsync,
    rename over ``path``, fsync the directory. A crash leaves the old file or the new one."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    doc: dict[str, Any] = {
        "format": CALIBRATION_FORMAT,
        "ids": list(mapping.ids),
        "pulley_radius_m": mapping.pulley_radius_m,
        "directions": list(mapping.directions),
        "zero_offsets_ticks": list(mapping.zero_offsets_ticks),
        "saved_unix_s": time.time(),
    }
    if result is not None:
        doc["pretension_n"] = result.pretension_n
        doc["pretension_ticks"] = list(result.pretension_ticks)
        doc["taut_ticks"] = list(result.taut_ticks)
    atomic_write_text(target, json.dumps(doc, indent=2) + "\n")


def load_calibration(path: str | os.PathLike[str], mapping: TendonMapping) -> TendonMapping:
    """``mapping`` with the zero offsets from a file written by :func:`save_calibration`.
    The file must be for the same ids, pulley radius and directions."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise TendonCalibrationFileError(
            f"no tendon calibration at {path}; run the pretension calibration first") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise TendonCalibrationFileError(f"cannot read tendon calibration {path}: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != CALIBRATION_FORMAT:
        raise TendonCalibrationFileError(
            f"{path} is not a tendon calibration file ({CALIBRATION_FORMAT})")
    if list(doc.get("ids", [])) != list(mapping.ids):
        raise TendonCalibrationFileError(
            f"{path} is for servo ids {doc.get('ids')}, configured {list(mapping.ids)}; "
            f"recalibrate")
    if list(doc.get("directions", [])) != list(mapping.directions) or \
            not math.isclose(float(doc.get("pulley_radius_m", -1)), mapping.pulley_radius_m):
        raise TendonCalibrationFileError(
            f"{path} was made with other directions or pulley radius; recalibrate")
    zeros = doc.get("zero_offsets_ticks")
    if not isinstance(zeros, list) or len(zeros) != mapping.n or \
            not all(isinstance(z, int | float) and math.isfinite(z) for z in zeros):
        raise TendonCalibrationFileError(
            f"{path}: zero_offsets_ticks must be {mapping.n} finite numbers")
    return mapping.with_zero_offsets(zeros)
