"""The run's log files (payload_app.run_logs) on their own: what a run opens, what its record
holds at the start and after a clean stop, and a directory that cannot be written."""

from __future__ import annotations

import dataclasses
import json

import pytest

from payload_app.assembly import StartupError
from payload_app.cmd_demo import demo_config
from payload_app.run_logs import RunLogs
from payload_app.telemetry import csv_line, sample_log_columns


def test_a_run_opens_its_record_tlog_and_sample_log_and_records_its_summary(tmp_path) -> None:
    cfg = demo_config(str(tmp_path))
    cfg = dataclasses.replace(cfg, log=dataclasses.replace(
        cfg.log, directory=str(tmp_path / "logs"), tlog=True, samples_csv=True,
        max_file_mb=1.0, max_total_mb=50.0))
    logs = RunLogs()
    logs.open(cfg)
    assert logs.tlog is not None and logs.samples is not None
    logs.samples.close()
    (record,) = (tmp_path / "logs").glob("*run*.json")
    started = json.loads(record.read_text())
    assert started["config"]["arm"]["n_tendons"] == cfg.arm.n_tendons
    assert "summary" not in started
    (samples,) = (tmp_path / "logs").glob("*samples*.csv")
    assert samples.read_bytes() == csv_line(sample_log_columns(cfg.arm.n_tendons))
    logs.record_summary({"imu_samples": 7})
    stopped = json.loads(record.read_text())
    assert stopped["summary"] == {"imu_samples": 7}
    assert stopped["started_unix_s"] == started["started_unix_s"] <= stopped["stopped_unix_s"]
    logs.tlog.close()


def test_without_logs_configured_nothing_is_written(tmp_path) -> None:
    cfg = demo_config(str(tmp_path))
    cfg = dataclasses.replace(cfg, log=dataclasses.replace(
        cfg.log, directory=str(tmp_path / "logs"), tlog=False, samples_csv=False))
    logs = RunLogs()
    logs.open(cfg)
    logs.record_summary({"imu_samples": 7})
    assert logs.tlog is None and logs.samples is None and not (tmp_path / "logs").exists()


def test_a_log_directory_that_cannot_be_written_names_the_logs(tmp_path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    cfg = demo_config(str(tmp_path))
    cfg = dataclasses.replace(cfg, log=dataclasses.replace(
        cfg.log, directory=str(blocker / "logs"), tlog=True))
    with pytest.raises(StartupError, match=r"^logs: cannot write to"):
        RunLogs().open(cfg)
