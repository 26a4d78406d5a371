"""`continuum-payload calibrate-tendons` and the service's use of its file."""

from __future__ import annotations

from pathlib import Path

import pytest

from payload_app.assembly import StartupError, tendon_mapping_from_config
from payload_app.cli import main
from payload_app.config import ConfigError, load_config, parse_config


def write_config(tmp_path: Path, servos: str) -> Path:
    path = tmp_path / "payload.toml"
    path.write_text(f"[servos]\n{servos}\n")
    return path


def test_calibration_on_the_emulated_arm_finds_the_just_taut_points(tmp_path, capsys) -> None:
    cfg_path = write_config(tmp_path, 'driver = "emulated"\ncalibration_file = "tendons.json"')
    assert main(["calibrate-tendons", "--config", str(cfg_path)]) == 0
    assert "written to" in capsys.readouterr().out
    mapping = tendon_mapping_from_config(load_config(cfg_path))
    # the simulated arm's tendons are just taut at the centre tick, 2048
    assert all(abs(z - 2048) <= 2.0 for z in mapping.zero_offsets_ticks)


def test_calibration_needs_a_file_to_write(tmp_path, capsys) -> None:
    cfg_path = write_config(tmp_path, 'driver = "emulated"')
    assert main(["calibrate-tendons", "--config", str(cfg_path)]) == 2
    assert "servos.calibration_file" in capsys.readouterr().err


def test_real_servos_without_a_tendon_calibration_are_a_config_error() -> None:
    with pytest.raises(ConfigError, match=r"servos\.calibration_file.*calibrate-tendons"):
        parse_config({"servos": {"driver": "dynamixel", "port": "/dev/ttyUSB0"}})


def test_an_unreadable_tendon_calibration_is_named(tmp_path) -> None:
    bad = tmp_path / "tendons.json"
    bad.write_text("{ not json")
    cfg = parse_config({"servos": {"calibration_file": str(bad)}})
    with pytest.raises(StartupError, match=r"servos\.calibration_file: cannot read"):
        tendon_mapping_from_config(cfg)


def test_a_calibration_for_other_servos_is_refused(tmp_path) -> None:
    cfg_path = write_config(tmp_path, 'driver = "emulated"\ncalibration_file = "t.json"')
    assert main(["calibrate-tendons", "--config", str(cfg_path)]) == 0
    other = parse_config({"servos": {"ids": [5, 6, 7, 8],
                                     "calibration_file": str(tmp_path / "t.json")}})
    with pytest.raises(StartupError, match="recalibrate"):
        tendon_mapping_from_config(other)
