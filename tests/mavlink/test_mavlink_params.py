"""Parameter table, persistence and the PARAM protocol over UDP loopback."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavlink_bridge.params import (
    ParamRangeError,
    ParamStore,
    ParamType,
    UnknownParamError,
    write_param_file,
)
from payload_app.config import PARAM_TABLE
from testsupport.peer import m

from .conftest import make_bridge


def name_of(msg) -> str:
    return msg.param_id


# --- table and store (pure / files) -------------------------------------------------------
def test_table_names_fit_sixteen_characters_and_are_unique() -> None:
    names = [s.name for s in PARAM_TABLE]
    assert len(names) == len(set(names))
    assert all(0 < len(n) <= 16 and n.isascii() and n.upper() == n for n in names)
    assert all("." in s.config_key for s in PARAM_TABLE)


@settings(max_examples=50, deadline=None)
@given(value=st.floats(allow_nan=True, allow_infinity=True))
def test_set_accepts_exactly_finite_values_in_range(value: float) -> None:
    store = ParamStore(PARAM_TABLE)
    spec = store.spec("EST_CONT_THR")
    if math.isfinite(value) and spec.minimum <= value <= spec.maximum:
        assert store.set("EST_CONT_THR", value) == value
    else:
        with pytest.raises(ParamRangeError):
            store.set("EST_CONT_THR", value)
        assert store.get("EST_CONT_THR") == spec.default


def test_integer_parameter_refuses_fractions_and_maps_to_config_choice() -> None:
    store = ParamStore(PARAM_TABLE, config_values={"estimator.kind": "observer"})
    assert store.get("EST_KIND") == 2.0
    with pytest.raises(ParamRangeError):
        store.set("EST_KIND", 1.5)
    store.set("EST_KIND", 1)
    assert store.config_overrides()["estimator.kind"] == "directional"


def test_unknown_parameter_name_is_a_specific_error() -> None:
    with pytest.raises(UnknownParamError, match="NOPE"):
        ParamStore(PARAM_TABLE).set("NOPE", 1.0)


def test_bad_config_value_names_the_config_key() -> None:
    with pytest.raises(ParamRangeError, match=r"estimator\.contact_threshold_n"):
        ParamStore(PARAM_TABLE, config_values={"estimator.contact_threshold_n": -1.0})


def test_persisted_values_override_config_after_reload(tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    store = ParamStore(PARAM_TABLE, path=path, config_values={"perch.timeout_s": 20.0})
    store.set("PERCH_TIMEOUT", 42.0)
    again = ParamStore(PARAM_TABLE, path=path, config_values={"perch.timeout_s": 20.0})
    assert again.get("PERCH_TIMEOUT") == 42.0
    assert list(tmp_path.iterdir()) == [path]  # no temp file left behind


def test_corrupt_param_file_is_reported_and_config_is_used(tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    path.write_text('{"format": 1, "params": {"PERCH_TIM')  # a torn write
    store = ParamStore(PARAM_TABLE, path=path, config_values={"perch.timeout_s": 20.0})
    assert store.get("PERCH_TIMEOUT") == 20.0
    assert any("cannot read parameter file" in w for w in store.warnings)


def test_out_of_range_persisted_value_is_ignored_with_a_warning(tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    write_param_file(path, {"EST_CONT_THR": 1e9, "GONE": 1.0})
    store = ParamStore(PARAM_TABLE, path=path)
    assert store.get("EST_CONT_THR") == store.spec("EST_CONT_THR").default
    assert len(store.warnings) == 2


def test_atomic_write_keeps_old_file_when_the_write_fails(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "params.json"
    write_param_file(path, {"EST_CONT_THR": 1.0})

    def fail(*_a, **_k):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr("continuum_payload.atomic_file.os.fsync", fail)
    with pytest.raises(OSError):
        write_param_file(path, {"EST_CONT_THR": 2.0})
    assert json.loads(path.read_text())["params"] == {"EST_CONT_THR": 1.0}
    assert list(tmp_path.iterdir()) == [path]


# --- PARAM protocol over UDP --------------------------------------------------------------
def test_a_value_is_readable_only_once_it_is_on_disk(tmp_path: Path, monkeypatch) -> None:
    # MAVProxy interop read PERCH_TIMEOUT = 44 from the store, then 60 from the file: the
    # store published the value before the (slow, fsynced) write had renamed the file
    path = tmp_path / "params.json"
    store = ParamStore(PARAM_TABLE, path=path)
    seen_during_write: list[float] = []
    import mavlink_bridge.params as params_module
    real = params_module.write_param_file

    def slow_write(p: Path, values) -> None:
        seen_during_write.append(store.get("PERCH_TIMEOUT"))
        real(p, values)
    monkeypatch.setattr(params_module, "write_param_file", slow_write)
    store.set("PERCH_TIMEOUT", 44.0)
    assert seen_during_write == [60.0]
    again = ParamStore(PARAM_TABLE, path=path)
    assert again.get("PERCH_TIMEOUT") == store.get("PERCH_TIMEOUT") == 44.0


def test_a_set_whose_write_fails_keeps_the_old_value(tmp_path: Path, monkeypatch) -> None:
    store = ParamStore(PARAM_TABLE, path=tmp_path / "params.json")

    def fail(*_a, **_k):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr("continuum_payload.atomic_file.os.fsync", fail)
    with pytest.raises(OSError):
        store.set("PERCH_TIMEOUT", 44.0)
    assert store.get("PERCH_TIMEOUT") == 60.0


def test_request_list_sends_every_parameter_with_count_and_index(bridge, gcs) -> None:
    gcs.send(m.MAVLink_param_request_list_message(1, 191))
    got = gcs.collect(0.5, {"PARAM_VALUE"})
    assert [name_of(v) for v in got] == [s.name for s in PARAM_TABLE]
    assert [v.param_index for v in got] == list(range(len(PARAM_TABLE)))
    assert all(v.param_count == len(PARAM_TABLE) for v in got)


def test_request_read_by_name_and_by_index(bridge, gcs) -> None:
    gcs.send(m.MAVLink_param_request_read_message(1, 191, b"EST_CONT_THR", -1))
    by_name = gcs.wait_type("PARAM_VALUE")
    assert (name_of(by_name), by_name.param_type) == ("EST_CONT_THR", ParamType.REAL32)
    gcs.send(m.MAVLink_param_request_read_message(1, 191, b"", 0))
    assert name_of(gcs.wait_type("PARAM_VALUE")) == PARAM_TABLE[0].name


def test_set_persists_notifies_the_app_and_answers_the_new_value(bridge, gcs, handler,
                                                                 tmp_path: Path) -> None:
    gcs.send(m.MAVLink_param_set_message(1, 191, b"PERCH_TIMEOUT", 12.5, ParamType.REAL32))
    value = gcs.wait_type("PARAM_VALUE")
    assert (name_of(value), value.param_value) == ("PERCH_TIMEOUT", 12.5)
    assert handler.params == [("PERCH_TIMEOUT", 12.5)]
    assert ParamStore(PARAM_TABLE, path=tmp_path / "params.json").get("PERCH_TIMEOUT") == 12.5


def test_rejected_set_answers_the_kept_value(bridge, gcs, handler) -> None:
    gcs.send(m.MAVLink_param_set_message(1, 191, b"EST_CONT_THR", 1e6, ParamType.REAL32))
    value = gcs.wait_type("PARAM_VALUE")
    assert value.param_value == pytest.approx(0.3)
    assert handler.params == []


def test_set_refused_by_the_app_answers_the_kept_value(bridge, gcs, handler) -> None:
    handler.refuse_params.add("PERCH_TIMEOUT")
    gcs.send(m.MAVLink_param_set_message(1, 191, b"PERCH_TIMEOUT", 5.0, ParamType.REAL32))
    assert gcs.wait_type("PARAM_VALUE").param_value == 60.0
    assert bridge.params.get("PERCH_TIMEOUT") == 60.0


def test_int32_parameter_travels_bytewise(bridge, gcs) -> None:
    raw = struct.unpack("<f", struct.pack("<i", 2))[0]
    gcs.send(m.MAVLink_param_set_message(1, 191, b"EST_KIND", raw, ParamType.INT32))
    value = gcs.wait_type("PARAM_VALUE")
    assert value.param_type == ParamType.INT32
    assert struct.unpack("<i", struct.pack("<f", value.param_value))[0] == 2
    assert bridge.params.get("EST_KIND") == 2.0


def test_telemetry_rate_parameter_changes_the_stream_at_once(bridge, gcs) -> None:
    gcs.send(m.MAVLink_param_set_message(1, 191, b"TEL_FORCE_HZ", 0.0, ParamType.REAL32))
    gcs.wait_type("PARAM_VALUE")
    assert gcs.collect(0.4, {"DEBUG_VECT"}) == []


def test_set_for_another_component_is_ignored(bridge, gcs) -> None:
    gcs.send(m.MAVLink_param_set_message(1, 1, b"PERCH_TIMEOUT", 5.0, ParamType.REAL32))
    assert gcs.collect(0.3, {"PARAM_VALUE"}) == []
    assert bridge.params.get("PERCH_TIMEOUT") == 60.0


def test_params_reload_into_a_new_bridge(gcs, handler, tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    for value in (7.0, 8.0):
        b = make_bridge(gcs, handler, tmp_path, params=ParamStore(PARAM_TABLE, path=path))
        b.start()
        try:
            gcs.wait_type("HEARTBEAT")
            gcs.send(m.MAVLink_param_request_read_message(1, 191, b"PERCH_TIMEOUT", -1))
            before = gcs.wait_type("PARAM_VALUE").param_value
            gcs.send(m.MAVLink_param_set_message(1, 191, b"PERCH_TIMEOUT", value,
                                                 ParamType.REAL32))
            gcs.wait_type("PARAM_VALUE")
        finally:
            b.stop()
    assert before == 7.0
