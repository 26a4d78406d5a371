"""Validation in flight conditions on the rod twin (issue 12, item 4).

``continuum-payload validate --scenario flight``. The arm carries a tip mass (default 40 g,
the demo's) and is tared while the drone hovers level; then, with nothing touching the tip,
the base tilts (up to ±20° in pitch and roll) and accelerates (up to ±3 m/s² on each world
axis), and the arm makes free moves at the controller's top speed. Every force the estimators
report is then a phantom force. Finally the paper's load rows are applied again with the base
tilted: the error of the estimate with the direction known.

What runs is the product's own path: the estimator classes (:meth:`ForceEstimator.create`)
fed :class:`ForceSample` objects as the service builds them (``payload_app.force_estimate``):
the tip orientation and the base attitude in NED (``R_world_tip``, ``R_world_base``), the
base's acceleration without gravity (``accel_world_mps2``), the tendon displacements the
servos hold and the unloaded configuration they imply
(:func:`estimation.force.unloaded_configuration_uv`), the servo-load tensions. The estimators
remove the self-load m·(g − a) (:mod:`estimation.selfload`) themselves.

The truth is the Kirchhoff-rod twin (:mod:`estimation.twin`) with the tip mass's load
``m_t·f_b``, ``f_b = R_world_baseᵀ·(g·e_z − a_world)`` (the same specific load the estimators
use), as its tip force, plus the applied force of a paper row. A load in the bending plane is
solved on the planar :class:`~estimation.twin.RodTwin`; one with a component across the plane
(a roll at δ = 0, a lateral acceleration) on :class:`~estimation.twin.RodTwin3D`, which also
twists. The twin has no distributed mass, so the backbone mass is 0 here. The IMU and servo
noise are those of :mod:`estimation.validate`.

A change of attitude or acceleration is a ramp of ``ramp_s`` (0.25 s: 20° at 80°/s); during the
ramp the twin's tip rotation is interpolated (geodesic) between the solved end points, the
load changing linearly. Free moves are straight lines in w = (u, v) through the straight pose
at a fixed δ (the bending plane stays the same: the planar twin), minimum-jerk, at the
controller's top speed (:func:`arm.controller.minimum_jerk_duration_s`); the twin is
quasi-static, so it is solved at every IMU sample, once with the tip mass's weight only and
once with its D'Alembert load ``−m_t·a_tip`` too (the tip's acceleration along the commanded
path, relative to the base).

The tip IMU's accelerometer (as a BNO08x in UART-RVC mode gives it with every orientation
frame) reads the tip's specific force ``a_tip − g`` in its own axes (the mounting error
included, white noise ``ImuNoiseModel.accel_sigma_mps2``), and every sample carries it
(``ForceSample.specific_force_tip_mps2``) unless ``tip_accelerometer=False``: with it the
estimators remove the tip mass's load, inertia included, from what the tip measures. The free
moves with the tip's inertia are also run once without it (the estimators then know only the
base's load), to show what it removes.
"""

from __future__ import annotations

import io
import json
import math
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from arm import ArmParams
from arm.controller import minimum_jerk, minimum_jerk_duration_s
from arm.tendon_mapping import TendonMapping
from estimation.estimators import ForceEstimator, ForceSample
from estimation.force import tip_position_uv, unloaded_configuration_uv
from estimation.frames import quat_wxyz_to_matrix, ypr_zyx_to_quat_wxyz
from estimation.selfload import specific_load_base
from estimation.twin import RodTwin, RodTwin3D, rot_z
from estimation.validate import (
    PAPER_TABLE,
    EstimatorSpec,
    ImuNoiseModel,
    TensionNoiseModel,
    _rotvec_to_R,
)

__all__ = [
    "DEFAULT_CONDITIONS",
    "DEFAULT_POSES_DEG",
    "PHANTOM_TARGET_N",
    "ROW_TARGET_N",
    "FlightCondition",
    "FlightResult",
    "FlightSpec",
    "default_flight_specs",
    "render_flight_plot",
    "render_flight_report",
    "run_flight_validation",
    "write_flight_json",
]

#: issue 12's targets: phantom force with no contact; error on the paper's rows, direction known
PHANTOM_TARGET_N = 0.02
#: the free moves' runs: the twin without the tip's inertia; with it (the estimators read the
#: tip accelerometer); with it, the samples without the accelerometer (the base's load only)
NO_ACCELEROMETER = "with tip inertia, no tip accelerometer"
MOVE_KINDS = ("quasi-static", "with tip inertia", NO_ACCELEROMETER)
ROW_TARGET_N = 0.03
_IN_PLANE_TOL_N = 1e-9


@dataclass(frozen=True, slots=True)
class FlightCondition:
    """A base attitude (Z-Y'-X'' intrinsic yaw 0, ``pitch_deg``, ``roll_deg``; NED) and linear
    acceleration without gravity (``accel_world_mps2``, NED)."""

    name: str
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    accel_world_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def R_world_base(self) -> NDArray[np.float64]:
        q = ypr_zyx_to_quat_wxyz(0.0, math.radians(self.pitch_deg), math.radians(self.roll_deg))
        return quat_wxyz_to_matrix(q)

    @property
    def accel(self) -> NDArray[np.float64]:
        return np.asarray(self.accel_world_mps2, dtype=float)


