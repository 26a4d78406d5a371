"""Frames: quaternion orders, Euler convention, attitude buffer, moving-base composition."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from estimation.calibration import FrameCalibration
from estimation.frames import (
    R_NED_ENU,
    AttitudeBuffer,
    FrameError,
    bending_rotation,
    compose_R_base_tip,
    matrix_to_quat_wxyz,
    quat_ijkr_to_wxyz,
    quat_multiply_wxyz,
    quat_normalize,
    quat_wxyz_to_matrix,
    quat_wxyz_to_xyzw,
    quat_wxyz_to_ypr_zyx,
    quat_xyzw_to_wxyz,
    rot_x,
    rot_y,
    rot_z,
    rotation_angle_rad,
    slerp_wxyz,
    tip_orientation_in_base,
    ypr_zyx_to_quat_wxyz,
)
from estimation.imu.sample import ImuSample

unit_quats = (
    st.tuples(*[st.floats(-1, 1, allow_nan=False) for _ in range(4)])
    .filter(lambda q: sum(c * c for c in q) > 0.1)
    .map(lambda q: np.array(q) / np.linalg.norm(q))
)


def q_about(axis: tuple[float, float, float], angle_rad: float) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle_rad / 2)], math.sin(angle_rad / 2) * a])


def test_quaternion_wxyz_90deg_about_z_maps_x_to_y() -> None:
    R = quat_wxyz_to_matrix(q_about((0, 0, 1), math.pi / 2))
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(unit_quats)
def test_wxyz_matrix_agrees_with_scipy_scalar_last(q: np.ndarray) -> None:
    R_scipy = Rotation.from_quat(quat_wxyz_to_xyzw(q)).as_matrix()
    np.testing.assert_allclose(quat_wxyz_to_matrix(q), R_scipy, atol=1e-12)
    np.testing.assert_allclose(quat_xyzw_to_wxyz(quat_wxyz_to_xyzw(q)), q)


def test_sh2_ijkr_order_puts_the_real_part_last() -> None:
    # SH-2 (i, j, k, real) = (0, 0, sin 45°, cos 45°) is 90° about z
    q = quat_ijkr_to_wxyz([0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)])
    np.testing.assert_allclose(q, [math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)])


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi))
def test_yaw_pitch_roll_is_z_then_y_then_x_intrinsic(yaw: float, pitch: float, roll: float) -> None:
    q = ypr_zyx_to_quat_wxyz(yaw, pitch, roll)
    np.testing.assert_allclose(
        quat_wxyz_to_matrix(q), rot_z(yaw) @ rot_y(pitch) @ rot_x(roll), atol=1e-12
    )
    np.testing.assert_allclose(
        quat_wxyz_to_matrix(q),
        Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix(),
        atol=1e-12,
    )
    y2, p2, r2 = quat_wxyz_to_ypr_zyx(q)
    np.testing.assert_allclose(rot_z(y2) @ rot_y(p2) @ rot_x(r2), quat_wxyz_to_matrix(q), atol=1e-9)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(unit_quats, unit_quats)
def test_hamilton_product_is_matrix_product(a: np.ndarray, b: np.ndarray) -> None:
    np.testing.assert_allclose(
        quat_wxyz_to_matrix(quat_multiply_wxyz(a, b)),
        quat_wxyz_to_matrix(a) @ quat_wxyz_to_matrix(b),
        atol=1e-12,
    )


@settings(max_examples=60, deadline=None, derandomize=True)
@given(unit_quats)
def test_matrix_to_quaternion_round_trips(q: np.ndarray) -> None:
    q2 = matrix_to_quat_wxyz(quat_wxyz_to_matrix(q))
    assert abs(abs(float(np.dot(q, q2))) - 1.0) < 1e-9


def test_slerp_midpoint_is_half_the_rotation_and_takes_the_short_arc() -> None:
    q0 = np.array([1.0, 0, 0, 0])
    q1 = -q_about((1, 0, 0), 1.0)  # same rotation, opposite hemisphere
    mid = slerp_wxyz(q0, q1, 0.5)
    assert rotation_angle_rad(quat_wxyz_to_matrix(mid)) == pytest.approx(0.5)


def test_zero_quaternion_is_rejected() -> None:
    with pytest.raises(FrameError, match="zero norm"):
        quat_wxyz_to_matrix([0, 0, 0, 0])


def test_ned_enu_is_a_proper_rotation_swapping_axes() -> None:
    np.testing.assert_allclose(R_NED_ENU @ [1, 0, 0], [0, 1, 0])  # east -> NED y
    assert np.linalg.det(R_NED_ENU) == pytest.approx(1.0)


def test_bending_rotation_has_the_documented_third_column() -> None:
    th, de = 0.6, 1.1
    R = bending_rotation(th, de)
    assert R[2, 2] == pytest.approx(math.cos(th))
    assert R[0, 2] == pytest.approx(math.cos(de) * math.sin(th))
    assert R[1, 2] == pytest.approx(math.sin(de) * math.sin(th))


# -- attitude buffer --------------------------------------------------------------------------


def test_attitude_buffer_interpolates_between_bracketing_samples() -> None:
    buf = AttitudeBuffer(max_gap_s=1.0)
    buf.push(10.0, [1, 0, 0, 0])
    buf.push(10.1, q_about((0, 0, 1), 0.2))
    res = buf.query(10.025)
    assert res.valid
    assert rotation_angle_rad(quat_wxyz_to_matrix(res.q_ned_body_wxyz)) == pytest.approx(0.05)


def test_attitude_older_than_the_bound_is_flagged_stale() -> None:
    buf = AttitudeBuffer(max_extrapolation_s=0.05)
    buf.push(1.0, [1, 0, 0, 0])
    assert buf.query(1.04).valid
    res = buf.query(1.2)
    assert not res.valid and res.q_ned_body_wxyz is None
    assert "stale" in res.reason


def test_sample_before_the_buffered_range_is_flagged() -> None:
    buf = AttitudeBuffer(max_extrapolation_s=0.05)
    buf.push(5.0, [1, 0, 0, 0])
    buf.push(5.1, [1, 0, 0, 0])
    res = buf.query(4.0)
    assert not res.valid and "before buffered range" in res.reason


def test_gap_between_attitudes_larger_than_bound_is_flagged() -> None:
    buf = AttitudeBuffer(max_gap_s=0.2)
    buf.push(1.0, [1, 0, 0, 0])
    buf.push(2.0, [1, 0, 0, 0])
    res = buf.query(1.5)
    assert not res.valid and "gap" in res.reason


def test_empty_buffer_says_no_attitude() -> None:
    res = AttitudeBuffer().query(0.0)
    assert not res.valid and res.reason == "no attitude received"


def test_out_of_order_pushes_are_sorted_and_old_history_dropped() -> None:
    buf = AttitudeBuffer(history_s=1.0, max_gap_s=1.0)
    buf.push(2.0, q_about((1, 0, 0), 0.2))
    buf.push(1.9, [1, 0, 0, 0])
    buf.push(0.5, [1, 0, 0, 0])  # more than history_s behind the newest: dropped
    assert len(buf) == 2
    assert buf.query(1.95).valid


def test_bad_quaternion_push_is_counted_not_stored() -> None:
    buf = AttitudeBuffer()
    assert not buf.push(0.0, [0, 0, 0, 0])
    assert buf.rejected_pushes == 1 and len(buf) == 0


# -- composition --------------------------------------------------------------------------------


def _sample(q_wxyz: np.ndarray, t: float = 1.0, status: int | None = None) -> ImuSample:
    return ImuSample(t, tuple(float(c) for c in q_wxyz), "emulated", accuracy_status=status)  # type: ignore[arg-type]


def test_moving_base_composition_recovers_the_arm_pose() -> None:
    """Drone rolls/yaws; the IMU sees world-frame tip orientation; we get back R_base_tip."""
    R_base_tip_true = bending_rotation(math.radians(40), math.radians(120))
    R_ned_imuworld = rot_z(math.radians(73)) @ R_NED_ENU  # heading offset of the IMU world
    R_imu_tip = rot_x(math.radians(3)) @ rot_z(math.radians(90))  # sensor mounted rotated
    R_body_base = rot_z(math.radians(45))  # arm mounted with tendon 0 at 45°
    cal = FrameCalibration(
        R_ned_imuworld=R_ned_imuworld, R_imu_tip=R_imu_tip, R_body_base=R_body_base
    )
    buf = AttitudeBuffer()
    for k, t in enumerate(np.arange(0.0, 1.0, 0.02)):
        R_ned_body = rot_z(0.3 * t) @ rot_y(0.1 * math.sin(t)) @ rot_x(0.2 * t + 0.05 * k % 3)
        buf.push(float(t), matrix_to_quat_wxyz(R_ned_body))
    t_s = 0.5
    q_body = buf.query(t_s).q_ned_body_wxyz
    R_ned_body = quat_wxyz_to_matrix(q_body)
    # what the IMU would report: R_imuworld_imu = R_ned_imuworldᵀ R_ned_base R_base_tip R_imu_tipᵀ
    R_imuworld_imu = R_ned_imuworld.T @ R_ned_body @ R_body_base @ R_base_tip_true @ R_imu_tip.T
    R_base_tip, valid, reason = tip_orientation_in_base(
        _sample(matrix_to_quat_wxyz(R_imuworld_imu), t=t_s), buf, cal
    )
    assert valid, reason
    np.testing.assert_allclose(R_base_tip, R_base_tip_true, atol=1e-9)


def test_a_drone_roll_alone_does_not_change_the_arm_pose() -> None:
    R_roll = rot_x(math.radians(25))
    R_tip = bending_rotation(0.5, 0.0)
    out_level = compose_R_base_tip(np.eye(3), R_tip)
    out_rolled = compose_R_base_tip(R_roll, R_roll @ R_tip)
    np.testing.assert_allclose(out_level, out_rolled, atol=1e-12)


def test_stale_attitude_makes_the_tip_orientation_invalid() -> None:
    buf = AttitudeBuffer(max_extrapolation_s=0.05)
    buf.push(0.0, [1, 0, 0, 0])
    out = tip_orientation_in_base(_sample(np.array([1.0, 0, 0, 0]), t=1.0), buf, FrameCalibration())
    assert not out.valid and "stale" in out.reason


def test_fixed_attitude_quaternion_is_accepted_for_a_static_base() -> None:
    q = q_about((0, 1, 0), 0.3)
    out = tip_orientation_in_base(_sample(q), [1.0, 0.0, 0.0, 0.0], FrameCalibration())
    assert out.valid
    np.testing.assert_allclose(out.R_base_tip, quat_wxyz_to_matrix(q), atol=1e-12)


def test_unreliable_sh2_accuracy_status_makes_the_sample_invalid() -> None:
    out = tip_orientation_in_base(
        _sample(np.array([1.0, 0, 0, 0]), status=0), [1, 0, 0, 0], FrameCalibration()
    )
    assert not out.valid and "accuracy status 0" in out.reason


def test_imu_orientation_for_pose_is_the_inverse_of_tip_orientation_in_base() -> None:
    from estimation.frames import imu_orientation_for_pose

    cal = FrameCalibration(
        R_ned_imuworld=rot_z(1.0) @ R_NED_ENU, R_imu_tip=rot_x(0.1), R_body_base=rot_z(0.4)
    )
    R_ned_body = rot_y(0.2) @ rot_x(-0.1)
    R_base_tip = bending_rotation(0.7, -2.0)
    q_imu = imu_orientation_for_pose(R_ned_body, R_base_tip, cal)
    out = tip_orientation_in_base(_sample(q_imu), matrix_to_quat_wxyz(R_ned_body), cal)
    np.testing.assert_allclose(out.R_base_tip, R_base_tip, atol=1e-12)


def test_tip_and_base_in_ned_give_the_world_frame_rotations() -> None:
    from estimation.frames import tip_and_base_in_ned

    cal = FrameCalibration(R_ned_imuworld=rot_z(0.5), R_body_base=rot_z(0.25))
    q_body = matrix_to_quat_wxyz(rot_x(0.2))
    q_imu = matrix_to_quat_wxyz(rot_y(0.3))
    out = tip_and_base_in_ned(_sample(q_imu), q_body, cal)
    assert out.valid
    np.testing.assert_allclose(out.R_ned_tip, rot_z(0.5) @ rot_y(0.3), atol=1e-12)
    np.testing.assert_allclose(out.R_ned_base, rot_x(0.2) @ rot_z(0.25), atol=1e-12)


def test_bending_rotation_matches_the_arm_model() -> None:
    from arm import ArmParams
    from arm.kinematics import tip_rotation

    for th, de in ((0.0, 0.0), (0.6, 1.1), (1.2, -2.5)):
        np.testing.assert_allclose(
            bending_rotation(th, de), tip_rotation(np.array([th, de]), ArmParams()), atol=1e-12
        )


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.lists(unit_quats, min_size=2, max_size=8), st.floats(0.0, 1.0))
def test_attitude_query_hits_pushed_samples_and_stays_between_neighbours(
    quats: list[np.ndarray], u: float
) -> None:
    buf = AttitudeBuffer(max_gap_s=1.0, history_s=100.0)
    for i, q in enumerate(quats):
        buf.push(0.1 * i, q)
    for i, q in enumerate(quats):
        got = buf.query(0.1 * i).q_ned_body_wxyz
        assert abs(abs(float(np.dot(got, q))) - 1.0) < 1e-9
    # between two entries the interpolated rotation lies on the geodesic joining them
    R0, R1 = quat_wxyz_to_matrix(quats[0]), quat_wxyz_to_matrix(quats[1])
    Ru = quat_wxyz_to_matrix(buf.query(0.1 * u).q_ned_body_wxyz)
    total = rotation_angle_rad(R0.T @ R1)
    assert rotation_angle_rad(R0.T @ Ru) + rotation_angle_rad(Ru.T @ R1) == pytest.approx(
        total, abs=1e-7
    )


def test_single_quaternion_float_paths_agree_with_the_batch_paths() -> None:
    rng = np.random.default_rng(3)
    qs = rng.normal(size=(4, 4))  # exactly 4 quaternions: a batch, not one quaternion
    batch_n = quat_normalize(qs.tolist())
    batch_R = quat_wxyz_to_matrix(qs.tolist())
    assert batch_n.shape == (4, 4) and batch_R.shape == (4, 3, 3)
    for q, n_b, R_b in zip(qs, batch_n, batch_R, strict=True):
        np.testing.assert_allclose(quat_normalize(q), n_b, atol=1e-15)
        np.testing.assert_allclose(quat_normalize(tuple(q)), n_b, atol=1e-15)
        np.testing.assert_allclose(quat_wxyz_to_matrix(q), R_b, atol=1e-15)
        back = matrix_to_quat_wxyz(R_b)
        np.testing.assert_allclose(back, n_b if n_b[0] >= 0 else -n_b, atol=1e-12)
    with pytest.raises(FrameError, match="non-finite"):
        quat_normalize((1.0, math.nan, 0.0, 0.0))
    with pytest.raises(FrameError, match="zero norm"):
        quat_normalize(np.zeros(4))
