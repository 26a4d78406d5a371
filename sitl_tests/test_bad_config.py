"""End to end: a bad config makes `run` and `check-config` exit 2 naming the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from testsupport.harness import run_cli


@pytest.mark.parametrize(("text", "key"), [
    ("[servos]\nbaud = \"fast\"\n", "servos.baud"),
    ("[perch]\nmove_time_s = -1\n", "perch.move_time_s"),
    ("[mavlink]\nsystem_id = 300\n", "mavlink.system_id"),
    ("[imu]\ndriver = \"bno055\"\n", "imu.driver"),
    ("[estimator]\nkindd = \"paper\"\n", "estimator.kindd"),
])
def test_run_exits_2_and_names_the_key(tmp_path: Path, text: str, key: str) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    r = run_cli("run", "--config", str(cfg))
    assert r.returncode == 2
    assert key in r.stderr


def test_check_config_prints_the_effective_values(tmp_path: Path) -> None:
    cfg = tmp_path / "ok.toml"
    cfg.write_text("[perch]\ngrip_theta_deg = 60.0\n")
    r = run_cli("check-config", str(cfg))
    assert r.returncode == 0, r.stderr
    assert "grip_theta_deg = 60.0" in r.stdout and "component_id = 191" in r.stdout


def test_a_missing_config_file_exits_2(tmp_path: Path) -> None:
    r = run_cli("run", "--config", str(tmp_path / "nope.toml"))
    assert r.returncode == 2 and "cannot read" in r.stderr