LEVEL = FlightCondition("level hover")
_A = 3.0
_C = 20.0 / math.sqrt(2.0)
DEFAULT_CONDITIONS: tuple[FlightCondition, ...] = (
    FlightCondition("level hover (the noise floor)"),
    FlightCondition("pitch +20°", pitch_deg=20.0),
    FlightCondition("pitch −20°", pitch_deg=-20.0),
    FlightCondition("roll +20°", roll_deg=20.0),
    FlightCondition("roll −20°", roll_deg=-20.0),
    FlightCondition("pitch/roll 14°/14° (20°)", pitch_deg=_C, roll_deg=_C),
    FlightCondition("a_x +3", accel_world_mps2=(_A, 0.0, 0.0)),
    FlightCondition("a_x −3", accel_world_mps2=(-_A, 0.0, 0.0)),
    FlightCondition("a_y +3", accel_world_mps2=(0.0, _A, 0.0)),
    FlightCondition("a_y −3", accel_world_mps2=(0.0, -_A, 0.0)),
    FlightCondition("a_z +3 (sink)", accel_world_mps2=(0.0, 0.0, _A)),
    FlightCondition("a_z −3 (climb)", accel_world_mps2=(0.0, 0.0, -_A)),
    FlightCondition("pitch −20°, a_x +3", pitch_deg=-20.0, accel_world_mps2=(_A, 0.0, 0.0)),
    FlightCondition("roll +20°, a_y +3", roll_deg=20.0, accel_world_mps2=(0.0, _A, 0.0)),
    FlightCondition("pitch +20°, a_z −3", pitch_deg=20.0, accel_world_mps2=(0.0, 0.0, -_A)),
)
#: (θ, δ) in degrees of the phantom study
DEFAULT_POSES_DEG: tuple[tuple[float, float], ...] = (
    (0.0, 0.0), (20.0, 0.0), (45.0, 0.0), (30.0, 90.0), (45.0, 180.0), (30.0, 225.0))
#: the tilts the paper's rows are repeated under
ROW_CONDITIONS: tuple[FlightCondition, ...] = (LEVEL, *DEFAULT_CONDITIONS[1:5])


@dataclass(frozen=True, slots=True)
class FlightSpec:
    """An estimator of the flight study; ``massless_model``: told no tip mass (as before
    issue 12), to show what the self-load model removes."""

    spec: EstimatorSpec
    massless_model: bool = False

    @property
    def label(self) -> str:
        return self.spec.label + (", massless model" if self.massless_model else "")


def default_flight_specs(pretension_n: float) -> tuple[FlightSpec, ...]:
    common = {"pretension_n": pretension_n}
    obs = EstimatorSpec("observer (no prior)", "observer", dict(common))
    obs_d = EstimatorSpec("observer (direction known)", "observer", dict(common),
                          direction_known=True)
    dire = EstimatorSpec("directional (direction known)", "directional",
                         {**common, "average_n": 10}, direction_known=True)
    paper = EstimatorSpec("paper", "paper", {**common, "average_n": 3})
    return (FlightSpec(obs), FlightSpec(obs_d), FlightSpec(dire), FlightSpec(paper),
            FlightSpec(obs, massless_model=True), FlightSpec(dire, massless_model=True))


