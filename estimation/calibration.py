"""The constant frame offsets between the tip IMU, the arm and the autopilot, and their estimate.

A :class:`FrameCalibration` holds

- ``R_ned_imuworld``: the IMU's own world frame in NED (heading offset; ENU-like for the
  rotation vector, arbitrary heading for the game rotation vector and RVC);
- ``R_imu_tip``: the end disk in IMU axes (mounting of the sensor on the disk);
- ``R_body_base``: the arm base in the vehicle body (FRD) frame (default identity: base z =
  body down, base x = forward).

:func:`estimate_calibration` recovers ``R_ned_imuworld`` (and optionally ``R_imu_tip``) by least
squares from a few arm poses at rest with known ``R_base_tip`` (e.g. commanded ψ after settling),
each with the IMU reading and the autopilot attitude at that moment::

    R_ned_body_k · R_body_base · R_base_tip_k  =  R_ned_imuworld · R_imuworld_imu_k · R_imu_tip

It reports a residual (RMS angle over poses, rad). Calibrations persist as JSON written
atomically (temp file, fsync, rename) and reload with validation.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from continuum_payload.atomic_file import atomic_write_text
from continuum_payload.errors import PayloadInitError
from continuum_payload.waiting import for_duration
from estimation.force_errors import EstimationError
from estimation.frames import (
    AttitudeBuffer,
    FloatArray,
    FrameError,
    bending_rotation,
    mean_rotation,
    quat_normalize,
    quat_wxyz_to_matrix,
    rot_x,
    rot_y,
    rot_z,
    rotation_angle_rad,
    validate_rotation_matrix,
)

if TYPE_CHECKING:  # pragma: no cover - typing only
    from estimation.imu.sample import ImuSample
    from estimation.imu.sources import ImuSource

FORMAT_NAME = "continuum-payload/imu-frame-calibration"
FORMAT_VERSION = 1


class FrameCalibrationError(EstimationError, PayloadInitError, ValueError):
    """The IMU frame calibration cannot be made (too few or degenerate poses, a pose that
    moved) or a calibration file is missing or malformed; the message says what to change.
    Fitting the same poses again fails the same way, hence an init error."""


def _ypr_deg_to_matrix(ypr_deg: Sequence[float]) -> FloatArray:
    # intrinsic Z-Y'-X'' (scipy's "ZYX"); numpy here, as the service's config path reaches
    # this: scipy (40 MB resident) is for the calibration procedure only, imported there
    yaw, pitch, roll = (math.radians(float(a)) for a in ypr_deg)
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


@dataclass(frozen=True, eq=False)
class FrameCalibration:
    """Constant rotations used by :func:`estimation.frames.tip_orientation_in_base`."""

    R_ned_imuworld: FloatArray = field(default_factory=lambda: np.eye(3))
    R_imu_tip: FloatArray = field(default_factory=lambda: np.eye(3))
    R_body_base: FloatArray = field(default_factory=lambda: np.eye(3))
    residual_rad: float | None = None
    n_poses: int = 0
    note: str = ""

    def __post_init__(self) -> None:
        for name in ("R_ned_imuworld", "R_imu_tip", "R_body_base"):
            try:
                m = validate_rotation_matrix(getattr(self, name), name, tol=1e-5)
            except FrameError as exc:
                raise FrameCalibrationError(str(exc)) from None
            object.__setattr__(self, name, m)

    @classmethod
    def from_ypr_deg(
        cls,
        *,
        imuworld_in_ned_ypr_deg: Sequence[float] = (0.0, 0.0, 0.0),
        imu_in_tip_ypr_deg: Sequence[float] = (0.0, 0.0, 0.0),
        base_in_body_ypr_deg: Sequence[float] = (0.0, 0.0, 0.0),
        note: str = "from config",
    ) -> FrameCalibration:
        """From Z-Y'-X'' yaw/pitch/roll degrees: ``R_ned_imuworld``, ``R_tip_imu`` (the IMU's
        orientation on the disk; stored transposed as ``R_imu_tip``), ``R_body_base``."""
        return cls(
            R_ned_imuworld=_ypr_deg_to_matrix(imuworld_in_ned_ypr_deg),
            R_imu_tip=_ypr_deg_to_matrix(imu_in_tip_ypr_deg).T,
            R_body_base=_ypr_deg_to_matrix(base_in_body_ypr_deg),
            note=note,
        )

    @classmethod
    def from_imu_config(cls, cfg: Any) -> FrameCalibration:
        """From an :class:`estimation.imu.sources.ImuConfig`: its ``calibration_file`` if set
        (must exist), else its ``*_ypr_deg`` mounting keys."""
        if getattr(cfg, "calibration_file", ""):
            return load_calibration(cfg.calibration_file)
        return cls.from_ypr_deg(
            imuworld_in_ned_ypr_deg=cfg.imuworld_in_ned_ypr_deg,
            imu_in_tip_ypr_deg=cfg.imu_in_tip_ypr_deg,
            base_in_body_ypr_deg=cfg.base_in_body_ypr_deg,
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "R_ned_imuworld": self.R_ned_imuworld.tolist(),
            "R_imu_tip": self.R_imu_tip.tolist(),
            "R_body_base": self.R_body_base.tolist(),
            "residual_rad": self.residual_rad,
            "residual_deg": None if self.residual_rad is None else math.degrees(self.residual_rad),
            "n_poses": self.n_poses,
            "note": self.note,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], origin: str = "calibration") -> FrameCalibration:
        if d.get("format") != FORMAT_NAME:
            raise FrameCalibrationError(
                f"{origin}: not an IMU frame calibration (format must be {FORMAT_NAME!r})"
            )
        if d.get("version") != FORMAT_VERSION:
            raise FrameCalibrationError(
                f"{origin}: unsupported version {d.get('version')!r}; expected {FORMAT_VERSION}"
            )
        mats = {}
        for key in ("R_ned_imuworld", "R_imu_tip", "R_body_base"):
            if key not in d:
                raise FrameCalibrationError(f"{origin}: missing key {key!r}")
            try:
                mats[key] = np.asarray(d[key], dtype=float)
            except (TypeError, ValueError):
                raise FrameCalibrationError(
                    f"{origin}: {key} must be a 3x3 list of numbers") from None
        res = d.get("residual_rad")
        return cls(
            **mats,
            residual_rad=None if res is None else float(res),
            n_poses=int(d.get("n_poses", 0)),
            note=str(d.get("note", "")),
        )


def save_calibration(cal: FrameCalibration, path: str | os.PathLike[str]) -> None:
    """Write JSON atomically: temp file in the same directory, fsync, rename, fsync the dir."""
    atomic_write_text(path, json.dumps(cal.to_dict(), indent=2) + "\n")


def load_calibration(path: str | os.PathLike[str]) -> FrameCalibration:
    """Read a calibration JSON; :class:`FrameCalibrationError` if missing or malformed."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FrameCalibrationError(
            f"calibration file not found: {p} (run the IMU calibration first)"
        ) from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FrameCalibrationError(f"{p}: not valid JSON ({exc})") from None
    if not isinstance(d, dict):
        raise FrameCalibrationError(f"{p}: top level must be a JSON object")
    return FrameCalibration.from_dict(d, origin=str(p))


