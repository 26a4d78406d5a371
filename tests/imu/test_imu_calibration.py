"""Calibration: recovering R_ned_imuworld (and R_imu_tip) from noisy rest poses; persistence."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from estimation.calibration import (
    CalibrationPose,
    FrameCalibration,
    FrameCalibrationError,
    average_quaternions_wxyz,
    estimate_calibration,
    heading_offset_deg,
    load_calibration,
    save_calibration,
)
from estimation.frames import (
    R_NED_ENU,
    bending_rotation,
    matrix_to_quat_wxyz,
    quat_wxyz_to_matrix,
    rot_x,
    rot_z,
    rotation_angle_rad,
)

R_NED_IMUWORLD_TRUE = rot_z(math.radians(-37.0)) @ R_NED_ENU
R_IMU_TIP_TRUE = rot_z(math.radians(90.0)) @ rot_x(math.radians(4.0))
POSES_PSI_DEG = [(0, 0), (30, 0), (30, 90), (45, 180), (45, 270), (20, 45)]


def make_poses(
    noise_rad: float, rng: np.random.Generator, R_imu_tip: np.ndarray = R_IMU_TIP_TRUE
) -> list[CalibrationPose]:
    poses = []
    for k, (th, de) in enumerate(POSES_PSI_DEG):
        R_ned_body = rot_z(math.radians(10.0 * k)) @ rot_x(math.radians(2.0 * (k % 2)))
        R_base_tip = bending_rotation(math.radians(th), math.radians(de))
        R_imuworld_imu = R_NED_IMUWORLD_TRUE.T @ R_ned_body @ R_base_tip @ R_imu_tip.T
        # 50 noisy readings at rest, averaged as the calibration routine does
        readings = [
            matrix_to_quat_wxyz(
                R_imuworld_imu @ Rotation.from_rotvec(rng.normal(0, noise_rad, 3)).as_matrix()
            )
            for _ in range(50)
        ]
        poses.append(
            CalibrationPose.from_psi(
                math.radians(th),
                math.radians(de),
                average_quaternions_wxyz(readings),
                matrix_to_quat_wxyz(R_ned_body),
            )
        )
    return poses


def test_heading_offset_is_recovered_from_noisy_poses_with_known_mounting() -> None:
    rng = np.random.default_rng(1)
    res = estimate_calibration(make_poses(math.radians(0.5), rng), R_imu_tip=R_IMU_TIP_TRUE)
    err = rotation_angle_rad(res.calibration.R_ned_imuworld.T @ R_NED_IMUWORLD_TRUE)
    assert err < math.radians(0.1)
    assert res.residual_rms_rad < math.radians(0.3)
    assert res.calibration.n_poses == len(POSES_PSI_DEG)


def test_heading_and_mounting_are_recovered_together() -> None:
    rng = np.random.default_rng(2)
    res = estimate_calibration(make_poses(math.radians(0.5), rng), estimate_imu_tip=True)
    cal = res.calibration
    assert rotation_angle_rad(cal.R_ned_imuworld.T @ R_NED_IMUWORLD_TRUE) < math.radians(0.3)
    assert rotation_angle_rad(cal.R_imu_tip.T @ R_IMU_TIP_TRUE) < math.radians(0.3)
    assert res.residual_rms_rad < math.radians(0.3)


def test_wrong_assumed_mounting_shows_up_as_a_large_residual() -> None:
    rng = np.random.default_rng(3)
    res = estimate_calibration(make_poses(0.0, rng), R_imu_tip=np.eye(3))
    assert res.residual_rms_rad > math.radians(2.0)


def test_poses_about_one_axis_cannot_give_the_mounting() -> None:
    poses = []
    for th in (0.0, 20.0, 40.0):  # one bending plane, level vehicle: one rotation axis only
        R_base_tip = bending_rotation(math.radians(th), 0.0)
        R_imuworld_imu = R_NED_IMUWORLD_TRUE.T @ R_base_tip @ R_IMU_TIP_TRUE.T
        poses.append(
            CalibrationPose.from_psi(math.radians(th), 0.0, matrix_to_quat_wxyz(R_imuworld_imu))
        )
    with pytest.raises(FrameCalibrationError, match="distinct axes"):
        estimate_calibration(poses, estimate_imu_tip=True)


def test_estimating_the_mounting_needs_three_poses() -> None:
    rng = np.random.default_rng(4)
    with pytest.raises(FrameCalibrationError, match="at least 3 poses"):
        estimate_calibration(make_poses(0.0, rng)[:2], estimate_imu_tip=True)


def test_no_pose_is_an_error() -> None:
    with pytest.raises(FrameCalibrationError, match="at least one pose"):
        estimate_calibration([])


def test_heading_offset_deg_reads_the_yaw_of_the_imu_world() -> None:
    cal = FrameCalibration(R_ned_imuworld=rot_z(math.radians(12.5)))
    assert heading_offset_deg(cal) == pytest.approx(12.5)


def test_calibration_round_trips_through_json(tmp_path) -> None:
    cal = FrameCalibration(
        R_ned_imuworld=R_NED_IMUWORLD_TRUE, R_imu_tip=R_IMU_TIP_TRUE, residual_rad=0.001, n_poses=6
    )
    path = tmp_path / "sub" / "imu_cal.json"
    save_calibration(cal, path)
    back = load_calibration(path)
    np.testing.assert_allclose(back.R_ned_imuworld, cal.R_ned_imuworld)
    np.testing.assert_allclose(back.R_imu_tip, cal.R_imu_tip)
    assert back.residual_rad == pytest.approx(0.001) and back.n_poses == 6
    assert json.loads(path.read_text())["residual_deg"] == pytest.approx(math.degrees(0.001))
    assert [p.name for p in path.parent.iterdir()] == ["imu_cal.json"]  # no temp file left


def test_saving_over_an_existing_file_replaces_it_whole(tmp_path) -> None:
    path = tmp_path / "cal.json"
    save_calibration(FrameCalibration(note="first"), path)
    save_calibration(FrameCalibration(note="second"), path)
    assert load_calibration(path).note == "second"


def test_missing_file_error_says_to_run_calibration(tmp_path) -> None:
    with pytest.raises(FrameCalibrationError, match="not found"):
        load_calibration(tmp_path / "nope.json")


def test_file_with_a_non_rotation_is_rejected(tmp_path) -> None:
    path = tmp_path / "bad.json"
    d = FrameCalibration().to_dict()
    d["R_imu_tip"] = [[2, 0, 0], [0, 1, 0], [0, 0, 1]]
    path.write_text(json.dumps(d))
    with pytest.raises(FrameCalibrationError, match="R_imu_tip is not a proper rotation"):
        load_calibration(path)


def test_config_mounting_angles_build_the_rotations() -> None:
    cal = FrameCalibration.from_ypr_deg(
        imu_in_tip_ypr_deg=(90, 0, 0), base_in_body_ypr_deg=(45, 0, 0)
    )
    np.testing.assert_allclose(cal.R_imu_tip, rot_z(math.radians(90)).T, atol=1e-12)
    np.testing.assert_allclose(cal.R_body_base, rot_z(math.radians(45)), atol=1e-12)


def test_average_quaternion_ignores_sign_flips() -> None:
    q = matrix_to_quat_wxyz(rot_z(0.3))
    mean = average_quaternions_wxyz([q, -q, q])
    np.testing.assert_allclose(quat_wxyz_to_matrix(mean), rot_z(0.3), atol=1e-12)


def test_calibration_routine_on_the_emulated_imu_recovers_the_offset() -> None:
    from estimation.calibration import collect_calibration_poses
    from estimation.frames import imu_orientation_for_pose
    from estimation.imu.emulated import EmulatedImuSource
    from estimation.imu.emulator import NoiseModel

    truth = FrameCalibration(R_ned_imuworld=R_NED_IMUWORLD_TRUE, R_imu_tip=R_IMU_TIP_TRUE)
    R_ned_body = rot_z(math.radians(30.0)) @ rot_x(math.radians(3.0))  # hovering, yawed
    pose = {"psi": (0.0, 0.0)}

    def trajectory(_t: float) -> np.ndarray:
        return imu_orientation_for_pose(R_ned_body, bending_rotation(*pose["psi"]), truth)

    def move_arm(theta: float, delta: float) -> None:
        pose["psi"] = (theta, delta)

    src = EmulatedImuSource(
        trajectory, protocol="direct", rate_hz=200, noise=NoiseModel(math.radians(0.3))
    )
    psis = [(math.radians(t), math.radians(d)) for t, d in POSES_PSI_DEG[:5]]
    poses = collect_calibration_poses(
        src, matrix_to_quat_wxyz(R_ned_body), move_arm, psis, settle_s=0.02, average_s=0.15
    )
    res = estimate_calibration(poses, R_imu_tip=R_IMU_TIP_TRUE)
    assert rotation_angle_rad(
        res.calibration.R_ned_imuworld.T @ R_NED_IMUWORLD_TRUE
    ) < math.radians(0.2)
    assert res.residual_rms_rad < math.radians(0.3)


def test_pose_with_a_moving_arm_is_refused() -> None:
    from estimation.calibration import pose_from_rest_samples
    from estimation.imu.sample import ImuSample

    samples = [
        ImuSample(0.01 * i, tuple(matrix_to_quat_wxyz(rot_x(math.radians(1.0 * i)))), "emulated")
        for i in range(10)
    ]
    with pytest.raises(FrameCalibrationError, match="moved"):
        pose_from_rest_samples(samples, (1.0, 0.0, 0.0, 0.0), 0.5, 0.0)