@dataclass
class FlightResult:
    params: ArmParams
    pretension_n: float
    seed: int
    specs: tuple[FlightSpec, ...]
    poses_deg: tuple[tuple[float, float], ...]
    conditions: tuple[FlightCondition, ...]
    #: every sample of the phantom study: (label, pose index, condition name, twin ("planar"
    #: or "3-D"), in a ramp (else held), |F| in N)
    phantom: list[tuple[str, int, str, str, bool, float]]
    #: condition name -> twins used ("planar", "3-D")
    twins: dict[str, set[str]]
    #: label -> (case, θ, δ, condition name, applied (3,), estimated (3,))
    rows: dict[str, list[tuple[str, float, float, str, list[float], list[float]]]]
    #: label -> a :data:`MOVE_KINDS` entry -> |F| per sample of the moves
    moves: dict[str, dict[str, list[float]]]
    move_figures: dict[str, float] = field(default_factory=dict)
    #: tare_s, ramp_s, hold_s, speed_fraction of the run
    settings: dict[str, float] = field(default_factory=dict)

    def phantom_values(self, label: str, *, condition: str | None = None,
                       twin: str | None = None, ramp: bool | None = False,
                       pose: int | None = None) -> NDArray[np.float64]:
        """|F| (N) of the phantom study's samples that match (None: any); by default the held
        samples only (``ramp=False``), ``ramp=True`` the ramps between conditions."""
        return np.array([f for lab, pi, cond, kind, in_ramp, f in self.phantom
                         if lab == label and (condition is None or cond == condition)
                         and (twin is None or kind == twin) and (ramp is None or in_ramp == ramp)
                         and (pose is None or pi == pose)])

    def phantom_figures(self, label: str, **match: Any) -> tuple[float, float]:
        """(max, p99) of :meth:`phantom_values`; (nan, nan) when nothing matches."""
        x = self.phantom_values(label, **match)
        if x.size == 0:
            return math.nan, math.nan
        return float(np.max(x)), float(np.percentile(x, 99))

    def row_errors(self, label: str, condition: str | None = None) -> NDArray[np.float64]:
        return np.array([float(np.linalg.norm(np.subtract(a, e)))
                         for _c, _t, _d, cond, a, e in self.rows[label]
                         if condition is None or cond == condition])

    def row_conditions(self) -> list[str]:
        """The conditions the paper's rows were repeated under, in order."""
        return list(dict.fromkeys(r[3] for rows in self.rows.values() for r in rows))

    def figures(self) -> dict[str, Any]:
        """Every figure of the report, for JSON."""
        out: dict[str, Any] = {
            "seed": self.seed, "pretension_n": self.pretension_n,
            "tip_mass_kg": self.params.tip_mass_kg,
            "targets": {"phantom_n": PHANTOM_TARGET_N, "row_error_norm_n": ROW_TARGET_N},
            "poses_deg": [list(p) for p in self.poses_deg], "settings": self.settings,
            "phantom": {}, "rows": {}, "free_moves": {}, "free_move_path": self.move_figures}
        def fig(lab: str, **match: Any) -> dict[str, float | None]:
            mx, p99 = self.phantom_figures(lab, **match)
            return {"max_n": _r(mx), "p99_n": _r(p99)}

        for s in self.specs:
            lab = s.label
            out["phantom"][lab] = {
                "held": fig(lab), "in_plane": fig(lab, twin="planar"),
                "across_plane": fig(lab, twin="3-D"), "ramps": fig(lab, ramp=True),
                "conditions": {c.name: fig(lab, condition=c.name) for c in self.conditions},
                "poses": {f"theta {t:g} delta {d:g}": fig(lab, pose=i)
                          for i, (t, d) in enumerate(self.poses_deg)}}
            if self.rows.get(lab):
                err = self.row_errors(lab)
                out["rows"][lab] = {
                    "mean_n": round(float(err.mean()), 5), "max_n": round(float(err.max()), 5),
                    "conditions": {c: round(float(self.row_errors(lab, c).max()), 5)
                                   for c in self.row_conditions()}}
            if any(self.moves.get(lab, {}).values()):
                out["free_moves"][lab] = {
                    k: {"max_n": round(float(np.max(v)), 5),
                        "p99_n": round(float(np.percentile(v, 99)), 5)}
                    for k, v in self.moves[lab].items() if v}
        return out


def _r(x: float) -> float | None:
    return round(x, 5) if math.isfinite(x) else None


def _R_of_rotvec_between(R0: NDArray[np.float64], R1: NDArray[np.float64],
                         u: float) -> NDArray[np.float64]:
    """The geodesic from R0 (u = 0) to R1 (u = 1)."""
    from estimation.estimators import _rotvec_of

    return R0 @ _rotvec_to_R(u * _rotvec_of(R0.T @ R1))


