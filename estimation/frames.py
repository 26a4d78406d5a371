"""Rotations, quaternion conventions, and the tip orientation in the arm base frame.

Conventions (every function names its order; nothing here guesses):

- Quaternions are **scalar-first (w, x, y, z)** unless the name says otherwise. They are unit
  quaternions representing the rotation ``R_a_b`` that maps vectors in frame ``b`` to frame
  ``a`` (so ``q_ned_body`` is the body attitude in NED, as MAVLink ATTITUDE_QUATERNION gives it).
- Conversions at the edges: MAVLink ATTITUDE_QUATERNION is (w, x, y, z) already; the BNO08x
  SH-2 reports (i, j, k, real) -> :func:`quat_ijkr_to_wxyz`; scipy's ``Rotation`` is
  scalar-last (x, y, z, w) -> :func:`quat_xyzw_to_wxyz` / :func:`quat_wxyz_to_xyzw`.
- Euler angles: the BNO08x UART-RVC yaw, pitch, roll are applied Z-Y'-X'' (intrinsic), i.e.
  ``R = RotZ(yaw) · RotY(pitch) · RotX(roll)`` (:func:`ypr_zyx_to_quat_wxyz`).
- Frames: ``ned`` the autopilot's world (North-East-Down), ``body`` the vehicle (FRD),
  ``base`` the arm base (z along the straight backbone, from base to tip, x towards tendon 0),
  ``tip`` the end disk (coincides with ``base`` when the arm is straight), ``imu`` the BNO08x
  sensor axes, ``imuworld`` the sensor's own world frame (ENU-like for the rotation vector,
  arbitrary heading for the game rotation vector and RVC).

The composition the app uses per sample is::

    R_base_tip = R_ned_base.T @ R_ned_imuworld @ R_imuworld_imu @ R_imu_tip,
    R_ned_base = R_ned_body @ R_body_base

with ``R_ned_body`` from an :class:`AttitudeBuffer` time-aligned to the IMU sample, and the
constant ``R_ned_imuworld``, ``R_imu_tip``, ``R_body_base`` from a :class:`MountRotations`
(an :class:`estimation.calibration.FrameCalibration` is one; this module does not import it:
the calibration is built on these frames).
"""

from __future__ import annotations

import bisect
import math
import threading
from collections.abc import Sequence
from typing import TYPE_CHECKING, NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from continuum_payload.errors import PayloadOperationError
from estimation.force_errors import EstimationError, EstimatorParameterError

if TYPE_CHECKING:  # pragma: no cover - typing only
    from estimation.imu.sample import ImuSample

FloatArray = NDArray[np.float64]

#: Default fixed rotation FRD body -> arm base for an arm hanging under the drone: the base z
#: axis is the body's down axis, base x (tendon 0) points forward, base y right. With FRD this
#: is the identity; a different mounting is a constant rotation in the calibration.
R_BODY_BASE_DEFAULT: FloatArray = np.eye(3)
_IDENTITY3: FloatArray = np.eye(3)

#: ENU -> NED as a proper rotation (x<->y swap, z flipped): ``v_ned = R_NED_ENU @ v_enu``.
R_NED_ENU: FloatArray = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


class MountRotations(Protocol):
    """The constant rotations of the frame chain (:class:`estimation.calibration.FrameCalibration`
    has them, estimated or from the config's mount angles)."""

    @property
    def R_ned_imuworld(self) -> FloatArray: ...

    @property
    def R_imu_tip(self) -> FloatArray: ...

    @property
    def R_body_base(self) -> FloatArray: ...


class FrameError(EstimationError, PayloadOperationError, ValueError):
    """A rotation or quaternion input is not usable (wrong shape, zero norm, not a rotation)."""


# --------------------------------------------------------------------------------------------
# Elementary rotations


