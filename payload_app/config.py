"""The service's TOML config: one schema, validated up front.

Every section is a frozen dataclass whose fields are the user-facing keys, each with a
default and its unit in its name. :func:`load_config` parses a file, :func:`parse_config` a
mapping; both raise :class:`ConfigError` naming the offending key (``section.key``) and what is
wrong with it, so the CLI can exit with code 2 and a message the user can act on.

The ``[arm]`` section is parsed by :meth:`arm.ArmParams.from_mapping` (the model owns its keys)
and ``[imu]`` is :class:`estimation.imu.ImuConfig` (the IMU layer owns its keys); the other
sections are declared and parsed with :mod:`continuum_payload.schema`, whose
:class:`ConfigError` this module re-exports.

This module is what users import; where a change goes:

- :mod:`payload_app.config_sections` — a section's keys, defaults and ranges;
- :mod:`payload_app.config_checks` — rules between keys, and the warnings of ``check-config``;
- :mod:`payload_app.config_parse` — reading a file or a mapping, relative paths;
- :mod:`payload_app.config_render` — effective values, a copy with keys changed, TOML text;
- here — the MAVLink parameters that mirror config keys (:data:`PARAM_TABLE`).
"""

from __future__ import annotations

from arm import ArmParams
from arm.params import ARM_KEY_RANGES
from continuum_payload.schema import ConfigError, KeySchema, key_schema
from mavlink_bridge.params import ParamSpec, param_table
from payload_app.config_checks import config_warnings, read_signing_key
from payload_app.config_parse import load_config, parse_config
from payload_app.config_render import effective_mapping, to_toml, with_values
from payload_app.config_sections import (
    ALL_SECTIONS,
    SECTIONS,
    Config,
    EstimatorConfig,
    FailsafeConfig,
    LogConfig,
    MavlinkConfig,
    PerchConfig,
    RealtimeConfig,
    SafeAction,
    ServosConfig,
    SimConfig,
)

__all__ = [
    "ALL_SECTIONS", "PARAM_TABLE", "SECTIONS", "Config", "ConfigError", "EstimatorConfig",
    "FailsafeConfig", "LogConfig", "MavlinkConfig", "PerchConfig", "RealtimeConfig",
    "SafeAction", "ServosConfig", "SimConfig", "config_key_schema", "config_warnings",
    "effective_mapping", "load_config", "parse_config", "read_signing_key",
    "to_toml", "with_values",
]


def config_key_schema(key: str) -> KeySchema:
    """Range, default and choices of the config key ``"section.key"`` (KeyError if the schema
    does not declare them; of ``[arm]`` only the keys of :data:`arm.params.ARM_KEY_RANGES`)."""
    section, _, name = key.partition(".")
    if section == "arm":
        return KeySchema(ARM_KEY_RANGES[name], ArmParams().to_mapping()[name])
    return key_schema(SECTIONS[section], name)


#: The product's MAVLink parameters: each mirrors a config key and has its range and default.
PARAM_TABLE: tuple[ParamSpec, ...] = param_table(config_key_schema)