class _Rig:
    """The twin, the noise and the time of one study (deterministic for a seed)."""

    def __init__(self, params: ArmParams, pretension_n: float, seed: int,
                 imu: ImuNoiseModel, tension: TensionNoiseModel,
                 tip_accelerometer: bool = True) -> None:
        self.params = params
        self.tip_accelerometer = tip_accelerometer
        self.twin = RodTwin(params, pretension_n=pretension_n)
        self.twin3 = RodTwin3D(params, pretension_n=pretension_n)
        self.rng = np.random.default_rng(seed)
        # the accelerometer's noise: its own stream, so the orientation and servo noise of a
        # seed are the same with and without the accelerometer
        self.accel_rng = np.random.default_rng([seed, 1])
        self.imu = imu
        self.tension = tension
        self.dt = 1.0 / imu.rate_hz
        self.drift_rad_s = math.radians(imu.heading_drift_deg_per_min) / 60.0
        self.t = 0.0
        self.t_tare = 0.0
        self.new_bias()

    def new_bias(self) -> None:
        """A new IMU mounting bias and servo-load offsets (one per tare); the heading drift
        starts again."""
        self.t_tare = self.t
        axis = self.rng.normal(size=3)
        self.B = _rotvec_to_R(axis / np.linalg.norm(axis)
                              * math.radians(self.imu.mount_bias_deg))
        self.t_off = self.rng.normal(scale=self.tension.offset_sigma_n,
                                     size=self.params.n_tendons)

    def solve(self, psi: NDArray[np.float64], F: NDArray[np.float64],
              q_a: NDArray[np.float64]) -> tuple[Any, str]:
        """The twin at the held ``q_a`` under tip force ``F`` (N, base): planar when F lies in
        the bending plane of δ, else 3-D."""
        across = float((rot_z(-float(psi[1])) @ F)[1])
        if abs(across) <= _IN_PLANE_TOL_N:
            return self.twin.solve(psi, F, q_actuator_m=q_a), "planar"
        return self.twin3.solve(psi, F, q_actuator_m=q_a), "3-D"

    def tared(self, specs: Sequence[FlightSpec], psi: NDArray[np.float64],
              F: NDArray[np.float64], q_a: NDArray[np.float64],
              direction: NDArray[np.float64] | None, n: int) -> tuple[list[ForceEstimator], Any]:
        """New estimators, tared on ``n`` samples at level hover with the tip force ``F``
        (the tip mass's weight), a new IMU bias; and the twin's solution there."""
        self.new_bias()
        sol, _ = self.solve(psi, F, q_a)
        level = LEVEL.R_world_base()
        ests = _estimators(specs, self.params)
        tare = [self.sample(sol.R_base_tip, sol.tensions_n, q_a, level, LEVEL.accel, direction)
                for _ in range(n)]
        for est in ests:
            est.tare(tare)
        return ests, sol

    def sample(self, R_base_tip: NDArray[np.float64], tensions: NDArray[np.float64],
               q_a: NDArray[np.float64], cond_R: NDArray[np.float64],
               accel: NDArray[np.float64], direction: NDArray[np.float64] | None,
               tip_load: NDArray[np.float64] | None = None,
               accelerometer: bool | None = None) -> ForceSample:
        """One sample as the service builds it: held displacements and the unloaded
        configuration they imply as the reference; the tip accelerometer's reading of the
        tip's specific load ``tip_load`` (g − a_tip, m/s², base frame; None: the base's, the
        tip at rest relative to it) unless ``accelerometer`` (default: the rig's) is off."""
        imu = self.imu
        s_tip = None
        if self.tip_accelerometer if accelerometer is None else accelerometer:
            f_tip = (np.array(specific_load_base(cond_R, accel)) if tip_load is None
                     else tip_load)
            # in the sensor's axes (the mounting error B is the sensor's), with white noise
            s_tip = (-(R_base_tip @ self.B).T @ f_tip
                     + self.accel_rng.normal(scale=imu.accel_sigma_mps2, size=3))
        noise = self.rng.normal(scale=math.radians(imu.white_sigma_deg), size=3)
        R_w_tip = (rot_z(self.drift_rad_s * (self.t - self.t_tare)) @ cond_R @ R_base_tip @ self.B
                   @ _rotvec_to_R(noise))
        tens = tensions + self.t_off + self.rng.normal(scale=self.tension.white_sigma_n,
                                                       size=self.params.n_tendons)
        u, v = unloaded_configuration_uv(q_a, self.params)
        theta = math.hypot(u, v)
        psi_ref = np.array([theta, math.atan2(v, u) if theta > 0.0 else 0.0])
        s = ForceSample(t_s=self.t, R_world_tip=R_w_tip, psi_ref=psi_ref, R_world_base=cond_R,
                        tensions_n=tens, q_actuator_m=q_a, accel_world_mps2=accel,
                        direction_base=direction, specific_force_tip_mps2=s_tip)
        self.t += self.dt
        return s


def _estimators(specs: Sequence[FlightSpec], params: ArmParams) -> list[ForceEstimator]:
    massless = replace(params, tip_mass_kg=0.0, backbone_mass_kg=0.0)
    return [ForceEstimator.create(s.spec.name, massless if s.massless_model else params,
                                  **s.spec.options) for s in specs]


def _feed(ests: Sequence[ForceEstimator], specs: Sequence[FlightSpec],
          s: ForceSample) -> list[NDArray[np.float64]]:
    out = []
    for est, spec in zip(ests, specs, strict=True):
        x = s if spec.spec.direction_known else replace(s, direction_base=None)
        e = est.update(x)
        out.append(e.force_base_n if e.valid else np.full(3, math.nan))
    return out


def _in_plane_direction(psi: NDArray[np.float64]) -> NDArray[np.float64]:
    """The direction prior of the phantom study: base x turned into the bending plane."""
    return np.array([math.cos(float(psi[1])), math.sin(float(psi[1])), 0.0])


