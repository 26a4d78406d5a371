"""A config written back: its effective values, a copy with some keys changed, TOML text.

Used by ``check-config`` (the effective values), the run record, the parameters a GCS sets
(:func:`with_values`, checked as a file is) and the emulated rig's generated configs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from continuum_payload.schema import ConfigError
from payload_app.config_parse import parse_config
from payload_app.config_sections import SECTIONS, Config


def effective_mapping(cfg: Config) -> dict[str, dict[str, Any]]:
    """The effective values, section by section, with user-facing key names."""
    out: dict[str, dict[str, Any]] = {"arm": cfg.arm.to_mapping()}
    for name in SECTIONS:
        sec = getattr(cfg, name)
        out[name] = {f.name: getattr(sec, f.name) for f in dataclasses.fields(sec)}
    return out


def with_values(cfg: Config, values: Mapping[str, Any]) -> Config:
    """``cfg`` with ``{"section.key": value}`` (config terms, e.g. a parameter's
    :meth:`~mavlink_bridge.params.ParamSpec.to_config`) in place, checked as a config file is
    (:class:`ConfigError`, with the cross-key rules)."""
    data = effective_mapping(cfg)
    for key, value in values.items():
        section, _, name = key.partition(".")
        if section not in data or not name:
            raise ConfigError(key, f"no config key {key!r}")
        data[section][name] = value
    return parse_config(data)


def to_toml(mapping: Mapping[str, Mapping[str, Any]]) -> str:
    """Render a two-level mapping as TOML (values: str, bool, int, float, tuples of these)."""
    lines: list[str] = []
    for section, values in mapping.items():
        if lines:
            lines.append("")
        lines.append(f"[{section}]")
        for key, value in values.items():
            lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        escaped = value.replace("\\", "\\\\").replace('"', '\\"')
        return f'"{escaped}"'
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot render {value!r} as TOML")