def rot_x(angle_rad: float) -> FloatArray:
    """Rotation matrix about x by ``angle_rad`` (right-handed), shape (3, 3)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> FloatArray:
    """Rotation matrix about y by ``angle_rad`` (right-handed), shape (3, 3)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle_rad: float) -> FloatArray:
    """Rotation matrix about z by ``angle_rad`` (right-handed), shape (3, 3)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def bending_rotation(theta_rad: float, delta_rad: float) -> FloatArray:
    """Constant-curvature tip rotation ``R_base_tip = RotZ(δ)·RotY(θ)·RotZ(−δ)``, shape (3, 3).

    The same formula as ``arm.kinematics.tip_rotation`` (kept here so calibration poses can be
    given as ``psi`` without importing the model); ``r33 = cos θ``, ``r13 = cos δ sin θ``.
    """
    return rot_z(delta_rad) @ rot_y(theta_rad) @ rot_z(-delta_rad)


# --------------------------------------------------------------------------------------------
# Quaternion order conversions and algebra (scalar-first unless named)


def _as_quat(q: ArrayLike, name: str = "quaternion") -> FloatArray:
    arr = np.asarray(q, dtype=float)
    if arr.shape[-1:] != (4,):
        raise FrameError(f"{name} must have 4 components, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise FrameError(f"{name} has non-finite components: {arr}")
    return arr


def _one_quaternion(q: object) -> bool:
    """``q`` is a single quaternion (4 numbers), not a batch: the per-sample float paths."""
    if isinstance(q, np.ndarray):
        return q.shape == (4,)
    return (isinstance(q, tuple | list) and len(q) == 4
            and not isinstance(q[0], Sequence | np.ndarray))


def quat_normalize(q_wxyz: ArrayLike) -> FloatArray:
    """Unit quaternion (w, x, y, z); raises :class:`FrameError` on a (near) zero quaternion."""
    if _one_quaternion(q_wxyz):  # one quaternion (the attitude, 50 times a second): floats
        c = [float(v) for v in q_wxyz]  # type: ignore[union-attr]
        if not all(math.isfinite(v) for v in c):
            raise FrameError(f"quaternion has non-finite components: {np.array(c)}")
        n1 = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2] + c[3] * c[3])
        if n1 < 1e-9:
            raise FrameError("quaternion has zero norm; cannot be a rotation")
        return np.array([c[0] / n1, c[1] / n1, c[2] / n1, c[3] / n1])
    q = _as_quat(q_wxyz)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-9):
        raise FrameError("quaternion has zero norm; cannot be a rotation")
    return q / n


def quat_xyzw_to_wxyz(q_xyzw: ArrayLike) -> FloatArray:
    """scipy order (x, y, z, w) -> scalar-first (w, x, y, z)."""
    q = _as_quat(q_xyzw)
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


def quat_wxyz_to_xyzw(q_wxyz: ArrayLike) -> FloatArray:
    """Scalar-first (w, x, y, z) -> scipy order (x, y, z, w)."""
    q = _as_quat(q_wxyz)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def quat_ijkr_to_wxyz(q_ijkr: ArrayLike) -> FloatArray:
    """BNO08x SH-2 order (i, j, k, real) -> scalar-first (w, x, y, z). Same as xyzw."""
    return quat_xyzw_to_wxyz(q_ijkr)


def quat_multiply_wxyz(a_wxyz: ArrayLike, b_wxyz: ArrayLike) -> FloatArray:
    """Hamilton product ``a ⊗ b`` (w, x, y, z): the rotation ``R(a) @ R(b)``."""
    a, b = _as_quat(a_wxyz), _as_quat(b_wxyz)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_wxyz_to_matrix(q_wxyz: ArrayLike) -> FloatArray:
    """Rotation matrix (..., 3, 3) of a (normalised here) quaternion (w, x, y, z)."""
    if _one_quaternion(q_wxyz):
        return _quat_to_matrix_one(q_wxyz)
    q = quat_normalize(q_wxyz)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def _quat_to_matrix_one(q_wxyz: ArrayLike) -> FloatArray:
    """The per-sample path of :func:`quat_wxyz_to_matrix`: plain floats, one array."""
    try:
        w, x, y, z = (float(v) for v in q_wxyz)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise FrameError(f"quaternion must hold 4 numbers, got {q_wxyz!r}") from None
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n):
        raise FrameError(f"quaternion has non-finite components: {q_wxyz!r}")
    if n < 1e-9:
        raise FrameError("quaternion has zero norm; cannot be a rotation")
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat_wxyz(R: ArrayLike) -> FloatArray:
    """Quaternion (w, x, y, z), w ≥ 0, of a rotation matrix (3, 3) (Shepperd's method)."""
    m = np.asarray(R, dtype=float)
    if m.shape != (3, 3):
        raise FrameError(f"rotation matrix must be 3x3, got shape {m.shape}")
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m.tolist()  # floats: ~4x faster
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[0] < 0.0:
        norm = -norm
    return np.array([q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm])


def ypr_zyx_to_quat_wxyz(yaw_rad: float, pitch_rad: float, roll_rad: float) -> FloatArray:
    """Quaternion (w, x, y, z) of ``RotZ(yaw)·RotY(pitch)·RotX(roll)`` (Z-Y'-X'' intrinsic)."""
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    return np.array(
        [
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ]
    )


def quat_wxyz_to_ypr_zyx(q_wxyz: ArrayLike) -> tuple[float, float, float]:
    """(yaw, pitch, roll) rad, ``R = RotZ(yaw)·RotY(pitch)·RotX(roll)``, pitch in [-π/2, π/2]."""
    w, x, y, z = (float(v) for v in quat_normalize(q_wxyz))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    return yaw, pitch, roll


def _slerp_unit(q0: tuple[float, ...], q1: tuple[float, ...], u: float) -> FloatArray:
    """:func:`slerp_wxyz` of two unit quaternions given as floats (the attitude buffer's per
    sample path: no normalisation, no numpy until the result)."""
    a0, a1, a2, a3 = q0
    b0, b1, b2, b3 = q1
    dot = a0 * b0 + a1 * b1 + a2 * b2 + a3 * b3
    if dot < 0.0:
        b0, b1, b2, b3, dot = -b0, -b1, -b2, -b3, -dot
    if dot > 0.9995:
        c0, c1, c2, c3 = a0 + u * (b0 - a0), a1 + u * (b1 - a1), a2 + u * (b2 - a2), \
            a3 + u * (b3 - a3)
        n = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2 + c3 * c3)
        return np.array([c0 / n, c1 / n, c2 / n, c3 / n])
    omega = math.acos(min(1.0, dot))
    so = math.sin(omega)
    k0, k1 = math.sin((1.0 - u) * omega) / so, math.sin(u * omega) / so
    return np.array([k0 * a0 + k1 * b0, k0 * a1 + k1 * b1, k0 * a2 + k1 * b2, k0 * a3 + k1 * b3])