def run_flight_validation(params: ArmParams | None = None, *, tip_mass_kg: float = 0.040,
                          pretension_n: float = 5.0, seed: int = 1,
                          poses_deg: Sequence[tuple[float, float]] = DEFAULT_POSES_DEG,
                          conditions: Sequence[FlightCondition] = DEFAULT_CONDITIONS,
                          row_conditions: Sequence[FlightCondition] = ROW_CONDITIONS,
                          paper_cases: int | None = None, n_moves: int = 4,
                          theta_max_deg: float = 40.0, tare_s: float = 0.5,
                          hold_s: float = 0.3, ramp_s: float = 0.25, settle_s: float = 0.2,
                          speed_fraction: float = 0.8,
                          imu: ImuNoiseModel | None = None,
                          tension: TensionNoiseModel | None = None,
                          specs: Sequence[FlightSpec] | None = None,
                          tip_accelerometer: bool = True,
                          progress: Callable[[str], None] | None = None) -> FlightResult:
    """Run the flight study (deterministic for a seed); see the module docstring.
    ``paper_cases``: how many of the paper's four (θ, δ) cases to repeat under tilt (None:
    all); ``speed_fraction``: of the servos' no-load tendon speed, as the controller's
    default; ``settle_s``: how long each free move is followed after it ends;
    ``tip_accelerometer``: whether the samples carry the tip IMU's accelerometer reading."""
    params = replace(params or ArmParams(), tip_mass_kg=tip_mass_kg, backbone_mass_kg=0.0)
    imu = imu or ImuNoiseModel()
    tension = tension or TensionNoiseModel()
    specs = tuple(specs) if specs is not None else default_flight_specs(pretension_n)
    rig = _Rig(params, pretension_n, seed, imu, tension, tip_accelerometer)
    labels = [s.label for s in specs]
    conds = tuple(conditions)
    phantom: list[tuple[str, int, str, str, bool, float]] = []
    twins: dict[str, set[str]] = {c.name: set() for c in conds}
    n_tare = max(1, round(tare_s * imu.rate_hz))
    n_hold = max(1, round(hold_s * imu.rate_hz))
    n_ramp = max(1, round(ramp_s * imu.rate_hz))
    m_t = params.tip_mass_kg

    def load(c: FlightCondition) -> NDArray[np.float64]:
        return m_t * np.array(specific_load_base(c.R_world_base(), c.accel))

    def ramp(ests: list[ForceEstimator], sp: Sequence[FlightSpec], q_a: NDArray[np.float64],
             a: tuple[FlightCondition, Any], b: tuple[FlightCondition, Any],
             d: NDArray[np.float64], n_ramp_: int, n_hold_: int,
             record: Callable[[list[NDArray[np.float64]], bool], None] | None) -> None:
        """From condition a to b (each with its twin solution): ramp, then hold."""
        (ca, sa), (cb, sb) = a, b
        for i in range(n_ramp_ + n_hold_):
            u = min(1.0, (i + 1) / n_ramp_)
            R_bt = _R_of_rotvec_between(sa.R_base_tip, sb.R_base_tip, u)
            R_wb = _R_of_rotvec_between(ca.R_world_base(), cb.R_world_base(), u)
            acc = (1.0 - u) * ca.accel + u * cb.accel
            tens = (1.0 - u) * sa.tensions_n + u * sb.tensions_n
            forces = _feed(ests, sp, rig.sample(R_bt, tens, q_a, R_wb, acc, d))
            if record is not None:
                record(forces, i < n_ramp_)

    # -- phantom force: tilts and accelerations, no contact ---------------------------------
    for pose_i, (th, de) in enumerate(poses_deg):
        psi = np.radians([th, de])
        q_a = rig.twin.actuator_commands(psi)
        d = _in_plane_direction(psi)
        if progress:
            progress(f"flight: phantom force at θ={th:g}° δ={de:g}°")
        ests, level_sol = rig.tared(specs, psi, load(LEVEL), q_a, d, n_tare)
        prev = (LEVEL, level_sol)
        for c in conds:  # each from the one before: level → c1 → c2 → …
            sol, kind = rig.solve(psi, load(c), q_a)
            twins[c.name].add(kind)

            def rec(forces: list[NDArray[np.float64]], in_ramp: bool, c: FlightCondition = c,
                    kind: str = kind, pose_i: int = pose_i) -> None:
                for lab, f in zip(labels, forces, strict=True):
                    phantom.append((lab, pose_i, c.name, kind, in_ramp,
                                    float(np.linalg.norm(f))))

            ramp(ests, specs, q_a, prev, (c, sol), d, n_ramp, n_hold, rec)
            prev = (c, sol)

    # -- the paper's rows under tilt, direction known ---------------------------------------
    row_specs = [s for s in specs if s.spec.direction_known]
    rows: dict[str, list[tuple[str, float, float, str, list[float], list[float]]]] = {
        s.label: [] for s in row_specs}
    cases = list(dict.fromkeys((r[0], float(r[1]), float(r[2])) for r in PAPER_TABLE))
    for case, th, de in cases[:paper_cases]:
        psi = np.radians([th, de])
        q_a = rig.twin.actuator_commands(psi)
        if progress:
            progress(f"flight: paper rows under tilt, {case} θ={th:g}° δ={de:g}°")
        ests, level_sol = rig.tared(row_specs, psi, load(LEVEL), q_a, None, n_tare)
        prev = (LEVEL, level_sol)
        for r in (r for r in PAPER_TABLE if (r[0], float(r[1]), float(r[2])) == (case, th, de)):
            F = np.array([r[3], 0.0, r[4]])
            d_app = F / np.linalg.norm(F)
            for c in row_conditions:  # each from the one before, the load stepping with it
                sol, _ = rig.solve(psi, F + load(c), q_a)
                last: list[NDArray[np.float64]] = []

                def keep(forces: list[NDArray[np.float64]], _in_ramp: bool,
                         last: list[NDArray[np.float64]] = last) -> None:
                    last[:] = forces

                ramp(ests, row_specs, q_a, prev, (c, sol), d_app, n_ramp, n_hold, keep)
                prev = (c, sol)
                for s, f in zip(row_specs, last, strict=True):
                    rows[s.label].append((case, th, de, c.name, F.tolist(), f.tolist()))

    # -- free moves at top speed, level hover -----------------------------------------------
    moves: dict[str, dict[str, list[float]]] = {lab: {k: [] for k in MOVE_KINDS}
                                                for lab in labels}
    move_figs = _free_moves(rig, specs, labels, moves, n_moves, theta_max_deg, speed_fraction,
                            pretension_n, n_tare, settle_s, seed, progress)
    return FlightResult(params, pretension_n, seed, tuple(specs), tuple(poses_deg), conds,
                        phantom, twins, rows, moves, move_figs,
                        {"tare_s": tare_s, "ramp_s": ramp_s, "hold_s": hold_s,
                         "speed_fraction": speed_fraction, "settle_s": settle_s,
                         "theta_max_deg": theta_max_deg})