# --------------------------------------------------------------------------------------------
# Estimation


@dataclass(frozen=True, eq=False)
class CalibrationPose:
    """One arm pose at rest: the known ``R_base_tip``, the (averaged) IMU quaternion
    ``q_imuworld_imu`` (w, x, y, z) and the autopilot attitude ``q_ned_body`` (w, x, y, z)."""

    R_base_tip: FloatArray
    q_imuworld_imu_wxyz: FloatArray
    q_ned_body_wxyz: FloatArray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))

    @classmethod
    def from_psi(
        cls,
        theta_rad: float,
        delta_rad: float,
        q_imuworld_imu_wxyz: ArrayLike,
        q_ned_body_wxyz: ArrayLike = (1.0, 0.0, 0.0, 0.0),
    ) -> CalibrationPose:
        """A pose given by the arm configuration ψ = (θ, δ) (constant-curvature tip rotation)."""
        return cls(
            bending_rotation(theta_rad, delta_rad),
            quat_normalize(q_imuworld_imu_wxyz),
            quat_normalize(q_ned_body_wxyz),
        )


def average_quaternions_wxyz(quats_wxyz: ArrayLike) -> FloatArray:
    """Mean of a set of nearby quaternions (w, x, y, z) (Markley's eigenvector method);
    use it to average the IMU readings over the rest period of one pose."""
    q = quat_normalize(np.atleast_2d(np.asarray(quats_wxyz, dtype=float)))
    w, v = np.linalg.eigh(q.T @ q)
    mean = v[:, int(np.argmax(w))]
    return -mean if mean[0] < 0 else mean


