"""The config schema: defaults, validation naming the key, effective-value rendering."""

from __future__ import annotations

import argparse
import math
import tomllib
from pathlib import Path

import pytest

from payload_app import cmd_check_config
from payload_app.config import (
    Config,
    ConfigError,
    effective_mapping,
    load_config,
    parse_config,
    to_toml,
)

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


def test_an_empty_file_gives_the_documented_defaults(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, ""))
    assert cfg.servos.driver == "emulated"
    assert cfg.mavlink.component_id == 191
    assert cfg.mavlink.system_id == "auto"
    assert cfg.arm.length_m == pytest.approx(0.222)


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.toml")), ids=lambda p: p.name)
def test_every_example_config_is_valid(path: Path) -> None:
    assert isinstance(load_config(path), Config)


def test_the_arm_section_goes_through_the_model_parameters() -> None:
    cfg = parse_config({"arm": {"theta_max_deg": 85.0, "length_m": 0.3}})
    assert cfg.arm.theta_max_rad == pytest.approx(math.radians(85.0))
    assert cfg.arm.length_m == 0.3


def test_an_unknown_section_is_named() -> None:
    with pytest.raises(ConfigError) as e:
        parse_config({"servo": {}})
    assert e.value.key == "servo"
    assert "unknown section" in str(e.value)


def test_an_unknown_key_is_named_with_the_accepted_keys() -> None:
    with pytest.raises(ConfigError) as e:
        parse_config({"servos": {"bauds": 57600}})
    assert e.value.key == "servos.bauds"
    assert "baud" in str(e.value)


def test_a_wrong_type_is_named_with_the_expected_type() -> None:
    with pytest.raises(ConfigError) as e:
        parse_config({"servos": {"baud": "fast"}})
    assert e.value.key == "servos.baud"
    assert "integer" in str(e.value)


def test_a_boolean_is_not_accepted_as_a_number() -> None:
    with pytest.raises(ConfigError) as e:
        parse_config({"perch": {"move_time_s": True}})
    assert e.value.key == "perch.move_time_s"


def test_an_out_of_range_value_is_named_with_the_bound() -> None:
    with pytest.raises(ConfigError) as e:
        parse_config({"mavlink": {"component_id": 300}})
    assert e.value.key == "mavlink.component_id"
    assert "at most 255" in str(e.value)


def test_a_bad_choice_lists_the_choices() -> None:
    with pytest.raises(ConfigError) as e:
        parse_config({"imu": {"driver": "bno055"}})
    assert e.value.key == "imu.driver"
    assert "'bno08x-rvc'" in str(e.value)


def test_system_id_accepts_auto_or_an_id_in_range() -> None:
    assert parse_config({"mavlink": {"system_id": 7}}).mavlink.system_id == 7
    with pytest.raises(ConfigError) as e:
        parse_config({"mavlink": {"system_id": 0}})
    assert e.value.key == "mavlink.system_id"


def test_a_bad_array_element_is_named_with_its_index() -> None:
    with pytest.raises(ConfigError) as e:
        parse_config({"servos": {"ids": [1, 2, "3", 4]}})
    assert e.value.key == "servos.ids[2]"


def test_servo_ids_must_match_the_number_of_tendons() -> None:
    with pytest.raises(ConfigError) as e:
        parse_config({"servos": {"ids": [1, 2, 3]}})
    assert e.value.key == "servos.ids"
    assert "n_tendons" in str(e.value)


def test_a_dynamixel_bus_needs_a_port() -> None:
    with pytest.raises(ConfigError) as e:
        parse_config({"servos": {"driver": "dynamixel"}})
    assert e.value.key == "servos.port"


def test_a_bad_arm_value_names_the_arm_key() -> None:
    with pytest.raises(ConfigError) as e:
        parse_config({"arm": {"length_m": -1.0}})
    assert e.value.key == "arm.length_m"


def test_an_unknown_arm_key_is_named() -> None:
    with pytest.raises(ConfigError) as e:
        parse_config({"arm": {"lenght_m": 0.2}})
    assert e.value.key == "arm.lenght_m"


def test_perch_angles_beyond_theta_max_are_refused() -> None:
    with pytest.raises(ConfigError) as e:
        parse_config({"arm": {"theta_max_deg": 60.0}, "perch": {"grip_theta_deg": 80.0}})
    assert e.value.key == "perch.grip_theta_deg"


def test_a_malformed_commander_is_named() -> None:
    with pytest.raises(ConfigError) as e:
        parse_config({"mavlink": {"allowed_commanders": ["255-190"]}})
    assert e.value.key == "mavlink.allowed_commanders[0]"


def test_a_commander_entry_means_the_same_to_the_config_check_and_the_bridge() -> None:
    """One parser (the bridge's) for the config check and the service: "255:*" is any
    component of system 255, like "255"; what the check refuses the bridge never sees."""
    from mavlink_bridge.security import Commander

    cfg = parse_config({"mavlink": {"allowed_commanders": ["255:*", "255", "1:190"]}})
    parsed = [Commander.parse(c) for c in cfg.mavlink.allowed_commanders]
    assert parsed == [Commander(255, 0), Commander(255, 0), Commander(1, 190)]
    assert parsed[0].matches((255, 17)) and not parsed[2].matches((1, 191))
    for bad in ("0:1", "255:256", "1:2:3", "a:*"):
        with pytest.raises(ConfigError) as e:
            parse_config({"mavlink": {"allowed_commanders": ["1", bad]}})
        assert e.value.key == "mavlink.allowed_commanders[1]"


def test_a_missing_signing_key_file_is_named(tmp_path: Path) -> None:
    p = write(tmp_path, '[mavlink]\nsigning_key_file = "nope.key"\n')
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert e.value.key == "mavlink.signing_key_file"


def test_relative_paths_resolve_against_the_config_file(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, '[log]\ndirectory = "mylogs"\n'))
    assert Path(cfg.log.directory) == tmp_path / "mylogs"


def test_invalid_toml_is_reported_as_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(write(tmp_path, "[servos\n"))


def test_the_effective_values_render_as_toml_that_loads_back_identically(
    tmp_path: Path,
) -> None:
    cfg = load_config(CONFIGS / "raspberry-pi.toml")
    text = to_toml(effective_mapping(cfg))
    again = parse_config(tomllib.loads(text))
    assert effective_mapping(again) == effective_mapping(cfg)


def test_check_config_prints_effective_values_and_exits_0(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code = cmd_check_config.run(argparse.Namespace(file=str(write(tmp_path, ""))))
    out = capsys.readouterr().out
    assert code == 0
    assert "component_id = 191" in out


def test_check_config_exits_2_naming_the_key(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    p = write(tmp_path, "[perch]\nmove_time_s = -3\n")
    code = cmd_check_config.run(argparse.Namespace(file=str(p)))
    assert code == 2
    assert "perch.move_time_s" in capsys.readouterr().err