def _free_moves(rig: _Rig, specs: Sequence[FlightSpec], labels: Sequence[str],
                moves: dict[str, dict[str, list[float]]], n_moves: int, theta_max_deg: float,
                speed_fraction: float, pretension_n: float, n_tare: int, settle_s: float,
                seed: int,
                progress: Callable[[str], None] | None) -> dict[str, float]:
    params = rig.params
    m_t = params.tip_mass_kg
    v_max = TendonMapping().max_tendon_speed_m_s * speed_fraction
    py_rng = random.Random(seed)
    f_level = np.array(specific_load_base(LEVEL.R_world_base(), LEVEL.accel))
    R_level = LEVEL.R_world_base()
    durations: list[float] = []
    acc_max = 0.0
    h = 1e-3
    for k in range(n_moves):
        de = math.radians(py_rng.uniform(-180.0, 180.0))
        th0, th1 = (math.radians(py_rng.uniform(-theta_max_deg, theta_max_deg))
                    for _ in range(2))
        e = np.array([math.cos(de), math.sin(de)])
        w0, w1 = th0 * e, th1 * e

        def psi_of(w: NDArray[np.float64], de: float = de) -> NDArray[np.float64]:
            th = float(np.hypot(w[0], w[1]))
            # the twin takes θ ≥ 0: a negative θ along e is δ + π
            return np.array([th, de if float(w @ np.array([math.cos(de), math.sin(de)])) >= 0
                             else de + math.pi])

        T = minimum_jerk_duration_s(psi_of(w0), psi_of(w1), params, v_max,
                                    pretension_n=pretension_n)
        durations.append(T)
        if progress:
            progress(f"flight: free move {k + 1}/{n_moves}, θ {math.degrees(th0):+.0f}° → "
                     f"{math.degrees(th1):+.0f}° at δ={math.degrees(de):.0f}°, {T:.3f} s")

        def w_at(t: float, w0: NDArray[np.float64] = w0, w1: NDArray[np.float64] = w1,
                 T: float = T) -> NDArray[np.float64]:
            return w0 + (w1 - w0) * minimum_jerk(t / T if T > 0 else 1.0)

        for kind in MOVE_KINDS:
            if kind == NO_ACCELEROMETER and not rig.tip_accelerometer:
                continue  # the same as the one before
            psi0 = psi_of(w0)
            ests, _ = rig.tared(specs, psi0, m_t * f_level, rig.twin.actuator_commands(psi0),
                                _in_plane_direction(psi0), n_tare)
            n = max(1, math.ceil((T + settle_s) / rig.dt))
            for i in range(n):
                t = (i + 1) * rig.dt
                w = w_at(t)
                psi = psi_of(w)
                q_a = rig.twin.actuator_commands(psi)
                f_tip = f_level
                if kind != "quasi-static":
                    p = [tip_position_uv(w_at(t + j * h), params) for j in (-1, 0, 1)]
                    a_tip = (p[0] - 2.0 * p[1] + p[2]) / (h * h)
                    acc_max = max(acc_max, float(np.linalg.norm(a_tip)))
                    f_tip = f_level - a_tip
                sol = rig.twin.solve(psi, m_t * f_tip, q_actuator_m=q_a)
                forces = _feed(ests, specs, rig.sample(
                    sol.R_base_tip, sol.tensions_n, q_a, R_level, LEVEL.accel,
                    _in_plane_direction(psi), tip_load=f_tip,
                    accelerometer=False if kind == NO_ACCELEROMETER else None))
                for lab, f in zip(labels, forces, strict=True):
                    moves[lab][kind].append(float(np.linalg.norm(f)))
    return {"moves": n_moves,
            "move_time_s_median": round(float(np.median(durations)), 4) if durations else 0.0,
            "tip_accel_max_mps2": round(acc_max, 3),
            "tip_inertia_max_n": round(m_t * acc_max, 4)}


