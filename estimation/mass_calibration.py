"""The tip mass from a log of the unloaded arm at several tilts or poses (issue 12).

For an arm whose gripper nobody weighed: the arm's own weight bends it, and how much depends on
where gravity points in the base frame. A log of the **unloaded** arm (nothing touching it)
while the airframe is tilted by hand (±15–20° in pitch and roll) and/or while the arm is moved
through bent poses holds that dependence; the tip mass is the one that explains it.

Model, per sample ``i`` (``estimation.selfload``): with the tendons held at ``q_i`` (the log's
held tendon displacements) and the specific load ``f_i = R_world_baseᵀ·(g·e_z − a_i)``, the
arm takes the configuration ``w_i(m)`` = :func:`~estimation.selfload.loaded_configuration_uv`
of an arm with tip mass ``m`` (its backbone mass as configured), so the IMU reads

    R_meas,i = R_cc(w_i(m))·B        (B: the constant tip-side orientation bias a tare removes)

Least squares over ``x = (m, b)`` with ``b`` the rotation vector of ``B``: the residuals
``r_i = rotvec(R_cc(w_i(m))ᵀ·R_meas,i) − b`` (3 per sample, rad), by Gauss–Newton (the
residual is nearly linear in ``m``: 3–5 iterations). The bias absorbs whatever is constant;
``m`` is seen only through how the deflection *varies* across the log, so a log at one tilt
and one pose cannot tell a tip mass from an IMU mounting error: :class:`MassCalibrationError`
then says what to record instead.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from arm import ArmParams
from continuum_payload.errors import PayloadInitError
from estimation.estimators import ForceEstimator, ForceSample
from estimation.force import tip_rotation_uv
from estimation.force_errors import EstimationError
from estimation.selfload import loaded_configuration_uv, specific_load_base

__all__ = ["MassCalibration", "MassCalibrationError", "calibrate_tip_mass"]

#: The least tip-rotation variation (rad, RMS over the log) that 10 g of tip mass must make
#: for the log to be usable: 0.05°, half the BNO08x's short-term noise per sample.
MIN_SIGNAL_RAD_PER_10G = math.radians(0.05)
_H_KG = 1e-3  # finite-difference step in m


class MassCalibrationError(EstimationError, PayloadInitError, ValueError):
    """The log cannot give the tip mass (too few samples, or no variation of the load): an
    input file to record again."""


@dataclass(frozen=True, slots=True)
class MassCalibration:
    """The least-squares tip mass.

    Attributes:
        tip_mass_kg: the estimate (kg; may come out slightly negative for a massless tip).
        tip_mass_sigma_kg: its 1σ from the residuals (kg): the noise's share only, not the
            model's (constant curvature vs the real rod: a few % of the mass).
        bias_rotvec_rad: the constant tip-side orientation bias ``B`` (rotation vector, rad).
        rms_residual_deg: RMS of the residual tip rotation per axis (deg); much above the
            IMU's noise means the model does not explain the log (a contact, a loose mount).
        signal_deg_per_10g: RMS variation across the log of the rotation 10 g make (deg).
        n_samples: samples used.
        iterations: Gauss–Newton iterations.
    """

    tip_mass_kg: float
    tip_mass_sigma_kg: float
    bias_rotvec_rad: NDArray[np.float64]
    rms_residual_deg: float
    signal_deg_per_10g: float
    n_samples: int
    iterations: int


def _rotvecs(params: ArmParams, m_kg: float, q: Sequence[NDArray[np.float64]],
             f: Sequence[tuple[float, float, float]],
             R_meas: NDArray[np.float64]) -> NDArray[np.float64]:
    """rotvec(R_cc(w_i(m))ᵀ·R_meas,i), shape (N, 3)."""
    p = dataclasses.replace(params, tip_mass_kg=m_kg)
    w = np.array([loaded_configuration_uv(qi, p, fi) for qi, fi in zip(q, f, strict=True)])
    R_true = tip_rotation_uv(w)
    return Rotation.from_matrix(np.swapaxes(R_true, -1, -2) @ R_meas).as_rotvec()


def calibrate_tip_mass(samples: Sequence[ForceSample], params: ArmParams, *,
                       pretension_n: float = 0.0, max_samples: int = 1000,
                       max_iterations: int = 10) -> MassCalibration:
    """Least-squares tip mass (kg) from samples of the unloaded arm (see the module
    docstring). ``params.backbone_mass_kg`` is taken as known; ``params.tip_mass_kg`` is
    ignored. Samples without held tendon displacements get the commands rebuilt from
    ``psi_ref`` with ``pretension_n``, as the estimators do. At most ``max_samples`` samples,
    evenly spread over the log, are used. Raises :class:`MassCalibrationError`."""
    if len(samples) < 10:
        raise MassCalibrationError(f"the log has {len(samples)} samples; at least 10 are "
                                   "needed (a few seconds at each tilt or pose)")
    if len(samples) > max_samples:
        idx = np.linspace(0, len(samples) - 1, max_samples).round().astype(int)
        samples = [samples[i] for i in idx]
    rebuild = ForceEstimator.create("paper", params, pretension_n=pretension_n)
    q = [rebuild.actuator_commands(s).copy() for s in samples]
    f = [specific_load_base(s.R_world_base, s.accel_world_mps2) for s in samples]
    R_meas = np.stack([s.R_base_tip for s in samples])
    n = len(samples)
    m = 0.0
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007  (reported)
        rv = _rotvecs(params, m, q, f, R_meas)
        d = (_rotvecs(params, m + _H_KG, q, f, R_meas) - rv) / _H_KG  # ∂r/∂m, (N, 3)
        # Gauss–Newton step for (m, b): r = rv − b, J = [d, −I]; b's normal equations give
        # b = mean(rv − m·d) exactly, which leaves one equation in m (the centred d)
        dc = d - d.mean(axis=0)
        info = float(np.sum(dc * dc))
        signal = math.sqrt(info / n) * 0.010
        if signal < MIN_SIGNAL_RAD_PER_10G:
            raise MassCalibrationError(
                f"the log does not vary the arm's load enough to see its tip mass (10 g change "
                f"the tip rotation by {math.degrees(signal):.3f}° RMS across it, at least "
                f"{math.degrees(MIN_SIGNAL_RAD_PER_10G):.2f}° needed): record the unloaded arm "
                "while tilting the airframe ±15–20° in pitch and roll, or while moving it "
                "through bent poses (θ 20–60°, several δ)")
        rc = rv - rv.mean(axis=0)
        dm = -float(np.sum(dc * rc)) / info
        m += dm
        if abs(dm) < 1e-7:
            break
    rv = _rotvecs(params, m, q, f, R_meas)
    b = rv.mean(axis=0)
    res = rv - b
    dof = max(3 * n - 4, 1)
    var = float(np.sum(res * res)) / dof
    return MassCalibration(
        tip_mass_kg=m, tip_mass_sigma_kg=math.sqrt(var / info), bias_rotvec_rad=b,
        rms_residual_deg=math.degrees(math.sqrt(var)),
        signal_deg_per_10g=math.degrees(signal), n_samples=n, iterations=it)