def _rms_angle_from(mean_wxyz: FloatArray, quats_wxyz: FloatArray) -> float:
    """RMS geodesic angle (rad) of the quaternions from their mean."""
    dots = np.abs(quat_normalize(quats_wxyz) @ mean_wxyz)
    angles = 2.0 * np.arccos(np.clip(dots, -1.0, 1.0))
    return float(np.sqrt(np.mean(angles**2)))


def pose_from_rest_samples(
    samples: Sequence[ImuSample],
    attitude: AttitudeBuffer | ArrayLike,
    theta_rad: float,
    delta_rad: float,
    *,
    max_spread_rad: float = math.radians(1.0),
    min_samples: int = 5,
) -> CalibrationPose:
    """One :class:`CalibrationPose` from IMU samples taken while the arm rested at (θ, δ).

    IMU quaternions are averaged; ``attitude`` (an :class:`AttitudeBuffer`, queried at each
    sample's time, or a fixed ``q_ned_body`` wxyz) likewise. Raises :class:`FrameCalibrationError`
    with too few samples, a missing attitude, or when the readings' RMS angle from their mean
    exceeds ``max_spread_rad`` (the arm or the vehicle was moving).
    """
    if len(samples) < min_samples:
        raise FrameCalibrationError(
            f"pose θ={math.degrees(theta_rad):.1f}° δ={math.degrees(delta_rad):.1f}°: "
            f"{len(samples)} IMU samples, need ≥ {min_samples} (average longer; is the IMU on?)"
        )
    q_imu_all = np.array([s.q_imuworld_imu_wxyz for s in samples], dtype=float)
    q_imu = average_quaternions_wxyz(q_imu_all)
    spread = _rms_angle_from(q_imu, q_imu_all)
    if spread > max_spread_rad:
        raise FrameCalibrationError(
            f"pose θ={math.degrees(theta_rad):.1f}°: IMU readings RMS spread "
            f"{math.degrees(spread):.2f}° > {math.degrees(max_spread_rad):.2f}°; "
            "the arm or vehicle moved (settle longer)"
        )
    if isinstance(attitude, AttitudeBuffer):
        qs = []
        for s in samples:
            res = attitude.query(s.t_host_s - (s.latency_s or 0.0))
            if not res.valid or res.q_ned_body_wxyz is None:
                raise FrameCalibrationError(f"pose θ={math.degrees(theta_rad):.1f}°: {res.reason}")
            qs.append(res.q_ned_body_wxyz)
        q_att_all = np.array(qs)
        q_att = average_quaternions_wxyz(q_att_all)
        if _rms_angle_from(q_att, q_att_all) > max_spread_rad:
            raise FrameCalibrationError(
                f"pose θ={math.degrees(theta_rad):.1f}°: vehicle attitude changed during the pose"
            )
    else:
        q_att = quat_normalize(attitude)
    return CalibrationPose.from_psi(theta_rad, delta_rad, q_imu, q_att)


def collect_calibration_poses(
    source: ImuSource,
    attitude: AttitudeBuffer | ArrayLike,
    move_arm: Callable[[float, float], None],
    poses_psi_rad: Sequence[tuple[float, float]],
    *,
    settle_s: float = 1.5,
    average_s: float = 1.0,
    max_spread_rad: float = math.radians(1.0),
) -> list[CalibrationPose]:
    """The calibration routine's data collection: for each (θ, δ), ``move_arm(θ, δ)`` (which
    returns when the move is commanded or done), discard samples for ``settle_s``, then
    average ``average_s`` of samples into a pose."""
    poses = []
    for theta, delta in poses_psi_rad:
        move_arm(theta, delta)
        for left in for_duration(settle_s):
            source.read(timeout_s=min(0.05, left))
        collected: list[ImuSample] = []
        for left in for_duration(average_s):
            collected.extend(source.read(timeout_s=min(0.05, left)))
        poses.append(
            pose_from_rest_samples(collected, attitude, theta, delta, max_spread_rad=max_spread_rad)
        )
    return poses


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    calibration: FrameCalibration
    residuals_rad: FloatArray  # per pose, geodesic angle between predicted and measured
    residual_rms_rad: float


def _rotvec(R: ArrayLike) -> FloatArray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(R)).as_rotvec()


