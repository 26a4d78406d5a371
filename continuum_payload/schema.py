"""The config schema's building blocks: sections are frozen dataclasses whose fields are the
user-facing keys, each with its default, its type and (for numbers) its range in the field's
metadata; :func:`parse_section` validates a TOML table against such a class.

Every package that owns a config section declares it with :func:`setting` (``[imu]`` is
:class:`estimation.imu.ImuConfig`, the others are in :mod:`payload_app.config`), and whatever
mirrors a key (a MAVLink parameter) reads its range, default and choices with
:func:`key_schema`, so a default or a limit is written once.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from continuum_payload.errors import PayloadInitError


class ConfigError(PayloadInitError, ValueError):
    """The config is unreadable, has an unknown key, a wrong type or an out-of-range value.

    ``key`` is the dotted key (``"servos.baud"``) or the section name; the message says what
    to fix.
    """

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key


@dataclass(frozen=True, slots=True)
class KeyRange:
    """A numeric key's accepted values: ``lo ≤ v ≤ hi`` (``lo < v`` if ``lo_open``); a None
    bound is no bound."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False

    def check(self, where: str, value: float, error: type[ConfigError] = ConfigError) -> None:
        if self.contains(value):
            return
        if self.hi is not None and value > self.hi:
            raise error(where, f"must be at most {self.hi:g}, got {value:g}")
        bound = f"greater than {self.lo:g}" if self.lo_open else f"at least {self.lo:g}"
        raise error(where, f"must be {bound}, got {value:g}")

    def contains(self, value: float) -> bool:
        lo, hi = self.lo, self.hi
        return ((lo is None or (value > lo if self.lo_open else value >= lo))
                and (hi is None or value <= hi))

    def text(self) -> str:
        """``[0.01, 20]``, ``(0, 120]``, ``≥ 1``: the range as the README writes it."""
        lo = "" if self.lo is None else f"{self.lo:g}"
        hi = "" if self.hi is None else f"{self.hi:g}"
        if self.lo is None:
            return f"≤ {hi}" if hi else ""
        if self.hi is None:
            return f"> {lo}" if self.lo_open else f"≥ {lo}"
        return f"{'(' if self.lo_open else '['}{lo}, {hi}]"


RANGE_KEY = "range"


def value_range(lo: float | None = None, hi: float | None = None, *,
                lo_open: bool = False) -> dict[str, Any]:
    """Field metadata for a numeric range (inclusive unless ``lo_open``)."""
    return {RANGE_KEY: KeyRange(lo, hi, lo_open)}


def setting(default: Any, lo: float | None = None, hi: float | None = None, *,
            lo_open: bool = False, **extra: Any) -> Any:
    """A config key with its default and, for a number (or an array of numbers), its range."""
    return field(default=default, metadata={**value_range(lo, hi, lo_open=lo_open), **extra})


@dataclass(frozen=True, slots=True)
class KeySchema:
    """What the schema says about one key: its range, default and (``Literal``) choices."""

    range: KeyRange
    default: Any
    choices: tuple[Any, ...] = ()


def key_schema(cls: type, name: str) -> KeySchema:
    """The schema of key ``name`` of section class ``cls`` (KeyError if it has none)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                default = f.default
            elif f.default_factory is not dataclasses.MISSING:
                default = f.default_factory()
            else:
                break
            tp = typing.get_type_hints(cls)[name]
            choices = typing.get_args(tp) if typing.get_origin(tp) is Literal else ()
            return KeySchema(f.metadata.get(RANGE_KEY, KeyRange()), default, choices)
    raise KeyError(f"{cls.__name__} has no key {name!r} with a default")


def kind_of(value: object) -> str:
    """What a TOML value is, for a message: ``a string ('fast')``, ``an array``."""
    if isinstance(value, bool):
        return f"a boolean ({str(value).lower()})"
    if isinstance(value, int):
        return f"an integer ({value})"
    if isinstance(value, float):
        return f"a number ({value})"
    if isinstance(value, str):
        return f"a string ({value!r})"
    if isinstance(value, list | tuple):
        return "an array"
    if isinstance(value, Mapping):
        return "a table"
    return type(value).__name__


def parse_section(name: str, cls: type, section: Mapping[str, Any], *,
                  error: type[ConfigError] = ConfigError) -> Any:
    """An instance of the section class ``cls`` from the TOML table ``[name]``: every key
    known, of its type, in its range; missing keys take their defaults. Raises ``error``
    (a :class:`ConfigError`) naming ``name.key``."""
    hints = typing.get_type_hints(cls)
    fields_by_name = {f.name: f for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in section.items():
        where = f"{name}.{key}"
        if key not in fields_by_name:
            close = [k for k in fields_by_name if k.split("_")[0] == key.split("_")[0]]
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            raise error(
                where,
                f"unknown key{hint}; [{name}] accepts {', '.join(sorted(fields_by_name))}",
            )
        rng = fields_by_name[key].metadata.get(RANGE_KEY, KeyRange())
        kwargs[key] = _coerce(where, hints[key], value, rng, error)
    return cls(**kwargs)


def _coerce(where: str, tp: Any, value: Any, rng: KeyRange, error: type[ConfigError]) -> Any:
    origin = typing.get_origin(tp)
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices or isinstance(value, bool):
            raise error(
                where, f"must be one of {', '.join(repr(c) for c in choices)}, got {kind_of(value)}"
            )
        return value
    if origin in (typing.Union, types.UnionType):
        errors: list[str] = []
        for alt in typing.get_args(tp):
            try:
                return _coerce(where, alt, value, rng, error)
            except ConfigError as exc:
                errors.append(str(exc).split(": ", 1)[1])
        raise error(where, " or ".join(errors))
    if origin is tuple:
        (item_tp, _ellipsis) = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise error(where, f"must be an array, got {kind_of(value)}")
        return tuple(_coerce(f"{where}[{i}]", item_tp, item, rng, error)
                     for i, item in enumerate(value))
    if tp is bool:
        if not isinstance(value, bool):
            raise error(where, f"must be true or false, got {kind_of(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise error(where, f"must be an integer, got {kind_of(value)}")
        rng.check(where, value, error)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise error(where, f"must be a number, got {kind_of(value)}")
        if not math.isfinite(value):
            raise error(where, f"must be finite, got {value}")
        rng.check(where, float(value), error)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise error(where, f"must be a string, got {kind_of(value)}")
        return value
    raise error(where, f"has an unsupported type {tp!r}")  # schema bug, not user input
