"""Recording/replay of samples, the [imu] config and the driver factory."""

from __future__ import annotations

import time

import pytest

from estimation.calibration import FrameCalibration
from estimation.imu.emulated import EmulatedImuSource
from estimation.imu.emulator import constant_trajectory
from estimation.imu.errors import ImuConfigError, ImuReplayError
from estimation.imu.factory import create_imu_source
from estimation.imu.sample import ImuSample
from estimation.imu.sources import (
    ImuConfig,
    ImuCsvRecorder,
    ReplayImuSource,
    RvcSerialSource,
    ShtpSerialSource,
    read_samples_csv,
    write_samples_csv,
)
from testsupport.wait import for_duration


def samples(n: int, dt: float = 0.01) -> list[ImuSample]:
    return [
        ImuSample(
            t_host_s=100.0 + i * dt,
            q_imuworld_imu_wxyz=(1.0, 0.0, 0.0, 0.0) if i % 2 else (0.0, 1.0, 0.0, 0.0),
            source="bno08x-shtp",
            sequence=i,
            accuracy_status=3,
            accuracy_rad=0.01 * i,
            latency_s=0.0002,
            report_id=5,
            accel_imu_mps2=(0.1, -0.2, 9.8) if i == 0 else None,
        )
        for i in range(n)
    ]


def test_recorded_samples_replay_identically(tmp_path) -> None:
    path = tmp_path / "imu.csv"
    with ImuCsvRecorder(path) as rec:
        rec.write(samples(3))
        rec.write(samples(5)[3:])
    assert read_samples_csv(path) == samples(5)


def test_replay_as_fast_as_possible_returns_batches_then_finishes(tmp_path) -> None:
    path = tmp_path / "imu.csv"
    write_samples_csv(path, samples(250))
    src = ReplayImuSource(path, speed=0.0, batch=100)
    sizes = []
    while not src.finished:
        sizes.append(len(src.read()))
    assert sizes == [100, 100, 50]
    assert src.read(timeout_s=0.0) == []


def test_replay_at_real_time_is_paced_by_the_recorded_times(tmp_path) -> None:
    path = tmp_path / "imu.csv"
    write_samples_csv(path, samples(21, dt=0.01))  # 0.2 s of data
    src = ReplayImuSource(path, speed=1.0)
    t0 = time.monotonic()
    got = []
    for _ in for_duration(10.0):
        if src.finished:
            break
        got.extend(src.read(timeout_s=0.05))
    elapsed = time.monotonic() - t0
    assert len(got) == 21
    # paced: not faster than the 0.2 s recorded (a slow machine only makes it later)
    assert elapsed >= 0.15


def test_replay_file_with_a_bad_number_names_line_and_column(tmp_path) -> None:
    path = tmp_path / "imu.csv"
    write_samples_csv(path, samples(2))
    lines = path.read_text().splitlines()
    lines[2] = lines[2].replace("100.01", "abc", 1)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ImuReplayError, match="line 3: column 't_host_s'"):
        read_samples_csv(path)


def test_replay_file_without_quaternion_columns_is_rejected(tmp_path) -> None:
    path = tmp_path / "imu.csv"
    path.write_text("t_host_s,qw\n1.0,1.0\n")
    with pytest.raises(ImuReplayError, match="lacks columns"):
        read_samples_csv(path)


def test_config_defaults_are_the_emulated_rvc_path() -> None:
    cfg = ImuConfig.from_mapping({})
    assert cfg.driver == "emulated" and cfg.emulated_protocol == "rvc"
    assert cfg.as_dict()["baud"] == 115200


def test_config_shtp_defaults_to_3_mbaud() -> None:
    cfg = ImuConfig.from_mapping({"driver": "bno08x-shtp", "port": "/dev/ttyUSB0"})
    assert cfg.effective_baud == 3_000_000


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ({"driver": "bno055"}, r"imu\.driver: must be one of 'bno08x-rvc'"),
        ({"driver": "bno08x-rvc"}, r"imu\.port: is required"),
        ({"driver": "replay"}, r"imu\.replay_file: is required"),
        ({"report": "euler"}, r"imu\.report: must be one of"),
        (
            {"driver": "bno08x-shtp", "port": "/dev/x", "rate_hz": 1000},
            r"imu\.rate_hz: SH-2 reports at most 400 Hz",
        ),
        (
            {"emulated_protocol": "shtp", "rate_hz": 500},
            r"imu\.rate_hz: SH-2 reports at most 400 Hz",
        ),
        ({"driver": "bno08x-rvc", "port": "/dev/x", "rate_hz": 200}, r"imu\.rate_hz: UART-RVC"),
        ({"rate_hz": 0.5}, r"imu\.rate_hz: must be at least 1, got 0.5"),
        ({"imu_in_tip_ypr_deg": [1, 2]}, r"imu\.imu_in_tip_ypr_deg: must be 3 numbers"),
        ({"imu_in_tip_ypr_deg": [1, 2, 400]}, r"imu\.imu_in_tip_ypr_deg\[2\]: must be at most"),
        ({"prot": "/dev/x"}, r"imu\.prot: unknown key; \[imu\] accepts .*port"),
        ({"allow_motion_bytes": "yes"}, r"imu\.allow_motion_bytes: must be true or false"),
        ({"driver": "bno08x-shtp", "port": "/dev/x", "baud": 115200}, "fixed at 3000000"),
        ({"driver": "bno08x-rvc", "port": "/dev/x", "baud": 9600}, "fixed at 115200"),
        ({"mount_yaw_deg": 1.0, "imu_in_tip_ypr_deg": [0, 0, 0]}, "not both"),
    ],
)
def test_bad_config_names_the_key(raw: dict, message: str) -> None:
    with pytest.raises(ImuConfigError, match=message) as err:
        ImuConfig.from_mapping(raw)
    assert err.value.key.startswith("imu.")


