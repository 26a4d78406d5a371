"""Emulator -> pty -> pyserial -> parser, for both modes; reconnect; host byte spacing."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from estimation.frames import quat_wxyz_to_matrix, rotation_angle_rad
from estimation.imu import shtp_parser as sh
from estimation.imu.emulated import EmulatedImuSource
from estimation.imu.emulator import (
    FaultModel,
    RvcEmulator,
    ShtpEmulator,
    constant_trajectory,
    waypoint_trajectory,
)
from estimation.imu.rvc_parser import decode_rvc_frame
from estimation.imu.sample import ImuSample
from estimation.imu.sources import (
    ImuSource,
    RvcSerialSource,
    ShtpSerialSource,
    write_spaced,
)
from testsupport.wait import for_duration

Q_TILT = (math.cos(0.2), math.sin(0.2) * 0.6, 0.0, math.sin(0.2) * 0.8)  # 0.4 rad about (0.6,0,0.8)


def read_for(source: ImuSource, duration_s: float, want: int | None = None) -> list[ImuSample]:
    out: list[ImuSample] = []
    for _ in for_duration(duration_s):
        out.extend(source.read(timeout_s=0.05))
        if want is not None and len(out) >= want:
            break
    return out


def angle_to(q_wxyz: tuple[float, ...], q_ref: tuple[float, ...]) -> float:
    return rotation_angle_rad(quat_wxyz_to_matrix(q_wxyz).T @ quat_wxyz_to_matrix(q_ref))


def test_rvc_emulator_through_pty_and_pyserial_delivers_the_trajectory() -> None:
    with RvcEmulator(constant_trajectory(Q_TILT)) as emu:
        src = RvcSerialSource(emu.port)
        try:
            samples = read_for(src, 3.0, want=20)
        finally:
            src.close()
    assert len(samples) >= 20
    assert all(angle_to(s.q_imuworld_imu_wxyz, Q_TILT) < math.radians(0.02) for s in samples)
    # at rest the accelerometer reads +1 g along the world up axis, in IMU axes
    f = np.array(samples[-1].accel_imu_mps2)
    up_imu = quat_wxyz_to_matrix(Q_TILT).T @ np.array([0.0, 0.0, 9.80665])
    np.testing.assert_allclose(f, up_imu, atol=0.02)
    assert src.parser.checksum_errors == 0
    t = [s.t_host_s for s in samples]
    assert t == sorted(t)


def test_rvc_source_counts_injected_corruption_and_keeps_decoding() -> None:
    faults = FaultModel(corrupt_byte_fraction=0.01, drop_frame_fraction=0.1)
    with RvcEmulator(constant_trajectory(Q_TILT), rate_hz=400, faults=faults, banner=False) as emu:
        src = RvcSerialSource(emu.port)
        try:
            samples = read_for(src, 3.0, want=300)
        finally:
            src.close()
    p = src.parser
    assert len(samples) >= 200
    assert p.checksum_errors + p.framing_errors > 0
    assert p.dropped_frames > 0
    assert all(angle_to(s.q_imuworld_imu_wxyz, Q_TILT) < math.radians(0.05) for s in samples)


def test_shtp_source_enables_the_report_and_receives_the_feature_response() -> None:
    traj = waypoint_trajectory([0.0, 10.0], [(1, 0, 0, 0), Q_TILT])
    with ShtpEmulator(traj) as emu:
        src = ShtpSerialSource(emu.port, report="rotation-vector", rate_hz=200)
        try:
            samples = read_for(src, 3.0, want=50)
            events = src.drain_events()
        finally:
            src.close()
    assert emu.host_commands and emu.host_commands[0] == (sh.REPORT_ROTATION_VECTOR, 5000)
    assert src.configured and src.confirmed_interval_us == 5000
    assert any("confirmed report 0x05" in e for e in events)
    assert len(samples) >= 50
    assert {s.report_id for s in samples} == {sh.REPORT_ROTATION_VECTOR}
    assert all(
        s.accuracy_status == 3 and s.accuracy_rad == pytest.approx(0.05, abs=1e-3) for s in samples
    )
    assert src.parser.dropped_reports == 0


def test_shtp_source_enables_the_accelerometer_and_pairs_it_with_the_rotation() -> None:
    """The SH-2 path carries the tip accelerometer too (issue 12): Set Feature for 0x01 after
    the rotation report, and every rotation sample with the reading of its own instant."""

    def specific_force(t_s: float) -> np.ndarray:  # a tip swinging while at 1 g
        return np.array([3.0 * math.sin(5.0 * t_s), -1.5, 9.80665])

    with ShtpEmulator(constant_trajectory(Q_TILT), specific_force=specific_force) as emu:
        src = ShtpSerialSource(emu.port, report="game-rotation-vector", rate_hz=100)
        try:
            samples = read_for(src, 3.0, want=40)
        finally:
            src.close()
    assert [c[0] for c in emu.host_commands[:2]] == [sh.REPORT_GAME_ROTATION_VECTOR,
                                                     sh.REPORT_ACCELEROMETER]
    assert src.configured and src.accel_configured
    assert len(samples) >= 40
    paired = [s for s in samples if s.accel_imu_mps2 is not None]
    assert paired, "no rotation sample came with an accelerometer reading"
    # the samples before the accelerometer's Set Feature took effect have none (how many is
    # the machine's timing: 10 of 40 on a loaded one); from the first reading on, every one
    after = samples[samples.index(paired[0]):]
    assert len(after) >= 3 and all(s.accel_imu_mps2 is not None for s in after), \
        [s.accel_imu_mps2 is not None for s in samples]
    for s in paired:
        f = np.array(s.accel_imu_mps2)
        assert f[1] == pytest.approx(-1.5, abs=1 / 256) and f[2] == pytest.approx(9.80665,
                                                                                  abs=1 / 256)
        assert abs(f[0]) <= 3.0 + 1 / 256
    assert np.ptp([s.accel_imu_mps2[0] for s in paired]) > 0.5  # it follows the swing
    assert src.parser.dropped_reports == 0


def test_emulated_shtp_source_carries_the_tip_accelerometer_at_rest() -> None:
    """The samples before the accelerometer's Set Feature took effect carry none (how many
    is the machine's timing: a fresh-clone run on a loaded machine still had none on its
    20th), so this reads until ten carry one, and checks those."""
    src = EmulatedImuSource(constant_trajectory(Q_TILT), protocol="shtp", rate_hz=100)
    paired: list[ImuSample] = []
    try:
        for _ in for_duration(10.0):
            paired += [s for s in src.read(timeout_s=0.05) if s.accel_imu_mps2 is not None]
            if len(paired) >= 10:
                break
    finally:
        src.close()
    assert len(paired) >= 10, f"only {len(paired)} samples came with an accelerometer reading"
    up_imu = quat_wxyz_to_matrix(Q_TILT).T @ np.array([0.0, 0.0, 9.80665])
    for s in paired:
        np.testing.assert_allclose(np.array(s.accel_imu_mps2), up_imu, atol=0.01)


def test_shtp_source_reconfigures_after_the_sensor_reboots() -> None:
    with ShtpEmulator(constant_trajectory(Q_TILT)) as emu:
        src = ShtpSerialSource(emu.port, report="game-rotation-vector", rate_hz=100)
        try:
            assert len(read_for(src, 2.0, want=10)) >= 10
            emu.reboot()  # the sensor resets by itself: boot messages, streaming stops
            after = read_for(src, 2.0, want=10)
        finally:
            src.close()
    assert src.parser.events.resets >= 1
    assert src.parser.events.advertisements >= 1
    assert src.parser.events.initialize_responses >= 1
    assert len(after) >= 10
    assert len(emu.host_commands) >= 2


@pytest.mark.parametrize("mode", ["rvc", "shtp"])
def test_vanished_port_is_reported_and_reopened_when_it_returns(mode: str) -> None:
    faults = FaultModel(vanish_after_s=0.5, return_after_s=1.0)
    emulator = RvcEmulator if mode == "rvc" else ShtpEmulator
    with emulator(constant_trajectory(Q_TILT), faults=faults) as emu:
        backoff = {"backoff_initial_s": 0.02, "backoff_max_s": 0.1}
        src: RvcSerialSource | ShtpSerialSource = (
            RvcSerialSource(emu.port, **backoff)
            if mode == "rvc"
            else ShtpSerialSource(emu.port, rate_hz=100, **backoff)
        )
        try:
            before = read_for(src, 0.45)
            gap_seen = False
            after: list[ImuSample] = []
            for _ in for_duration(4.0):
                if len(after) >= 20:
                    break
                got = src.read(timeout_s=0.05)
                if not src.connected:
                    gap_seen = True
                if gap_seen:
                    after.extend(got)
            events = src.drain_events()
        finally:
            src.close()
    assert before, "no samples before the port vanished"
    assert gap_seen
    assert src.reconnects >= 1
    assert len(after) >= 20
    assert any("lost" in e for e in events) and any("reopened" in e for e in events)


def test_write_spaced_separates_host_bytes_by_at_least_100_us() -> None:
    stamps: list[float] = []

    class RecordingPort:
        timeout = 0.0
        in_waiting = 0

        def write(self, data: bytes) -> int:
            assert len(data) == 1
            stamps.append(time.perf_counter())
            return 1

        def flush(self) -> None:
            return

        def read(self, size: int = 1) -> bytes:
            return b""

        def close(self) -> None:
            return

    frame = sh.set_feature_packet(0, 5, 10_000)
    write_spaced(RecordingPort(), frame)
    assert len(stamps) == len(frame)
    assert min(np.diff(stamps)) >= 100e-6


@pytest.mark.parametrize("protocol", ["rvc", "shtp", "direct"])
def test_emulated_source_follows_the_trajectory_in_every_protocol(protocol: str) -> None:
    src = EmulatedImuSource(constant_trajectory(Q_TILT), protocol=protocol, rate_hz=100)
    try:
        samples = read_for(src, 3.0, want=10)
        status = src.status()
    finally:
        src.close()
    assert len(samples) >= 10
    assert all(angle_to(s.q_imuworld_imu_wxyz, Q_TILT) < math.radians(0.05) for s in samples)
    assert status.connected and status.samples >= 10


def test_shtp_source_survives_corrupted_bytes_and_rejects_broken_reports() -> None:
    faults = FaultModel(corrupt_byte_fraction=0.003)
    with ShtpEmulator(constant_trajectory(Q_TILT), faults=faults, seed=3) as emu:
        src = ShtpSerialSource(emu.port, report="rotation-vector", rate_hz=400)
        try:
            samples = read_for(src, 4.0, want=400)
        finally:
            src.close()
    p = src.parser
    assert len(samples) >= 300
    errors = p.length_errors + p.framing_errors + p.bad_norm_reports + p.unknown_reports
    assert errors > 0
    # UART-SHTP has no checksum: a flipped bit that keeps |q| within 2 % of 1 passes, so a
    # few samples may be off; the bulk is exact.
    angles = np.array([angle_to(s.q_imuworld_imu_wxyz, Q_TILT) for s in samples])
    assert np.median(angles) < math.radians(0.02)
    assert np.mean(angles > math.radians(0.5)) < 0.05


def test_shtp_emulator_clamps_the_interval_and_answers_feature_and_product_id_requests() -> None:
    import serial

    from estimation.imu.shtp_parser import ShtpParser

    with ShtpEmulator(constant_trajectory()) as emu:
        port = serial.Serial(emu.port, 3_000_000, timeout=0.05)
        try:
            host = sh.set_feature_packet(0, sh.REPORT_GAME_ROTATION_VECTOR, 1000)  # 1 kHz asked
            host += sh.shtp_message(sh.CHANNEL_CONTROL, 1, bytes([sh.GET_FEATURE_REQUEST, 0x08]))
            host += sh.shtp_message(sh.CHANNEL_CONTROL, 2, bytes([sh.PRODUCT_ID_REQUEST, 0]))
            write_spaced(port, host)
            parser = ShtpParser()
            samples: list[ImuSample] = []
            for _ in for_duration(2.0):
                if len(samples) >= 20 and parser.events.product_ids:
                    break
                samples += parser.feed(port.read(4096))
        finally:
            port.close()
    responses = [(r.report_id, r.report_interval_us) for r in parser.events.feature_responses]
    assert responses[:2] == [(0x08, 2500), (0x08, 2500)]  # 400 Hz is the sensor's limit
    assert parser.events.product_ids and parser.events.product_ids[0][0] == sh.PRODUCT_ID_RESPONSE
    assert len(samples) >= 20 and emu.report_interval_us == 2500


def test_moving_base_through_the_byte_path_gives_the_arm_pose() -> None:
    """Drone wobbles; the emulated IMU (RVC over a pty) sees the world-frame tip; the
    attitude buffer aligned in time recovers R_base_tip to within a fraction of a degree."""
    from estimation.calibration import FrameCalibration
    from estimation.frames import (
        AttitudeBuffer,
        bending_rotation,
        imu_orientation_for_pose,
        matrix_to_quat_wxyz,
        rot_x,
        rot_y,
        rot_z,
        tip_orientation_in_base,
    )

    cal = FrameCalibration(R_ned_imuworld=rot_z(0.8), R_imu_tip=rot_z(math.pi / 2))
    R_base_tip_true = bending_rotation(math.radians(35), math.radians(60))

    def R_ned_body(t: float) -> np.ndarray:
        return rot_z(0.2 * t) @ rot_y(0.08 * math.sin(2.0 * t)) @ rot_x(0.1 * math.sin(3.0 * t))

    emu = RvcEmulator(lambda t: imu_orientation_for_pose(R_ned_body(t), R_base_tip_true, cal))
    with emu:
        src = RvcSerialSource(emu.port)
        buf = AttitudeBuffer()
        errors = []
        try:
            for _ in for_duration(1.5):
                now = time.monotonic()
                buf.push(now, matrix_to_quat_wxyz(R_ned_body(now - emu._t0)))  # 'autopilot'
                for s in src.read(timeout_s=0.01):
                    R, valid, reason = tip_orientation_in_base(s, buf, cal)
                    assert valid, reason
                    errors.append(rotation_angle_rad(R.T @ R_base_tip_true))
        finally:
            src.close()
    assert len(errors) >= 50
    # a wrong composition is off by degrees; host read delay under load costs ~0.02°/ms
    assert np.median(errors) < math.radians(0.5)


def test_host_reset_command_reboots_the_shtp_emulator_which_announces_itself() -> None:
    import serial

    from estimation.imu.shtp_parser import ShtpParser

    with ShtpEmulator(constant_trajectory()) as emu:
        port = serial.Serial(emu.port, 3_000_000, timeout=0.05)
        try:
            write_spaced(
                port, sh.shtp_message(sh.CHANNEL_EXECUTABLE, 0, bytes([sh.EXECUTABLE_RESET]))
            )
            parser = ShtpParser()
            for _ in for_duration(2.0):
                if parser.events.initialize_responses:
                    break
                parser.feed(port.read(4096))
        finally:
            port.close()
    assert emu.boots == 2
    ev = parser.events
    assert (ev.advertisements, ev.resets, ev.initialize_responses) == (1, 1, 1)


def test_silent_sensor_keeps_the_port_open_and_the_sample_age_grows() -> None:
    faults = FaultModel(stop_after_s=0.3)
    with RvcEmulator(constant_trajectory(), faults=faults) as emu:
        src = RvcSerialSource(emu.port)
        try:
            first = read_for(src, 0.25)
            read_for(src, 0.6)
            late = read_for(src, 0.3)
            status = src.status()
        finally:
            src.close()
    assert first and late == []
    assert status.connected
    assert status.last_sample_age_s is not None and status.last_sample_age_s > 0.4


def test_an_emulator_leaves_no_folder_behind_started_or_not() -> None:
    import gc
    import os

    from estimation.imu.emulator import RvcEmulator, constant_trajectory

    never_started = RvcEmulator(constant_trajectory(), rate_hz=100.0)
    folder_a = os.path.dirname(never_started.port)
    assert os.path.isdir(folder_a)
    del never_started
    gc.collect()
    assert not os.path.exists(folder_a)
    emu = RvcEmulator(constant_trajectory(), rate_hz=100.0).start()
    folder_b = os.path.dirname(emu.port)
    emu.stop()
    assert not os.path.exists(folder_b)
    emu.start()  # started again after a stop: works, and cleans up again
    assert os.path.islink(emu.port)
    emu.stop()
    assert not os.path.exists(folder_b)


def test_a_late_rvc_emulator_reports_the_orientation_of_the_instant_the_frame_was_due() -> None:
    from estimation.imu.rvc_parser import decode_rvc_frame

    def yawing(t: float) -> np.ndarray:  # 10 rad/s about z
        return np.array([math.cos(5.0 * t), 0.0, 0.0, math.sin(5.0 * t)])

    emu = RvcEmulator(yawing)
    emu._scheduled_s = 1.0
    emu.frame_at(1.0)
    emu._scheduled_s = 1.01  # due at 1.01 s, the thread only ran at 1.02 s
    yaw_deg = decode_rvc_frame(emu.frame_at(1.02)).yaw_deg
    assert yaw_deg == pytest.approx(math.degrees(10.0 * 1.01) % 360 - 360, abs=0.05)


def test_a_late_rvc_frame_carries_the_accelerometer_of_its_due_instant() -> None:
    """A frame samples orientation and acceleration at one instant: when the emulator's
    thread runs late, both are those of the frame's due time, not of when it ran (at top
    speed the tip's acceleration moves by metres per second² in a few ms)."""
    emu = RvcEmulator(constant_trajectory(Q_TILT),
                      specific_force=lambda t: np.array([100.0 * t, 0.0, 9.8]))
    emu.frame_at(0.0)
    emu._scheduled_s = 0.005  # due at 5 ms, sampled at 10 ms: the thread ran 5 ms late
    late = decode_rvc_frame(emu.frame_at(0.010))
    assert late.accel_mps2[0] == pytest.approx(0.5, abs=0.01)  # 100 · 0.005, not 100 · 0.010
