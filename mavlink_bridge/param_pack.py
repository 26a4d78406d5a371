"""``@PARAM/param.pck``: every parameter in one packed file, as ArduPilot serves it over FTP and
MAVProxy (``param fetch``), Mission Planner and MAVSDK read it.

Layout (little-endian): header ``magic, num_params, total_params`` (3 × uint16; magic 0x671B,
or 0x671C when defaults are included), then one entry per parameter in PARAM_VALUE index order:

- byte 0: value type in the low nibble (1 int8, 2 int16, 3 int32, 4 float), flags in the high
  nibble (bit 0: a default value follows the value; only in a with-defaults file, and only when
  the default differs from the value);
- byte 1: ``(len(suffix) - 1) << 4 | common``: the name is the first ``common`` (≤ 15)
  characters of the previous name followed by the ``suffix`` (1..16 characters);
- the suffix, the value, then the default if flagged.
Zero bytes between entries are padding (a reader skips them); we write none.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass
from enum import IntEnum

from continuum_payload.errors import PayloadOperationError
from mavlink_bridge.params import ParamError, ParamStore, ParamType


class ParamPackError(ParamError, PayloadOperationError):
    """Entries param.pck cannot hold (more than 65535, a name of 0 or too many characters)."""


PCK_MAGIC = 0x671B
PCK_MAGIC_WITH_DEFAULTS = 0x671C
MAX_COMMON = 15
MAX_SUFFIX = 16


class PckType(IntEnum):
    INT8 = 1
    INT16 = 2
    INT32 = 3
    FLOAT = 4


_FORMAT = {PckType.INT8: "<b", PckType.INT16: "<h", PckType.INT32: "<i", PckType.FLOAT: "<f"}
_PCK_TYPE = {ParamType.INT32: PckType.INT32, ParamType.REAL32: PckType.FLOAT}


@dataclass(frozen=True, slots=True)
class PckEntry:
    name: str
    type: PckType
    value: float
    default: float


def _common_prefix(a: str, b: str) -> int:
    n = 0
    for x, y in zip(a, b, strict=False):
        if x != y:
            break
        n += 1
    return n


def _pack_value(ptype: PckType, value: float) -> bytes:
    return struct.pack(_FORMAT[ptype], value if ptype is PckType.FLOAT else int(value))


def encode_param_pck(entries: Iterable[PckEntry], with_defaults: bool,
                     total: int | None = None) -> bytes:
    """The packed file of ``entries`` (in that order); ``total`` = how many parameters there
    are in all, when ``entries`` is a slice (default: the entries)."""
    items = list(entries)
    total = len(items) if total is None else total
    if not len(items) <= total <= 0xFFFF:
        raise ParamPackError("param.pck holds at most 65535 parameters, and no more than the total")
    magic = PCK_MAGIC_WITH_DEFAULTS if with_defaults else PCK_MAGIC
    out = bytearray(struct.pack("<HHH", magic, len(items), total))
    previous = ""
    for entry in items:
        name = entry.name.encode("ascii")
        if not 1 <= len(name) <= MAX_SUFFIX:
            raise ParamPackError(
                f"parameter name {entry.name!r} must be 1..{MAX_SUFFIX} characters")
        # the suffix keeps at least one character (a name that is a prefix of the previous one)
        common = min(_common_prefix(entry.name, previous), MAX_COMMON, len(name) - 1)
        suffix = name[common:]
        has_default = with_defaults and entry.default != entry.value
        out.append(int(entry.type) | (0x10 if has_default else 0))
        out.append((len(suffix) - 1) << 4 | common)
        out += suffix + _pack_value(entry.type, entry.value)
        if has_default:
            out += _pack_value(entry.type, entry.default)
        previous = entry.name
    return bytes(out)


def param_pck(store: ParamStore, with_defaults: bool = False, start: int = 0,
              count: int | None = None) -> bytes:
    """The store's values now (defaults: the parameter table's), from index ``start``, at most
    ``count`` of them (ArduPilot's ``?start=&count=``; the header's total stays the table's)."""
    table = store.table[start:] if count is None else store.table[start:start + count]
    return encode_param_pck(
        (PckEntry(s.name, _PCK_TYPE[s.type], store.get(s.name), s.default) for s in table),
        with_defaults, total=len(store.table),
    )