def test_the_app_config_refuses_what_the_imu_layer_refuses() -> None:
    """One [imu] schema: the app's parser and ImuConfig.from_mapping give the same error."""
    from payload_app.config import ConfigError, parse_config

    raw = {"driver": "bno08x-rvc", "port": "/dev/x", "baud": 9600}
    with pytest.raises(ImuConfigError) as standalone:
        ImuConfig.from_mapping(raw)
    with pytest.raises(ConfigError) as app:
        parse_config({"imu": raw})
    assert str(app.value) == str(standalone.value) and app.value.key == "imu.baud"
    assert type(parse_config({}).imu) is ImuConfig


def test_report_choices_are_the_reports_the_shtp_source_knows() -> None:
    from typing import get_args

    from estimation.imu.sources import SHTP_REPORTS, Report

    assert set(get_args(Report)) == set(SHTP_REPORTS)


def test_factory_builds_each_driver(tmp_path) -> None:
    assert isinstance(
        create_imu_source({"driver": "bno08x-rvc", "port": "/dev/null-imu"}), RvcSerialSource
    )
    shtp = create_imu_source({"driver": "bno08x-shtp", "port": "/dev/null-imu", "rate_hz": 400})
    assert isinstance(shtp, ShtpSerialSource) and shtp.report_interval_us == 2500
    path = tmp_path / "imu.csv"
    write_samples_csv(path, samples(2))
    assert isinstance(
        create_imu_source({"driver": "replay", "replay_file": str(path)}), ReplayImuSource
    )
    emu = create_imu_source(
        {"driver": "emulated", "emulated_protocol": "direct"}, trajectory=constant_trajectory()
    )
    assert isinstance(emu, EmulatedImuSource)
    emu.close()


def test_missing_serial_port_is_retried_not_raised() -> None:
    src = RvcSerialSource("/nonexistent/ttyIMU", backoff_initial_s=0.01, backoff_max_s=0.02)
    assert src.read(timeout_s=0.1) == []
    st = src.status()
    assert not st.connected and "cannot open /nonexistent/ttyIMU" in (st.last_error or "")
    assert any("unavailable" in e for e in src.drain_events())


def test_calibration_from_config_uses_the_mounting_angles() -> None:
    cfg = ImuConfig.from_mapping({"base_in_body_ypr_deg": [90, 0, 0]})
    cal = FrameCalibration.from_imu_config(cfg)
    assert cal.R_body_base[1, 0] == pytest.approx(1.0)


def test_app_style_mount_keys_set_the_imu_in_tip_rotation() -> None:
    cfg = ImuConfig.from_mapping({"mount_yaw_deg": 90.0, "mount_roll_deg": 5.0})
    assert cfg.imu_in_tip_ypr_deg == (90.0, 0.0, 5.0)


def test_factory_accepts_another_dataclass_with_the_same_keys() -> None:
    from dataclasses import dataclass

    from estimation.imu.sources import imu_config_from

    @dataclass(frozen=True)
    class AppImu:
        driver: str = "bno08x-shtp"
        port: str = "/dev/ttyAMA1"
        baud: int = 115200  # the app's generic default
        rate_hz: float = 200.0
        replay_file: str = ""
        mount_yaw_deg: float = 0.0
        mount_pitch_deg: float = 0.0
        mount_roll_deg: float = 0.0
        some_app_only_key: int = 1

    cfg = imu_config_from(AppImu())
    assert (cfg.driver, cfg.port, cfg.effective_baud, cfg.rate_hz) == (
        "bno08x-shtp",
        "/dev/ttyAMA1",
        3_000_000,
        200.0,
    )


def test_waypoint_trajectory_holds_the_ends_and_rejects_unsorted_times() -> None:
    from estimation.imu.emulator import waypoint_trajectory

    traj = waypoint_trajectory([1.0, 2.0], [(1, 0, 0, 0), (0, 1, 0, 0)])
    assert tuple(traj(0.0)) == (1.0, 0.0, 0.0, 0.0)
    assert tuple(traj(5.0)) == (0.0, 1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="strictly increasing"):
        waypoint_trajectory([2.0, 1.0], [(1, 0, 0, 0), (0, 1, 0, 0)])