def slerp_wxyz(q0_wxyz: ArrayLike, q1_wxyz: ArrayLike, u: float) -> FloatArray:
    """Spherical interpolation from q0 (u = 0) to q1 (u = 1) along the shorter arc, (w, x, y, z)."""
    q0, q1 = quat_normalize(q0_wxyz), quat_normalize(q1_wxyz)
    return _slerp_unit(tuple(q0.tolist()), tuple(q1.tolist()), u)


def rotation_angle_rad(R: ArrayLike) -> float:
    """Angle (rad, in [0, π]) of a rotation matrix: the geodesic distance from the identity."""
    m = np.asarray(R, dtype=float)
    c = 0.5 * (float(np.trace(m)) - 1.0)
    # acos loses precision near 0; use atan2 with the skew part for accuracy everywhere.
    s = 0.5 * float(np.linalg.norm([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]))
    return math.atan2(s, c)


def validate_rotation_matrix(R: ArrayLike, name: str = "rotation", tol: float = 1e-6) -> FloatArray:
    """Return ``R`` as a float (3, 3) array, raising :class:`FrameError` if it is not in SO(3)."""
    m = np.asarray(R, dtype=float)
    if m.shape != (3, 3):
        raise FrameError(f"{name} must be a 3x3 matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise FrameError(f"{name} has non-finite entries")
    if np.max(np.abs(m.T @ m - np.eye(3))) > tol or abs(np.linalg.det(m) - 1.0) > tol:
        raise FrameError(f"{name} is not a proper rotation (R^T R != I or det != +1)")
    return m


def project_to_so3(M: ArrayLike) -> FloatArray:
    """Nearest rotation (Frobenius norm) to a 3x3 matrix, via SVD with det(+1) fix."""
    u, _s, vt = np.linalg.svd(np.asarray(M, dtype=float))
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


# --------------------------------------------------------------------------------------------
# Attitude buffer (autopilot ATTITUDE_QUATERNION, time-aligned to IMU samples)


class AttitudeQuery(NamedTuple):
    """Result of :meth:`AttitudeBuffer.query`: ``q_ned_body_wxyz`` is None when not valid."""

    q_ned_body_wxyz: FloatArray | None
    valid: bool
    reason: str


class AttitudeBuffer:
    """Recent autopilot attitudes ``q_ned_body`` (w, x, y, z) keyed by host monotonic time.

    ``push(t_s, q_wxyz)`` stores one ATTITUDE_QUATERNION (timestamped on the host's monotonic
    clock at arrival, or an autopilot time mapped onto it). ``query(t_s)`` returns the attitude
    at ``t_s`` by slerp between the two bracketing entries, or flags it invalid when:

    - the buffer is empty (``"no attitude received"``);
    - ``t_s`` is older than the oldest entry, or newer than the newest, by more than
      ``max_extrapolation_s`` (``"attitude stale: ..."``; within the bound the end value is held);
    - the two bracketing entries are more than ``max_gap_s`` apart (``"attitude gap: ..."``).

    Entries older than ``history_s`` behind the newest are dropped. Thread-safe (a MAVLink
    reader thread pushes, the estimator thread queries).
    """

    def __init__(
        self,
        *,
        max_extrapolation_s: float = 0.05,
        max_gap_s: float = 0.25,
        history_s: float = 2.0,
    ) -> None:
        for name, value in (
            ("max_extrapolation_s", max_extrapolation_s),
            ("max_gap_s", max_gap_s),
            ("history_s", history_s),
        ):
            if not (math.isfinite(value) and value > 0.0):
                raise EstimatorParameterError(
                    f"AttitudeBuffer {name} must be a positive number, got {value}")
        self.max_extrapolation_s = float(max_extrapolation_s)
        self.max_gap_s = float(max_gap_s)
        self.history_s = float(history_s)
        self._times: list[float] = []
        self._quats: list[tuple[float, float, float, float]] = []  # unit, as floats
        self._lock = threading.Lock()
        self.rejected_pushes = 0

    def __len__(self) -> int:
        return len(self._times)

    def push(self, t_s: float, q_ned_body_wxyz: ArrayLike) -> bool:
        """Store an attitude; returns False (and counts it) if the quaternion is unusable."""
        try:
            q = quat_normalize(q_ned_body_wxyz)
        except FrameError:
            self.rejected_pushes += 1
            return False
        if q.shape != (4,) or not math.isfinite(t_s):
            self.rejected_pushes += 1
            return False
        w, x, y, z = q.tolist()
        with self._lock:
            i = bisect.bisect_right(self._times, t_s)
            self._times.insert(i, float(t_s))
            self._quats.insert(i, (w, x, y, z))
            cutoff = self._times[-1] - self.history_s
            k = bisect.bisect_left(self._times, cutoff)
            if k > 0:
                del self._times[:k]
                del self._quats[:k]
        return True

    def query(self, t_s: float) -> AttitudeQuery:
        """Attitude ``q_ned_body`` (w, x, y, z) at host time ``t_s``, with validity and reason."""
        # the bracketing entries are picked under the lock (no copy of the history: this runs
        # for every IMU and accelerometer sample), the interpolation outside it
        with self._lock:
            times = self._times
            if not times:
                return AttitudeQuery(None, False, "no attitude received")
            first, last = times[0], times[-1]
            if t_s < first:
                held: tuple[float, ...] | None = self._quats[0]
            elif t_s >= last:
                held = self._quats[-1]
            else:
                held = None
                i = bisect.bisect_right(times, t_s)
                t0, t1 = times[i - 1], times[i]
                q0, q1 = self._quats[i - 1], self._quats[i]
        if t_s < first:
            lag = first - t_s
            if lag > self.max_extrapolation_s:
                return AttitudeQuery(
                    None, False, f"attitude stale: sample {lag:.3f} s before buffered range"
                )
            return AttitudeQuery(np.array(held), True, "ok (held oldest)")
        if held is not None:
            lag = t_s - last
            if lag > self.max_extrapolation_s:
                return AttitudeQuery(
                    None, False, f"attitude stale: newest is {lag:.3f} s older than the sample"
                )
            return AttitudeQuery(np.array(held), True, "ok (held newest)")
        gap = t1 - t0
        if gap > self.max_gap_s:
            return AttitudeQuery(None, False, f"attitude gap: {gap:.3f} s around the sample")
        u = 0.0 if gap <= 0.0 else (t_s - t0) / gap
        return AttitudeQuery(_slerp_unit(q0, q1, u), True, "ok")


# --------------------------------------------------------------------------------------------
# The per-sample composition


class TipOrientation(NamedTuple):
    """``R_base_tip`` (3, 3) and whether it may be used; ``reason`` says why not (or "ok")."""

    R_base_tip: FloatArray
    valid: bool
    reason: str


def compose_R_base_tip(
    R_ned_body: ArrayLike,
    R_imuworld_imu: ArrayLike,
    *,
    R_ned_imuworld: ArrayLike = _IDENTITY3,
    R_imu_tip: ArrayLike = _IDENTITY3,
    R_body_base: ArrayLike = R_BODY_BASE_DEFAULT,
) -> FloatArray:
    """``R_base_tip = (R_ned_body·R_body_base)ᵀ · R_ned_imuworld · R_imuworld_imu · R_imu_tip``.

    Broadcasts over leading axes of ``R_ned_body`` and ``R_imuworld_imu`` (..., 3, 3).
    """
    R_ned_base = np.asarray(R_ned_body, float) @ np.asarray(R_body_base, float)
    R_ned_tip = (
        np.asarray(R_ned_imuworld, float)
        @ np.asarray(R_imuworld_imu, float)
        @ np.asarray(R_imu_tip, float)
    )
    return np.swapaxes(R_ned_base, -1, -2) @ R_ned_tip


class TipAndBase(NamedTuple):
    """``R_ned_tip`` and ``R_ned_base`` (3, 3) for estimators that want the world frame too
    (gravity priors), with the same validity as :func:`tip_orientation_in_base`."""

    R_ned_tip: FloatArray
    R_ned_base: FloatArray
    valid: bool
    reason: str


_EYE3_RO = np.eye(3)
_EYE3_RO.flags.writeable = False


def tip_and_base_in_ned(
    sample: ImuSample,
    attitude: AttitudeBuffer | ArrayLike,
    calibration: MountRotations,
    *,
    min_accuracy_status: int = 1,
) -> TipAndBase:
    """Tip and arm-base orientations in NED for one IMU sample (see
    :func:`tip_orientation_in_base`, which is ``R_ned_baseᵀ · R_ned_tip`` of this).

    ``R_ned_tip = R_ned_imuworld · R_imuworld_imu · R_imu_tip``,
    ``R_ned_base = R_ned_body(t) · R_body_base``.
    """
    eye = _EYE3_RO  # only in invalid results (read-only: callers must not write into them)
    try:
        R_imuworld_imu = quat_wxyz_to_matrix(sample.q_imuworld_imu_wxyz)
    except FrameError as exc:
        return TipAndBase(eye, eye, False, f"imu sample unusable: {exc}")
    R_ned_tip = calibration.R_ned_imuworld @ R_imuworld_imu @ calibration.R_imu_tip
    if isinstance(attitude, AttitudeBuffer):
        # The sensor took the sample latency_s (SH-2 timestamp delta) before the bytes arrived.
        aq = attitude.query(sample.t_host_s - (sample.latency_s or 0.0))
        q_body = aq.q_ned_body_wxyz
        valid, reason = aq.valid, aq.reason
    else:
        try:
            q_body = quat_normalize(attitude)
        except FrameError as exc:
            return TipAndBase(R_ned_tip, eye, False, f"attitude unusable: {exc}")
        valid, reason = True, "ok (fixed attitude)"
    if q_body is None:
        return TipAndBase(R_ned_tip, calibration.R_body_base.copy(), False, reason)
    R_ned_base = quat_wxyz_to_matrix(q_body) @ calibration.R_body_base
    status = sample.accuracy_status
    if status is not None and status < min_accuracy_status:
        return TipAndBase(
            R_ned_tip,
            R_ned_base,
            False,
            f"imu accuracy status {status} below {min_accuracy_status}",
        )
    return TipAndBase(R_ned_tip, R_ned_base, valid, reason)


def tip_orientation_in_base(
    sample: ImuSample,
    attitude: AttitudeBuffer | ArrayLike,
    calibration: MountRotations,
    *,
    min_accuracy_status: int = 1,
) -> TipOrientation:
    """The one call per IMU sample: tip orientation in the arm base frame.

    ``attitude`` is an :class:`AttitudeBuffer` (queried at ``sample.t_host_s`` minus the
    sample's ``latency_s`` when the sensor reports one) or a fixed ``q_ned_body``
    (w, x, y, z) for a base that does not move (bench use). ``calibration`` supplies
    ``R_ned_imuworld``, ``R_imu_tip`` and ``R_body_base``.

    Returns ``(R_base_tip, valid, reason)``. When not valid, ``R_base_tip`` is the best-effort
    value (attitude taken as level if unknown) and must not be used for control or force
    estimates. Invalid when the attitude is missing/stale/gappy, the IMU quaternion is
    unusable, or the sample's SH-2 accuracy status is below ``min_accuracy_status``
    (0 unreliable … 3 high; RVC samples have no status).
    """
    tb = tip_and_base_in_ned(sample, attitude, calibration, min_accuracy_status=min_accuracy_status)
    return TipOrientation(tb.R_ned_base.T @ tb.R_ned_tip, tb.valid, tb.reason)


def imu_orientation_for_pose(
    R_ned_body: ArrayLike,
    R_base_tip: ArrayLike,
    calibration: MountRotations,
) -> FloatArray:
    """What the tip IMU reads, ``q_imuworld_imu`` (w, x, y, z, w ≥ 0), for a body attitude and an
    arm pose: the inverse of :func:`tip_orientation_in_base` (for plants and emulators).

    ``R_imuworld_imu = R_ned_imuworldᵀ · R_ned_body · R_body_base · R_base_tip · R_imu_tipᵀ``.
    """
    R = (
        calibration.R_ned_imuworld.T
        @ np.asarray(R_ned_body, float)
        @ calibration.R_body_base
        @ np.asarray(R_base_tip, float)
        @ calibration.R_imu_tip.T
    )
    return matrix_to_quat_wxyz(R)


def mean_rotation(rotations: Sequence[ArrayLike] | FloatArray) -> FloatArray:
    """Chordal L2 mean on SO(3): the rotation nearest (Frobenius) to the arithmetic mean."""
    Rs = np.asarray(rotations, dtype=float)
    if Rs.ndim != 3 or Rs.shape[1:] != (3, 3) or Rs.shape[0] == 0:
        raise FrameError(f"need a non-empty stack of 3x3 rotations, got shape {Rs.shape}")
    return project_to_so3(Rs.mean(axis=0))
