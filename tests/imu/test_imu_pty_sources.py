"""Emulator -> pty -> pyserial -> parser, for both modes; reconnect; host byte spacing."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from estimation.frames import quat_wxyz_to_matrix, rotation_angle_rad
from estimation.imu import shtp_parser as sh
from estimation.imu.emulator import (
    FaultModel,
    RvcEmulator,
    ShtpEmulator,
    constant_trajectory,
    waypoint_trajectory,
)
from estimation.imu.sample import ImuSample
from estimation.imu.sources import (
    EmulatedImuSource,
    ImuSource,
    RvcSerialSource,
    ShtpSerialSource,
    write_spaced,
)

Q_TILT = (math.cos(0.2), math.sin(0.2) * 0.6, 0.0, math.sin(0.2) * 0.8)  # 0.4 rad about (0.6,0,0.8)


def read_for(source: ImuSource, duration_s: float, want: int | None = None) -> list[ImuSample]:
    out: list[ImuSample] = []
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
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


def test_shtp_source_reconfigures_after_the_sensor_reboots() -> None:
    with ShtpEmulator(constant_trajectory(Q_TILT)) as emu:
        src = ShtpSerialSource(emu.port, report="game-rotation-vector", rate_hz=100)
        try:
            assert len(read_for(src, 2.0, want=10)) >= 10
            with emu._lock:
                emu._on_boot()  # the sensor resets by itself: boot messages, streaming stops
            after = read_for(src, 2.0, want=10)
        finally:
            src.close()
    assert src.parser.events.resets >= 1
    assert src.parser.events.advertisements >= 1
    assert src.parser.events.initialize_responses >= 1
    assert len(after) >= 10
    assert len(emu.host_commands) >= 2


def test_vanished_port_is_reported_and_reopened_when_it_returns() -> None:
    faults = FaultModel(vanish_after_s=0.5, return_after_s=1.0)
    with RvcEmulator(constant_trajectory(Q_TILT), faults=faults) as emu:
        src = RvcSerialSource(emu.port, backoff_initial_s=0.02, backoff_max_s=0.1)
        try:
            before = read_for(src, 0.45)
            gap_seen = False
            after: list[ImuSample] = []
            end = time.monotonic() + 4.0
            while time.monotonic() < end and len(after) < 20:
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
