"""Reading a config: a TOML file or a mapping into a validated :class:`Config`.

:func:`load_config` parses a file, :func:`parse_config` a mapping; both raise
:class:`ConfigError` naming the offending key (``section.key``) and what is wrong with it, so
the CLI can exit with code 2 and a message the user can act on. How a section is parsed is
:func:`continuum_payload.schema.parse_section` (``[arm]``: :meth:`arm.ArmParams.from_mapping`);
which relative paths are resolved against the file's folder is here.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from arm import ArmParams
from arm.errors import InvalidParameterError
from continuum_payload.schema import ConfigError, kind_of, parse_section
from payload_app.config_checks import check_cross_keys
from payload_app.config_sections import ALL_SECTIONS, SECTIONS, Config


def load_config(path: str | Path) -> Config:
    """Read and validate a TOML config file. Raises :class:`ConfigError`."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(str(p), f"cannot read the config file ({exc.strerror})") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(str(p), "the config file is not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), f"not valid TOML: {exc}") from None
    return parse_config(data, source=str(p), base_dir=p.parent)


def parse_config(
    data: Mapping[str, Any], *, source: str | None = None, base_dir: Path | None = None
) -> Config:
    """Validate a mapping shaped like the TOML file. Raises :class:`ConfigError`.

    Relative paths (``log.directory``, ``imu.replay_file``, ``mavlink.signing_key_file``) are
    resolved against ``base_dir`` (the config file's directory) when given.
    """
    for name, value in data.items():
        if name not in ALL_SECTIONS:
            raise ConfigError(
                name, f"unknown section [{name}]; expected one of {', '.join(ALL_SECTIONS)}"
            )
        if not isinstance(value, Mapping):
            raise ConfigError(name, f"must be a table [{name}], got {kind_of(value)}")
    try:
        arm = ArmParams.from_mapping(data.get("arm", {}), where="arm")
    except InvalidParameterError as exc:
        raise ConfigError(_arm_key(str(exc)), str(exc)) from None
    sections = {
        name: parse_section(name, cls, data.get(name, {})) for name, cls in SECTIONS.items()
    }
    if base_dir is not None:
        sections["servos"] = dataclasses.replace(
            sections["servos"],
            calibration_file=_resolve(base_dir, sections["servos"].calibration_file),
        )
        sections["log"] = dataclasses.replace(
            sections["log"], directory=_resolve(base_dir, sections["log"].directory)
        )
        sections["imu"] = dataclasses.replace(
            sections["imu"], replay_file=_resolve(base_dir, sections["imu"].replay_file),
            calibration_file=_resolve(base_dir, sections["imu"].calibration_file),
        )
        sections["mavlink"] = dataclasses.replace(
            sections["mavlink"],
            signing_key_file=_resolve(base_dir, sections["mavlink"].signing_key_file),
            param_file=_resolve(base_dir, sections["mavlink"].param_file),
        )
    cfg = Config(arm=arm, source=source, **sections)
    check_cross_keys(cfg)
    return cfg


def _resolve(base: Path, value: str) -> str:
    if not value:
        return value
    p = Path(value).expanduser()
    return str(p if p.is_absolute() else (base / p))


def _arm_key(message: str) -> str:
    for token in message.replace("[", " ").replace("]", " ").replace(":", " ").split():
        if token.startswith("arm.") and len(token) > 4:
            return token.rstrip(";,")
    for name in ArmParams.__dataclass_fields__:
        if name in message:
            key = {"theta_max_rad": "theta_max_deg", "tendon_phase_rad": "tendon_phase_deg"}
            return "arm." + key.get(name, name)
    return "arm"
