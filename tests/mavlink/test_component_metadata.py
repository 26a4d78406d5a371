"""The component metadata files: valid against the MAVLink project's schemas (fetched into
tests/data, see its SOURCE.md), made from the parameter table, with matching CRCs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jsonschema
import pytest

from mavlink_bridge import dialect
from mavlink_bridge.component_metadata import (
    GENERAL_PATH,
    PARAMETER_PATH,
    CompMetadataType,
    build_metadata,
    ftp_uri,
)
from mavlink_bridge.ftp_codec import mavlink_crc32
from mavlink_bridge.params import ParamType
from payload_app.config import PARAM_TABLE

SCHEMAS = Path(__file__).resolve().parents[1] / "data" / "mavlink_component_metadata"


def schema(name: str) -> dict[str, Any]:
    return json.loads((SCHEMAS / f"{name}.schema.json").read_text())


def validate(doc: dict[str, Any], name: str) -> None:
    s = schema(name)
    jsonschema.Draft7Validator.check_schema(s)
    jsonschema.Draft7Validator(s).validate(doc)


FILES = build_metadata(PARAM_TABLE, 191)


def test_general_metadata_validates_against_mavlinks_schema() -> None:
    validate(json.loads(FILES.general), "general")


def test_parameter_metadata_validates_against_mavlinks_schema() -> None:
    validate(json.loads(FILES.parameter), "parameter")


def test_the_schemas_reject_what_they_should_so_validation_means_something() -> None:
    doc = json.loads(FILES.parameter)
    doc["parameters"][0]["type"] = "Double"
    with pytest.raises(jsonschema.ValidationError):
        validate(doc, "parameter")
    general = json.loads(FILES.general)
    general["firmwareVersion"] = "v1"
    with pytest.raises(jsonschema.ValidationError):
        validate(general, "general")


def test_every_parameter_is_described_from_the_table() -> None:
    entries = {p["name"]: p for p in json.loads(FILES.parameter)["parameters"]}
    assert list(entries) == [s.name for s in PARAM_TABLE]
    for spec in PARAM_TABLE:
        entry = entries[spec.name]
        assert entry["type"] == {ParamType.INT32: "Int32", ParamType.REAL32: "Float"}[spec.type]
        assert (entry["min"], entry["max"], entry["default"]) == (
            spec.minimum, spec.maximum, spec.default)
        assert entry["shortDesc"] == spec.description
        assert spec.config_key in entry["longDesc"]
        assert entry.get("units", "") == spec.unit
        assert entry["decimalPlaces"] == spec.decimal_places
    assert entries["EST_KIND"]["values"] == [
        {"value": 0, "description": "paper"}, {"value": 1, "description": "directional"},
        {"value": 2, "description": "observer"}]
    assert entries["EST_KIND"]["decimalPlaces"] == 0


def test_general_metadata_names_the_parameter_file_with_its_crc() -> None:
    general = json.loads(FILES.general)
    assert general["metadataTypes"] == [{
        "type": CompMetadataType.PARAMETER, "uri": ftp_uri(PARAMETER_PATH, 191),
        "fileCrc": mavlink_crc32(FILES.parameter)}]
    assert FILES.general_uri == "mftp://[;comp=191]" + GENERAL_PATH
    assert FILES.general_crc == mavlink_crc32(FILES.general)


def test_the_uris_follow_the_configured_component_id() -> None:
    other = build_metadata(PARAM_TABLE, 42)
    assert other.general_uri == "mftp://[;comp=42]@COMP/general.json"
    assert "[;comp=42]" in other.general.decode()


def test_metadata_type_values_are_the_dialects() -> None:
    mod = dialect.load()
    for t in CompMetadataType:
        assert getattr(mod, f"COMP_METADATA_TYPE_{t.name}") == t.value


def test_component_metadata_message_is_the_upstream_wire_format() -> None:
    mod = dialect.load()
    # MAVLINK_MSG_ID_COMPONENT_METADATA_CRC 182 in the upstream C headers: same name, fields
    assert mod.MAVLINK_MSG_ID_COMPONENT_METADATA == 397
    assert mod.MAVLink_component_metadata_message.crc_extra == 182