# -- report -----------------------------------------------------------------------------------
def _f(x: float) -> str:
    return f"{x:.3f}" if math.isfinite(x) else "nan"


def render_flight_report(result: FlightResult, *, png_name: str | None,
                         json_name: str | None) -> str:
    out = io.StringIO()
    w = out.write
    p = result.params
    w("# Force estimation in flight conditions on the rod twin\n\n")
    w("Generated by `continuum-payload validate --scenario flight` (module "
      "`estimation.validate_flight`, issue 12 item 4). The product's estimators, fed the "
      "samples the service builds (tip and base attitude in NED, the base's acceleration, "
      "the held tendon displacements and the unloaded configuration they imply, servo-load "
      "tensions), against a Kirchhoff-rod twin whose tip carries a "
      f"{p.tip_mass_kg * 1e3:g} g mass in a tilting, accelerating base.\n\n")
    w("## Set-up\n\n")
    w(f"- Arm: the validation's (L = {p.length_m * 1e3:.0f} mm), tip mass "
      f"{p.tip_mass_kg * 1e3:g} g (known to the estimators unless *massless model*), "
      f"pretension {result.pretension_n:g} N; IMU and servo noise as in the paper scenario "
      f"(`estimation.validate`). Seed {result.seed}.\n")
    st = result.settings
    w(f"- Each pose is tared at level hover ({st['tare_s']:g} s); then the conditions follow "
      f"one another, each entered by a {st['ramp_s']:g} s ramp from the one before and held "
      f"{st['hold_s']:g} s. Phantom force = |F| "
      "of every sample in the ramp and hold (true external force 0), over the poses "
      + ", ".join(f"(θ {t:g}°, δ {d:g}°)" for t, d in result.poses_deg) + ".\n")
    w("- Direction known (phantom study): base x turned into the bending plane "
      "(cos δ, sin δ, 0), a lateral contact direction. Paper rows: the applied direction; "
      "each row is tared with the arm unloaded at level, then held through the tilts one "
      "after another; its estimate is the last sample's.\n")
    w("- Loads across the bending plane (a roll at δ = 0, a lateral acceleration) are solved on "
      "the 3-D rod twin, which twists; the constant-curvature model the estimators use does "
      "not (see the paper scenario's out-of-plane study).\n")
    if json_name:
        w(f"- Every figure is also in `{json_name}`.\n")
    w("\n")
    if png_name:
        w(f"![flight validation]({png_name})\n\n")
    figs = result.figures()
    w("## Summary against issue 12's targets\n\n")
    w("Phantom force (no contact; target ≤ 0.02 N), max / p99 in N, over the held samples: "
      "with the load in the bending plane (planar twin), across it (3-D twin), and over the "
      "ramps between conditions. Paper rows under tilt (direction known; target ≤ 0.03 N): "
      "error norm mean / max. Free moves: max / p99.\n\n")
    w("| estimator | phantom, in-plane | phantom, across-plane | phantom, ramps | paper rows "
      "under tilt | free moves, quasi-static | free moves, with tip inertia | free moves, "
      "with tip inertia, no tip accelerometer |\n"
      "|---|---|---|---|---|---|---|---|\n")

    def pair(d: dict[str, Any] | None) -> str:
        if not d or d.get("max_n") is None:
            return "–"
        return f"{_f(d['max_n'])} / {_f(d['p99_n'])}"

    for s in result.specs:
        lab = s.label
        ph = figs["phantom"][lab]
        rw = figs["rows"].get(lab)
        mv = figs["free_moves"].get(lab, {})
        w(f"| {lab} | {pair(ph['in_plane'])} | {pair(ph['across_plane'])} | "
          f"{pair(ph['ramps'])} | "
          + (f"{_f(rw['mean_n'])} / {_f(rw['max_n'])}" if rw else "–")
          + f" | {pair(mv.get('quasi-static'))} | {pair(mv.get('with tip inertia'))} | "
          f"{pair(mv.get(NO_ACCELEROMETER))} |\n")
    w("\n## Phantom force per condition (held samples, max / p99 over the poses, N)\n\n")
    w("| condition | twin | " + " | ".join(s.label for s in result.specs) + " |\n")
    w("|---|---|" + "---|" * len(result.specs) + "\n")
    for c in result.conditions:
        cells = [pair(figs["phantom"][s.label]["conditions"][c.name]) for s in result.specs]
        w(f"| {c.name} | {', '.join(sorted(result.twins[c.name]))} | " + " | ".join(cells)
          + " |\n")
    w("\n## Phantom force per pose (held samples, max / p99 over the conditions, N)\n\n")
    w("| pose | " + " | ".join(s.label for s in result.specs) + " |\n")
    w("|---|" + "---|" * len(result.specs) + "\n")
    for t, d in result.poses_deg:
        key = f"theta {t:g} delta {d:g}"
        w(f"| θ {t:g}°, δ {d:g}° | "
          + " | ".join(pair(figs["phantom"][s.label]["poses"][key]) for s in result.specs)
          + " |\n")
    row_labels = [lab for lab in result.rows if result.rows[lab]]
    if row_labels:
        w("\n## The paper's rows under tilt, direction known (error norm per row, N)\n\n")
        w("| case | θ | δ | applied x, z (N) | condition | "
          + " | ".join(row_labels) + " |\n|---|---|---|---|---|" + "---|" * len(row_labels)
          + "\n")
        first = result.rows[row_labels[0]]
        for i, (case, th, de, cond, a, _e) in enumerate(first):
            errs = [float(np.linalg.norm(np.subtract(result.rows[lab][i][4],
                                                     result.rows[lab][i][5])))
                    for lab in row_labels]
            w(f"| {case} | {th:g}° | {de:g}° | {a[0]:.3f}, {a[2]:.3f} | {cond} | "
              + " | ".join(_f(x) for x in errs) + " |\n")
    mf = result.move_figures
    w("\n## Free moves at top speed\n\n")
    w(f"{mf.get('moves', 0)} minimum-jerk moves through the straight pose at a random δ "
      f"(θ within ±{result.settings.get('theta_max_deg', 0):g}°), at the controller's top "
      f"speed (median {mf.get('move_time_s_median', 0)}"
      f" s), level hover, followed {result.settings.get('settle_s', 0):g} s after each. "
      f"*Quasi-static*: the twin carries the tip mass's "
      f"weight only; *with tip inertia*: also −m·a_tip along the commanded path (up to "
      f"{mf.get('tip_accel_max_mps2', 0)} m/s², {mf.get('tip_inertia_max_n', 0)} N for the "
      f"tip mass), which the estimators remove with the tip accelerometer's reading "
      f"(a_tip − g, in every sample); *no tip accelerometer*: the same moves, the samples "
      f"without that reading (the estimators know only the base's load, and widen their "
      f"covariance while the arm moves).\n\n")
    w(_findings(result, figs))
    return out.getvalue()


