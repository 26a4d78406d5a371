"""Every MAVLink parameter mirrors a config key, with exactly that key's range and default: the
config parser is the oracle (what it accepts at and just beyond each bound), not the schema
metadata the table is built from."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from arm import ArmParams
from arm.errors import InvalidParameterError
from continuum_payload.schema import ConfigError, KeyRange, KeySchema, parse_section
from mavlink_bridge.params import PARAM_DEFS, ParamSpec, param_table
from payload_app.config import PARAM_TABLE, SECTIONS, effective_mapping, parse_config

README = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")


def _config_accepts(key: str, value: float) -> bool:
    """Does the config parser take ``value`` for ``key`` (on its own, no cross-checks)?"""
    section, _, name = key.partition(".")
    try:
        if section == "arm":
            ArmParams.from_mapping({name: value})
        else:
            parse_section(section, SECTIONS[section], {name: value})
    except (ConfigError, InvalidParameterError):
        return False
    return True


def _param_accepts(spec: ParamSpec, value: float) -> bool:
    try:
        spec.check(value)
    except ValueError:
        return False
    return True


def _probes(spec: ParamSpec) -> list[float]:
    lo, hi = spec.minimum, spec.maximum
    step = max(abs(lo), abs(hi), 1.0) * 1e-6
    return [lo - step, lo, lo + step, (lo + hi) / 2, hi - step, hi, hi + step]


def test_the_table_declares_every_parameter_once() -> None:
    assert [s.name for s in PARAM_TABLE] == [d.name for d in PARAM_DEFS]


@pytest.mark.parametrize("spec", [s for s in PARAM_TABLE if not s.choices], ids=lambda s: s.name)
def test_a_numeric_parameter_has_exactly_its_config_keys_range(spec: ParamSpec) -> None:
    for value in _probes(spec):
        assert _param_accepts(spec, value) == _config_accepts(spec.config_key, value), (
            f"{spec.name} and {spec.config_key} disagree on {value!r}")
    assert not _config_accepts(spec.config_key, math.nextafter(spec.minimum, -math.inf))
    assert not _config_accepts(spec.config_key, math.nextafter(spec.maximum, math.inf))


@pytest.mark.parametrize("spec", [s for s in PARAM_TABLE if s.choices], ids=lambda s: s.name)
def test_an_enum_parameter_has_exactly_its_config_keys_choices(spec: ParamSpec) -> None:
    section, _, name = spec.config_key.partition(".")
    for i, choice in enumerate(spec.choices):
        assert spec.check(float(i)) == i
        parse_section(section, SECTIONS[section], {name: choice})
    with pytest.raises(ConfigError, match="must be one of") as err:
        parse_section(section, SECTIONS[section], {name: "not-a-choice"})
    accepted = re.findall(r"'([^']+)'", str(err.value).split("got")[0])
    assert sorted(accepted) == sorted(spec.choices)
    assert spec.maximum == len(spec.choices) - 1 and spec.minimum == 0


@pytest.mark.parametrize("spec", PARAM_TABLE, ids=lambda s: s.name)
def test_a_parameters_default_is_its_config_keys_default(spec: ParamSpec) -> None:
    section, _, name = spec.config_key.partition(".")
    assert effective_mapping(parse_config({}))[section][name] == spec.to_config(spec.default)


def test_a_schema_whose_choices_differ_from_the_wire_encoding_is_refused() -> None:
    def schema(key: str) -> KeySchema:
        return KeySchema(KeyRange(), "paper", ("paper", "observer"))

    with pytest.raises(ValueError, match="EST_KIND"):
        param_table(schema, tuple(d for d in PARAM_DEFS if d.name == "EST_KIND"))


def test_the_readme_parameter_table_shows_the_derived_ranges_and_defaults() -> None:
    for spec in PARAM_TABLE:
        row = next((line for line in README.splitlines() if line.startswith(f"| `{spec.name}` |")),
                   None)
        assert row is not None, spec.name
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[1] == f"`{spec.config_key}`", spec.name
        assert cells[4] == spec.range.text(), (spec.name, cells[4])
        assert cells[5] == f"{spec.default:g}", (spec.name, cells[5])
