"""``@PARAM/param.pck`` as the tools that read it decode it: pymavlink's mavftp decoder (and
MAVProxy's own, where MAVProxy is installed)."""

from __future__ import annotations

import importlib.util
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.mavftp import MAVFTP

from mavlink_bridge.param_pack import (
    PCK_MAGIC,
    PCK_MAGIC_WITH_DEFAULTS,
    PckEntry,
    PckType,
    encode_param_pck,
    param_pck,
)
from mavlink_bridge.params import ParamStore
from payload_app.config import PARAM_TABLE


def decoders() -> list[Callable[[bytes], Any]]:
    out: list[Callable[[bytes], Any]] = [MAVFTP.ftp_param_decode]
    if importlib.util.find_spec("MAVProxy") is not None:
        from MAVProxy.modules.lib import param_ftp
        out.append(param_ftp.ftp_param_decode)
    return out


def as_dict(rows: list[tuple[bytes, float, int]]) -> dict[str, float]:
    return {name.decode("ascii"): value for name, value, _ in rows}


@pytest.mark.parametrize("decode", decoders())
def test_every_parameter_decodes_with_its_live_value(tmp_path: Path,
                                                     decode: Callable[[bytes], Any]) -> None:
    store = ParamStore(PARAM_TABLE, path=tmp_path / "p.json")
    store.set("PERCH_TIMEOUT", 45.0)
    store.set("EST_KIND", 2)
    data = decode(param_pck(store))
    assert data is not None and data.defaults is None
    values = as_dict(data.params)
    assert list(values) == [s.name for s in store.table]  # PARAM_VALUE index order
    for spec in store.table:
        assert values[spec.name] == pytest.approx(store.get(spec.name), rel=1e-6)
    types = {n.decode(): t for n, _, t in data.params}
    assert types["EST_KIND"] == PckType.INT32 and types["PERCH_TIMEOUT"] == PckType.FLOAT


@pytest.mark.parametrize("decode", decoders())
def test_with_defaults_carries_the_table_default_of_every_parameter(
        tmp_path: Path, decode: Callable[[bytes], Any]) -> None:
    store = ParamStore(PARAM_TABLE, path=tmp_path / "p.json")
    store.set("LINK_TIMEOUT", 5.0)
    raw = param_pck(store, with_defaults=True)
    assert struct.unpack_from("<H", raw)[0] == PCK_MAGIC_WITH_DEFAULTS
    data = decode(raw)
    defaults = as_dict(data.defaults)
    assert defaults == pytest.approx({s.name: s.default for s in store.table}, rel=1e-6)
    assert as_dict(data.params)["LINK_TIMEOUT"] == 5.0


def test_header_counts_every_parameter() -> None:
    raw = param_pck(ParamStore(PARAM_TABLE))
    assert struct.unpack_from("<HHH", raw) == (PCK_MAGIC, 16, 16)


def test_start_and_count_give_a_slice_with_the_full_total() -> None:
    store = ParamStore(PARAM_TABLE)
    raw = param_pck(store, start=3, count=4)
    assert struct.unpack_from("<HHH", raw) == (PCK_MAGIC, 4, 16)
    # pymavlink's decoder wants every parameter: read the slice by hand via a full header
    full = struct.pack("<HHH", PCK_MAGIC, 4, 4) + raw[6:]
    names = [n.decode() for n, _, _ in MAVFTP.ftp_param_decode(full).params]
    assert names == [s.name for s in store.table[3:7]]
    assert struct.unpack_from("<HHH", param_pck(store, start=20)) == (PCK_MAGIC, 0, 16)


def test_a_name_that_is_a_prefix_of_the_previous_keeps_one_character_of_its_own() -> None:
    entries = [PckEntry("ABCDE", PckType.FLOAT, 1.0, 1.0), PckEntry("ABC", PckType.INT32, 2, 2)]
    data = MAVFTP.ftp_param_decode(encode_param_pck(entries, with_defaults=False))
    assert as_dict(data.params) == {"ABCDE": 1.0, "ABC": 2}


def test_a_name_longer_than_sixteen_characters_is_refused() -> None:
    with pytest.raises(ValueError, match=r"1\.\.16"):
        encode_param_pck([PckEntry("X" * 17, PckType.FLOAT, 0.0, 0.0)], with_defaults=False)


names = st.text(alphabet="ABCDEFGHIJKLMNOPQRSTUVWXYZ_0123456789", min_size=1, max_size=16)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(st.lists(st.tuples(names, st.booleans(), st.integers(-2**31, 2**31 - 1),
                          st.integers(-2**31, 2**31 - 1)), max_size=40), st.booleans())
def test_any_table_round_trips_through_pymavlinks_decoder(
        rows: list[tuple[str, bool, int, int]], with_defaults: bool) -> None:
    entries = []
    for name, is_int, value, default in rows:
        if is_int:
            entries.append(PckEntry(name, PckType.INT32, value, default))
        else:  # float32-exact values: 24-bit integers over a power of two
            entries.append(PckEntry(name, PckType.FLOAT, (value >> 8) / 1024.0,
                                    (default >> 8) / 1024.0))
    data = MAVFTP.ftp_param_decode(encode_param_pck(entries, with_defaults))
    if not entries:
        assert data is None or data.params == []
        return
    assert [n.decode() for n, _, _ in data.params] == [e.name for e in entries]
    assert [v for _, v, _ in data.params] == [e.value for e in entries]
    if with_defaults:
        assert [v for _, v, _ in data.defaults] == [e.default for e in entries]