def estimate_calibration(
    poses: Sequence[CalibrationPose],
    *,
    estimate_imu_tip: bool = False,
    R_imu_tip: ArrayLike | None = None,
    R_body_base: ArrayLike | None = None,
    note: str = "",
) -> CalibrationResult:
    """Least-squares ``R_ned_imuworld`` (and ``R_imu_tip`` if ``estimate_imu_tip``).

    With ``R_imu_tip`` known, the answer is the chordal mean over poses of
    ``C_k R_imu_tipᵀ M_kᵀ`` (``C_k = R_ned_body_k R_body_base R_base_tip_k``,
    ``M_k = R_imuworld_imu_k``), which needs one pose (more average the noise). Estimating both
    uses the relative rotations between poses, ``C_i C_jᵀ = A (M_i M_jᵀ) Aᵀ``, whose axes give
    ``A = R_ned_imuworld`` by vector alignment (needs ≥ 3 poses spanning ≥ 2 rotation axes),
    then ``R_imu_tip`` by a mean, then a joint nonlinear least-squares refinement.
    """
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    if len(poses) == 0:
        raise FrameCalibrationError("calibration needs at least one pose")
    B0 = validate_rotation_matrix(np.eye(3) if R_imu_tip is None else R_imu_tip, "R_imu_tip", 1e-5)
    Rbb = validate_rotation_matrix(
        np.eye(3) if R_body_base is None else R_body_base, "R_body_base", 1e-5
    )
    C = np.stack(
        [
            quat_wxyz_to_matrix(p.q_ned_body_wxyz) @ Rbb @ np.asarray(p.R_base_tip, float)
            for p in poses
        ]
    )
    M = np.stack([quat_wxyz_to_matrix(p.q_imuworld_imu_wxyz) for p in poses])

    if not estimate_imu_tip:
        A = mean_rotation(C @ B0.T @ np.swapaxes(M, -1, -2))
        B = B0
    else:
        if len(poses) < 3:
            raise FrameCalibrationError(
                "estimating R_imu_tip as well needs at least 3 poses with different θ/δ"
            )
        a_vecs, b_vecs = [], []
        for i in range(len(poses)):
            for j in range(i + 1, len(poses)):
                a_vecs.append(_rotvec(C[i] @ C[j].T))
                b_vecs.append(_rotvec(M[i] @ M[j].T))
        a_arr, b_arr = np.array(a_vecs), np.array(b_vecs)
        sv = np.linalg.svd(b_arr, compute_uv=False)
        if sv.size < 2 or sv[1] < 0.05 * max(sv[0], 1e-12) or sv[0] < 1e-3:
            raise FrameCalibrationError(
                "poses rotate about fewer than 2 distinct axes; add poses with different "
                "bending planes δ (or vehicle attitudes) to estimate R_imu_tip"
            )
        rot, _rssd = Rotation.align_vectors(a_arr, b_arr)
        A = rot.as_matrix()
        B = mean_rotation(np.swapaxes(A @ M, -1, -2) @ C)

        def resid(x: FloatArray) -> FloatArray:
            Ax = Rotation.from_rotvec(x[:3]).as_matrix()
            Bx = Rotation.from_rotvec(x[3:]).as_matrix()
            err = np.swapaxes(Ax @ M @ Bx, -1, -2) @ C
            return Rotation.from_matrix(err).as_rotvec().ravel()

        x0 = np.concatenate([_rotvec(A), _rotvec(B)])
        sol = least_squares(resid, x0, method="lm" if 3 * len(poses) >= 6 else "trf")
        A = Rotation.from_rotvec(sol.x[:3]).as_matrix()
        B = Rotation.from_rotvec(sol.x[3:]).as_matrix()

    predicted = A @ M @ B
    residuals = np.array([rotation_angle_rad(predicted[k].T @ C[k]) for k in range(len(poses))])
    rms = float(np.sqrt(np.mean(residuals**2)))
    cal = FrameCalibration(
        R_ned_imuworld=A,
        R_imu_tip=B,
        R_body_base=Rbb,
        residual_rad=rms,
        n_poses=len(poses),
        note=note
        or (
            "R_ned_imuworld and R_imu_tip estimated"
            if estimate_imu_tip
            else "R_ned_imuworld estimated"
        ),
    )
    return CalibrationResult(cal, residuals, rms)


def heading_offset_deg(cal: FrameCalibration) -> float:
    """Yaw (deg) of ``R_ned_imuworld`` (Z-Y'-X''): the IMU-world heading offset vs north."""
    from scipy.spatial.transform import Rotation

    yaw, _p, _r = Rotation.from_matrix(cal.R_ned_imuworld).as_euler("ZYX")
    return math.degrees(yaw)


__all__ = [
    "CalibrationPose",
    "CalibrationResult",
    "FrameCalibration",
    "FrameCalibrationError",
    "average_quaternions_wxyz",
    "collect_calibration_poses",
    "estimate_calibration",
    "heading_offset_deg",
    "load_calibration",
    "pose_from_rest_samples",
    "save_calibration",
]