def _findings(result: FlightResult, figs: dict[str, Any]) -> str:
    out = io.StringIO()
    w = out.write
    w("\n## What the figures say\n\n")
    for s in result.specs:
        lab = s.label
        ph = figs["phantom"][lab]
        parts = []
        for key, what in (("in_plane", "in the bending plane"),
                          ("across_plane", "across it")):
            mx = ph[key]["max_n"]
            if mx is not None:
                met = "meets" if mx <= PHANTOM_TARGET_N else "misses"
                parts.append(f"{what} {_f(mx)} N ({met} 0.02 N)")
        w(f"- {lab}: phantom max " + ", ".join(parts) + ".\n")
    for lab, rw in figs["rows"].items():
        met = "meets" if rw["max_n"] <= ROW_TARGET_N else "misses"
        w(f"- {lab}, paper rows under tilt: max error norm {_f(rw['max_n'])} N ({met} the "
          f"0.03 N target).\n")
    w("\n")
    return out.getvalue()


def render_flight_plot(result: FlightResult, path: str) -> bool:
    """Bars of the phantom force per condition (max over poses) per estimator, and the error
    norms of the paper's rows per tilt. Returns False when matplotlib is not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(12, 9))
    names = [c.name for c in result.conditions]
    x = np.arange(len(names))
    width = 0.8 / max(1, len(result.specs))
    for j, s in enumerate(result.specs):
        vals = [result.phantom_figures(s.label, condition=n)[0] for n in names]
        ax0.bar(x + j * width, vals, width, label=s.label)
    ax0.axhline(PHANTOM_TARGET_N, color="k", ls="--", lw=1, label="target 0.02 N")
    ax0.set_yscale("log")
    ax0.set_xticks(x + 0.4 - width / 2, names, rotation=30, ha="right", fontsize=8)
    ax0.set_ylabel("phantom |F| max (N)")
    ax0.set_title(f"no contact, {result.params.tip_mass_kg * 1e3:g} g tip mass, tared level")
    ax0.legend(fontsize=7, ncol=2)
    ax0.grid(True, axis="y", alpha=0.3)
    rnames = result.row_conditions()
    xr = np.arange(len(rnames))
    labels = [lab for lab in result.rows if result.rows[lab]]
    wr = 0.8 / max(1, len(labels))
    for j, lab in enumerate(labels):
        vals = [float(result.row_errors(lab, n).max()) if result.row_errors(lab, n).size
                else 0.0 for n in rnames]
        ax1.bar(xr + j * wr, vals, wr, label=lab)
    ax1.axhline(ROW_TARGET_N, color="k", ls="--", lw=1, label="target 0.03 N")
    ax1.set_xticks(xr + 0.4 - wr / 2, rnames, fontsize=8)
    ax1.set_ylabel("paper rows: max error norm (N)")
    ax1.legend(fontsize=7)
    ax1.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def write_flight_json(result: FlightResult, path: str) -> None:
    with open(path, "w", encoding="utf-8") as f:
        json.dump(result.figures(), f, indent=1, ensure_ascii=False)
        f.write("\n")
