"""Validation of the estimators against the rod twin: the paper's experiment re-created.

The paper (content/exp_imu_force_est.tex, tab_force_sensing.tex) bends the arm to θ = 45° and
30° at δ = 0° (inward loading) and δ = 180° (outward loading) and hangs 20–100 g on the tip
through pulleys, the force direction measured by an EM tracker. We apply *the paper's applied
force vectors* (its table, embedded below) to the :class:`~estimation.twin.RodTwin`, synthesise
the tip-IMU and servo-load streams with the noise models below, and run every estimator.

IMU noise model (BNO08x; datasheet: rotation vector 2.0° static / 3.5° dynamic accuracy, game
rotation vector 1.5° / 2.5°, game-RV heading drift ≈0.5°/min):
- the absolute (static) error is modelled as a constant mounting-side rotation bias of
  ``mount_bias_deg`` (2°) about a random axis — removed by the tare, which is what the paper's
  Δψ = ψ̄ − ψ_ref does too;
- white noise ``white_sigma_deg`` (0.1°, assumed: the datasheet gives no noise density for the
  fused output; 0.1° rms is conservative for a static sensor at 100 Hz) per axis;
- heading drift ``heading_drift_deg_per_min`` (0.5°/min) about the world vertical (the rig's
  base z), growing from the tare.
Servo Present Load noise: white ``white_sigma_n`` (0.5 N, ≈4 units of 0.1 % of an XL430's
≈1.4 N·m stall torque on a 10 mm pulley) plus a constant per-servo offset ``offset_sigma_n``
(1 N, removed by the tare).

Metrics are computed both as the paper does (mean and population sd of the pooled |x| and |z|
component errors of the 10 rows per loading direction) and as vector-norm errors.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from arm import ArmParams
from estimation.estimators import ForceEstimate, ForceEstimator, ForceSample
from estimation.force import jacobian_v_psi
from estimation.twin import RodTwin, rot_z

__all__ = [
    "PAPER_TABLE",
    "EstimatorSpec",
    "ImuNoiseModel",
    "RowResult",
    "TensionNoiseModel",
    "ValidationResult",
    "default_specs",
    "out_of_plane_study",
    "paper_metrics",
    "render_plot",
    "render_report",
    "run_validation",
]

# case, theta_deg, delta_deg, applied_x, applied_z, estimated_x, estimated_z (N, base frame)
PAPER_TABLE: tuple[tuple[str, float, float, float, float, float, float], ...] = (
    ("inward", 45, 0, 0.170, -0.097, 0.060, -0.035),
    ("inward", 45, 0, 0.339, -0.197, 0.245, -0.141),
    ("inward", 45, 0, 0.503, -0.306, 0.522, -0.302),
    ("inward", 45, 0, 0.675, -0.403, 0.683, -0.395),
    ("inward", 45, 0, 0.845, -0.502, 0.872, -0.500),
    ("outward", 45, 180, 0.193, 0.038, 0.152, 0.013),
    ("outward", 45, 180, 0.388, 0.056, 0.247, 0.144),
    ("outward", 45, 180, 0.583, 0.083, 0.613, 0.173),
    ("outward", 45, 180, 0.777, 0.105, 0.744, 0.204),
    ("outward", 45, 180, 0.875, 0.118, 0.803, 0.230),
    ("inward", 30, 0, 0.180, -0.078, 0.119, -0.059),
    ("inward", 30, 0, 0.358, -0.160, 0.228, -0.114),
    ("inward", 30, 0, 0.537, -0.241, 0.554, -0.279),
    ("inward", 30, 0, 0.709, -0.336, 0.664, -0.334),
    ("inward", 30, 0, 0.887, -0.419, 0.880, -0.442),
    ("outward", 30, 180, 0.195, 0.024, 0.110, 0.012),
    ("outward", 30, 180, 0.389, 0.047, 0.303, 0.075),
    ("outward", 30, 180, 0.583, 0.078, 0.524, 0.112),
    ("outward", 30, 180, 0.775, 0.120, 0.696, 0.245),
    ("outward", 30, 180, 0.871, 0.142, 0.812, 0.292),
)


@dataclass(frozen=True, slots=True)
class ImuNoiseModel:
    white_sigma_deg: float = 0.1
    mount_bias_deg: float = 2.0
    heading_drift_deg_per_min: float = 0.5
    rate_hz: float = 100.0
    #: the accelerometer's white noise per axis (m/s²; the RVC frame's 1 mg resolution and the
    #: BNO08x accelerometer's noise at 100 Hz), for the flight scenario's tip accelerometer
    accel_sigma_mps2: float = 0.02


@dataclass(frozen=True, slots=True)
class TensionNoiseModel:
    white_sigma_n: float = 0.5
    offset_sigma_n: float = 1.0


@dataclass(frozen=True, slots=True)
class EstimatorSpec:
    """An estimator run in the validation: a label, the factory name and options, and
    whether each sample carries the applied direction (the paper's EM-measured one)."""

    label: str
    name: str
    options: dict[str, Any] = field(default_factory=dict)
    direction_known: bool = False


def default_specs(pretension_n: float) -> tuple[EstimatorSpec, ...]:
    common = {"pretension_n": pretension_n}
    return (
        EstimatorSpec("paper", "paper", {**common, "average_n": 3}),
        EstimatorSpec("directional (direction known)", "directional",
                      {**common, "average_n": 10}, direction_known=True),
        EstimatorSpec("observer (direction known)", "observer", dict(common),
                      direction_known=True),
        EstimatorSpec("observer (no prior)", "observer", dict(common)),
    )


@dataclass(frozen=True, slots=True)
class RowResult:
    case: str
    theta_deg: float
    delta_deg: float
    applied_n: NDArray[np.float64]  # (3,)
    estimated_n: NDArray[np.float64]  # (3,)
    sigma_n: NDArray[np.float64]  # (3,) reported per-axis σ
    covariance_n2: NDArray[np.float64]
    valid: bool
    psi_measured: NDArray[np.float64]  # the estimator's measured (loaded) configuration

    @property
    def error_n(self) -> NDArray[np.float64]:
        """applied − estimated, like the paper's table."""
        return self.applied_n - self.estimated_n

    def seen_error_n(self, params: ArmParams) -> float:
        """Norm of the error projected on range(J_v) at the measured (loaded) configuration:
        the force directions the tip rotation there responds to."""
        J = jacobian_v_psi(self.psi_measured, params)
        Q, _ = np.linalg.qr(J)
        e = self.error_n
        return float(np.linalg.norm(Q @ (Q.T @ e)))

    def covered_2sigma(self) -> bool:
        return bool(np.all(np.abs(self.error_n) <= 2.0 * self.sigma_n))


@dataclass
class ValidationResult:
    params: ArmParams
    pretension_n: float
    imu: ImuNoiseModel
    tension: TensionNoiseModel
    seed: int
    rows: dict[str, list[RowResult]]  # label -> rows (PAPER_TABLE order)

    def metrics(self, label: str, case: str) -> dict[str, float]:
        rows = [r for r in self.rows[label] if r.case == case]
        comp = np.array([abs(c) for r in rows for c in (r.error_n[0], r.error_n[2])])
        norm = np.array([float(np.linalg.norm(r.error_n)) for r in rows])
        seen = np.array([r.seen_error_n(self.params) for r in rows])
        cover = np.array([r.covered_2sigma() for r in rows])
        return {
            "component_mean_n": float(comp.mean()),
            "component_sd_n": float(comp.std()),
            "norm_mean_n": float(norm.mean()),
            "norm_sd_n": float(norm.std()),
            "seen_mean_n": float(seen.mean()),
            "coverage_2sigma": float(cover.mean()),
            "valid_fraction": float(np.mean([r.valid for r in rows])),
        }


def paper_metrics(case: str) -> dict[str, float]:
    """The paper's own figures recomputed from its table (pooled |x|, |z|; vector norm)."""
    rows = [r for r in PAPER_TABLE if r[0] == case]
    err = np.array([[r[3] - r[5], r[4] - r[6]] for r in rows])
    comp = np.abs(err).ravel()
    norm = np.linalg.norm(err, axis=1)
    return {"component_mean_n": float(comp.mean()), "component_sd_n": float(comp.std()),
            "norm_mean_n": float(norm.mean()), "norm_sd_n": float(norm.std())}


def _rotvec_to_R(rv: NDArray[np.float64]) -> NDArray[np.float64]:
    ang = float(np.linalg.norm(rv))
    if ang < 1e-15:
        return np.eye(3)
    k = rv / ang
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(ang) * K + (1.0 - math.cos(ang)) * (K @ K)


def run_validation(params: ArmParams | None = None, *, pretension_n: float = 5.0,
                   imu: ImuNoiseModel | None = None, tension: TensionNoiseModel | None = None,
                   seed: int = 1, tare_s: float = 1.0, row_s: float = 2.0,
                   specs: Sequence[EstimatorSpec] | None = None,
                   progress: Callable[[str], None] | None = None) -> ValidationResult:
    """Re-create the paper's experiment on the twin and run the estimators (deterministic for
    a given seed). Each case (θ, δ) is tared unloaded for ``tare_s``, then each of its five
    loads is held for ``row_s``; an estimator's result for a row is its estimate at the row's
    last sample."""
    params = params or ArmParams()
    imu = imu or ImuNoiseModel()
    tension = tension or TensionNoiseModel()
    specs = tuple(specs) if specs is not None else default_specs(pretension_n)
    twin = RodTwin(params, pretension_n=pretension_n)
    rng = np.random.default_rng(seed)
    rows: dict[str, list[RowResult]] = {s.label: [] for s in specs}
    cases: list[tuple[str, float, float]] = []
    for r in PAPER_TABLE:
        key = (r[0], r[1], r[2])
        if key not in cases:
            cases.append(key)
    dt = 1.0 / imu.rate_hz
    n_tare = max(1, round(tare_s * imu.rate_hz))
    n_row = max(1, round(row_s * imu.rate_hz))
    drift_rad_s = math.radians(imu.heading_drift_deg_per_min) / 60.0
    for case, theta_deg, delta_deg in cases:
        psi_cmd = np.radians([theta_deg, delta_deg])
        q_a = twin.actuator_commands(psi_cmd)
        loads = [np.array([r[3], 0.0, r[4]]) for r in PAPER_TABLE
                 if (r[0], r[1], r[2]) == (case, theta_deg, delta_deg)]
        if progress:
            progress(f"twin: {case} θ={theta_deg:g}° δ={delta_deg:g}°")
        sols = [twin.solve(psi_cmd)] + [twin.solve(psi_cmd, F) for F in loads]
        axis = rng.normal(size=3)
        B = _rotvec_to_R(axis / np.linalg.norm(axis) * math.radians(imu.mount_bias_deg))
        t_off = rng.normal(scale=tension.offset_sigma_n, size=params.n_tendons)
        # One sample stream per case, shared by every estimator.
        stream: list[tuple[ForceSample, int]] = []  # (sample, row index or -1 for tare)
        t = 0.0
        segments = [(0, n_tare, -1)] + [(i + 1, n_row, i) for i in range(len(loads))]
        for sol_i, n, row_i in segments:
            sol = sols[sol_i]
            d_app = None if row_i < 0 else loads[row_i] / np.linalg.norm(loads[row_i])
            for _ in range(n):
                noise = rng.normal(scale=math.radians(imu.white_sigma_deg), size=3)
                R_w_tip = rot_z(drift_rad_s * t) @ sol.R_base_tip @ B @ _rotvec_to_R(noise)
                tens = sol.tensions_n + t_off + rng.normal(scale=tension.white_sigma_n,
                                                           size=params.n_tendons)
                stream.append((ForceSample(t_s=t, R_world_tip=R_w_tip, psi_ref=psi_cmd,
                                           tensions_n=tens, q_actuator_m=q_a,
                                           direction_base=d_app), row_i))
                t += dt
        for spec in specs:
            est = ForceEstimator.create(spec.name, params, **spec.options)
            est.tare([s for s, ri in stream if ri < 0])
            last: dict[int, ForceEstimate] = {}
            for s, ri in stream:
                if ri < 0:
                    continue
                if not spec.direction_known:
                    s = ForceSample(s.t_s, s.R_world_tip, s.psi_ref, s.R_world_base,
                                    s.tensions_n, s.q_actuator_m)
                last[ri] = est.update(s)
            for i, F in enumerate(loads):
                e = last[i]
                rows[spec.label].append(RowResult(case, theta_deg, delta_deg, F,
                                                  e.force_base_n, e.sigma_n(),
                                                  e.covariance_n2, e.valid,
                                                  e.psi_measured))
    # Reorder rows to PAPER_TABLE order (cases were visited in that order already).
    return ValidationResult(params, pretension_n, imu, tension, seed, rows)


# -- report ---------------------------------------------------------------------------------------
def _f(x: float) -> str:
    return f"{x:.3f}"


def render_report(result: ValidationResult, *, png_name: str | None,
                  extra: Sequence[ValidationResult] = (),
                  out_of_plane: Sequence[tuple[float, float, float]] = ()) -> str:
    out = io.StringIO()
    w = out.write
    w("# Force-estimation validation on the rod twin\n\n")
    w("Generated by `continuum-payload validate` (module `estimation.validate`). The paper's "
      "experiment (θ = 45°/30°, δ = 0° inward / 180° outward, tip loads 20–100 g with the "
      "paper's applied force vectors) re-created on an independent Kirchhoff-rod twin "
      "(`estimation.twin`), not on the constant-curvature model the estimators use.\n\n")
    p = result.params
    w("## Set-up\n\n")
    w(f"- Arm: L = {p.length_m * 1e3:.0f} mm, r = {p.pitch_radius_m * 1e3:.0f} mm, "
      f"E_pI_p/L = {p.bending_stiffness_nm_per_rad * 1e3:.1f} N·mm/rad, "
      f"k = E_TA/L = {p.tendon_stiffness_n_per_m:.0f} N/m; servos hold the CC holding "
      f"tendon lengths plus a pretension of {result.pretension_n:g} N in every tendon.\n")
    imu, ten = result.imu, result.tension
    w(f"- IMU (BNO08x): constant {imu.mount_bias_deg:g}° orientation bias (random axis, "
      f"removed by the tare), white noise {imu.white_sigma_deg:g}° per axis at "
      f"{imu.rate_hz:g} Hz, heading drift {imu.heading_drift_deg_per_min:g}°/min from the "
      f"tare. Servo Present Load: {ten.white_sigma_n:g} N white, {ten.offset_sigma_n:g} N "
      f"offsets (tared).\n")
    w("- Why this IMU model: the BNO08x datasheet gives absolute accuracy (rotation vector 2.0° "
      "static / 3.5° dynamic, game rotation vector 1.5° / 2.5°) and the game vector's heading "
      "drift (≈0.5°/min), not a noise density. The absolute error is, for a still sensor, "
      "mostly a slowly varying bias — the tare (like the paper's Δψ = ψ̄ − ψ_ref) removes it; "
      "the white noise is an assumption (conservative for a static BNO08x at 100 Hz); the "
      "drift is simulated as it grows after the tare (its tilt part is gravity-referenced "
      "and does not drift).\n")
    w("- Estimators: `paper` averages 3 samples (as the paper); `directional` 10; the observer "
      "filters continuously. All are told the same noise figures the simulation uses "
      "(imu_sigma_deg 0.1, tension_sigma_n 0.5) and the servo commands; the direction prior, "
      "when known, is the applied force's direction (the paper measured it with an EM "
      "tracker).\n")
    w(f"- Per configuration: tare 1 s unloaded, then each load held 2 s; the row's estimate is "
      f"the estimator's output at the last sample. Seed {result.seed}.\n")
    w("- Errors are applied − estimated (N, base frame). *Component*: mean and population sd "
      "of the pooled |x|, |z| errors of the 10 rows per loading direction (how the paper "
      "computes its 0.039/0.072 N). *Norm*: the 3-D vector-norm error (y included). *Seen*: "
      "norm of the error projected on range(J_v) at the measured configuration — what one "
      "orientation measurement can observe. *2σ cover*: fraction of rows with every axis' "
      "error within the reported 2σ.\n\n")
    if png_name:
        w(f"![force estimation]({png_name})\n\n")
    w("## Summary\n\n")
    w("| estimator | case | component mean ± sd (N) | norm mean ± sd (N) | seen (N) | "
      "2σ cover |\n|---|---|---|---|---|---|\n")
    for case in ("inward", "outward"):
        m = paper_metrics(case)
        w(f"| paper's experiment (its table) | {case} | {_f(m['component_mean_n'])} ± "
          f"{_f(m['component_sd_n'])} | {_f(m['norm_mean_n'])} ± {_f(m['norm_sd_n'])} | – | – |\n")
    for label in result.rows:
        for case in ("inward", "outward"):
            m = result.metrics(label, case)
            w(f"| {label} | {case} | {_f(m['component_mean_n'])} ± {_f(m['component_sd_n'])} | "
              f"{_f(m['norm_mean_n'])} ± {_f(m['norm_sd_n'])} | {_f(m['seen_mean_n'])} | "
              f"{m['coverage_2sigma'] * 100:.0f} % |\n")
    w("\n")
    for label, rows in result.rows.items():
        w(f"## {label}\n\n")
        for case, th, de in dict.fromkeys((r.case, r.theta_deg, r.delta_deg) for r in rows):
            w(f"**{case}, θ = {th:g}°, δ = {de:g}°**\n\n")
            w("| applied x | applied z | est. x | est. y | est. z | err x | err z | 2σ x | "
              "2σ z |\n|---|---|---|---|---|---|---|---|---|\n")
            for r in rows:
                if (r.case, r.theta_deg, r.delta_deg) != (case, th, de):
                    continue
                a, e, s = r.applied_n, r.estimated_n, r.sigma_n
                w(f"| {_f(a[0])} | {_f(a[2])} | {_f(e[0])} | {_f(e[1])} | {_f(e[2])} | "
                  f"{_f(a[0] - e[0])} | {_f(a[2] - e[2])} | {_f(2 * s[0])} | {_f(2 * s[2])} |"
                  f"{'' if r.valid else ' invalid'}\n")
            w("\n")
    w(_explanation(result, extra))
    if out_of_plane:
        w(render_out_of_plane(out_of_plane))
    for ex in extra:
        w(f"## Sensitivity: pretension {ex.pretension_n:g} N\n\n")
        w("| estimator | case | component mean ± sd (N) | norm mean ± sd (N) |\n"
          "|---|---|---|---|\n")
        for label in ex.rows:
            for case in ("inward", "outward"):
                m = ex.metrics(label, case)
                w(f"| {label} | {case} | {_f(m['component_mean_n'])} ± "
                  f"{_f(m['component_sd_n'])} | {_f(m['norm_mean_n'])} ± "
                  f"{_f(m['norm_sd_n'])} |\n")
        w("\n")
    return out.getvalue()


def _explanation(result: ValidationResult, extra: Sequence[ValidationResult]) -> str:
    """Why the paper's method errs as it does, with numbers from this run."""
    p = result.params
    out = io.StringIO()
    w = out.write
    w("## Why the paper's method errs, and why the others do not\n\n")
    w("Per configuration: the direction of J_vθ (the only in-plane force direction one tip "
      "angle responds to) and of the applied loads in the x–z plane (angle from +x_b "
      "towards +z_b), and the mean load component perpendicular to J_vθ, which no "
      "orientation-only estimator can see:\n\n")
    w("| case | θ | J_vθ direction | applied direction | mean unseen component (N) | "
      "paper: mean error along J_vθ (N) |\n|---|---|---|---|---|---|\n")
    paper_label = next(iter(result.rows))
    for case, th, de in dict.fromkeys((r[0], float(r[1]), float(r[2])) for r in PAPER_TABLE):
        J = jacobian_v_psi(np.radians([th, de]), p)[:, 0]
        jt = J / np.linalg.norm(J)
        jt = jt if jt[0] >= 0 else -jt
        rows = [r for r in result.rows[paper_label]
                if (r.case, r.theta_deg, r.delta_deg) == (case, th, de)]
        app = np.array([r.applied_n for r in rows])
        ang_app = np.degrees(np.arctan2(app[:, 2], app[:, 0])).mean()
        unseen = np.abs(app[:, 0] * jt[2] - app[:, 2] * jt[0]).mean()
        along = np.mean([abs(float(r.error_n @ jt)) for r in rows])
        w(f"| {case} | {th:g}° | {math.degrees(math.atan2(jt[2], jt[0])):+.1f}° | "
          f"{ang_app:+.1f}° | {unseen:.3f} | {along:.3f} |\n")
    k_paper = p.bending_stiffness_nm_per_rad + 0.5 * p.n_tendons * p.tendon_stiffness_n_per_m \
        * p.pitch_radius_m**2
    k_one = p.bending_stiffness_nm_per_rad + p.tendon_stiffness_n_per_m * p.pitch_radius_m**2
    w("\n")
    w("- **Observability, not the active term.** Inward loads happen to point almost along "
      "J_vθ, so the paper's projection (J_vᵀ)⁺ loses little; outward loads point 20–30° away "
      "from it, and the perpendicular part is reported as zero — the paper's outward "
      "estimates are rotated towards J_vθ (too much +z), exactly the pattern of its own "
      "table. Along J_vθ the paper's method is accurate (last column). The active-stiffness "
      "term the paper blames changes only K_δδ (β = π/2 makes q linear in θ), so it cannot "
      "cause in-plane errors.\n")
    w(f"- **Sign of the tendon term.** With the printed minus, K_θθ = "
      f"{(p.bending_stiffness_nm_per_rad - (k_paper - p.bending_stiffness_nm_per_rad)) * 1e3:.0f}"
      f" N·mm/rad (negative: an unstable arm); with the corrected plus it is "
      f"{k_paper * 1e3:.0f} N·mm/rad, which the twin confirms while both in-plane tendons are "
      f"taut.\n")
    w(f"- **Pull-only tendons.** The paper's K_q holds all four tendons. If the slack-side "
      f"tendon goes slack (no pretension), only one in-plane tendon resists: "
      f"K_θθ ≈ {k_one * 1e3:.0f} N·mm/rad, so the paper's K_ψ overstates the stiffness and "
      f"its outward forces come out ≈{k_paper / k_one:.1f}× too large")
    if extra:
        m = extra[0].metrics(paper_label, "outward")
        w(f" (sensitivity run below: outward component error {m['component_mean_n']:.3f} N)")
    w(". The paper's real outward errors are far smaller than that, which is why the twin "
      f"holds {result.pretension_n:g} N pretension by default (both in-plane tendons stay "
      "taut over 20–100 g).\n")
    w("- **What removes the error.** With the direction known (the paper measured it with an "
      "EM tracker), the one measured component fixes the whole force: `directional` and "
      "`observer` evaluate the nonlinear CC statics (pull-only tensions, large deflection) "
      "at the measured configuration, the tip force acting through the rod's shape under it "
      "(`estimation.rodshape`; the CC arc's own tip-angle relation is within ≈3 % of the "
      "rod at 1 N). What remains is the IMU noise and the model's discretisation. "
      "Without a prior, `observer` reports the seen part accurately and a 2σ of several "
      "newtons along the unseen direction, so its coverage stays honest.\n\n")
    return out.getvalue()


def out_of_plane_study(params: ArmParams | None = None, *, pretension_n: float = 5.0,
                       force_n: float = 0.3,
                       thetas_deg: Sequence[float] = (0.0, 10.0, 20.0, 30.0, 45.0),
                       ) -> list[tuple[float, float, float]]:
    """On the 3-D rod twin, a tip force ``force_n`` across the bending plane (base y at
    δ = 0), noise-free: (θ_deg, directional estimate / applied, rod twist at the tip in deg)
    per θ. Shows where the CC model (no torsion) stops describing the rod."""
    from estimation.twin import RodTwin3D

    params = params or ArmParams()
    twin = RodTwin3D(params, pretension_n=pretension_n)
    out = []
    F = np.array([0.0, force_n, 0.0])
    for th in thetas_deg:
        psi = np.radians([th, 0.0])
        sol = twin.solve(psi, F)
        est = ForceEstimator.create("directional", params, pretension_n=pretension_n)
        e = est.update(ForceSample.make(0.0, sol.R_base_tip, psi,
                                        q_actuator_m=twin.actuator_commands(psi),
                                        direction_base=F / force_n))
        R = sol.R_base_tip
        # Twist: rotation about the tip axis relative to the CC frame with the same z-axis.
        th_m = math.atan2(math.hypot(R[0, 2], R[1, 2]), R[2, 2])
        de_m = math.atan2(R[1, 2], R[0, 2])
        R_cc = rot_z(de_m) @ _rot_y(th_m) @ rot_z(-de_m)
        twist = math.degrees(math.atan2((R_cc.T @ R)[1, 0], (R_cc.T @ R)[0, 0]))
        out.append((float(th), float(e.force_base_n @ F) / force_n**2, twist))
    return out


def _rot_y(a: float) -> NDArray[np.float64]:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def render_out_of_plane(rows: Sequence[tuple[float, float, float]], force_n: float = 0.3) -> str:
    out = io.StringIO()
    w = out.write
    w("## Beyond the paper: out-of-plane loads (3-D rod twin)\n\n")
    w(f"A {force_n:g} N tip force across the bending plane (base y, δ = 0), no noise, "
      "`directional` with the direction known, on `RodTwin3D` (bending about both axes, "
      "torsion GJ of the NiTi wire plus the tendons' helix stiffness):\n\n")
    w("| θ | estimate / applied | tip twist (deg) |\n|---|---|---|\n")
    for th, ratio, twist in rows:
        w(f"| {th:g}° | {ratio:.2f} | {twist:+.2f} |\n")
    w("\nThe single backbone is torsionally soft: at a bent pose an out-of-plane force turns "
      "the tip sideways more than the constant-curvature arc can (a CC-only estimate reads "
      "≈ 1 + 1.9·θ² times the force: 1.23 at 20°, 2.2 at 45°). The estimators model the "
      "twist, linearised about the rod's loaded shape from the backbone's E·I and Poisson's ratio "
      "(`arm.backbone_poisson_ratio`, 0.33 for NiTi, as the twin's) and the tendons "
      "(`estimation.rodshape`); what is left is the table's. It assumes the real backbone "
      "twists as a bare wire: spacer disks or tendon friction would stiffen it; calibrate "
      "on the real arm if out-of-plane contact matters.\n\n")
    return out.getvalue()


def render_plot(result: ValidationResult, path: str) -> bool:
    """A figure like the paper's: applied and estimated force vectors (x–z) per
    configuration. Returns False (writing nothing) when matplotlib is not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    labels = list(result.rows)
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5))
    markers = ["o", "s", "^", "v", "D"]
    for ax, th in zip(axes, (45.0, 30.0), strict=True):
        for case, color in (("inward", "tab:red"), ("outward", "tab:blue")):
            first = result.rows[labels[0]]
            app = np.array([r.applied_n for r in first if r.theta_deg == th and r.case == case])
            ax.plot(app[:, 0], app[:, 2], "k*-", ms=10, lw=1,
                    label="applied" if case == "inward" else None)
            for j, label in enumerate(labels):
                est = np.array([r.estimated_n for r in result.rows[label]
                                if r.theta_deg == th and r.case == case])
                ax.plot(est[:, 0], est[:, 2], markers[j % len(markers)], color=color,
                        mfc="none", alpha=0.85,
                        label=f"{label}" if case == "inward" else None)
        ax.set_title(f"θ = {th:g}°  (red: δ = 0° inward, blue: δ = 180° outward)")
        ax.set_xlabel("F_x (N, base frame)")
        ax.set_ylabel("F_z (N, base frame)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True
