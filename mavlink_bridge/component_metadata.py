"""Component metadata (the MAVLink component information service): the general metadata file and
the parameter metadata file, made from the parameter table, with their CRC32s and FTP URIs.

A ground station sends MAV_CMD_REQUEST_MESSAGE(COMPONENT_METADATA = 397) to our component and
gets the URI and CRC of ``@COMP/general.json``; that file names ``@COMP/parameter.json`` (with
its CRC), which gives every parameter's type, units, range, default, description, enum values
and decimal places. Both are served by our FTP server. The formats are the MAVLink project's
``component_metadata/general.schema.json`` and ``parameter.schema.json``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from enum import IntEnum
from importlib import metadata as importlib_metadata
from typing import Any

from continuum_payload.errors import PayloadInitError
from mavlink_bridge.ftp_codec import mavlink_crc32
from mavlink_bridge.params import ParamSpec, ParamType


class MetadataError(PayloadInitError, ValueError):
    """Component metadata that cannot be announced (its URI does not fit the message)."""


GENERAL_PATH = "@COMP/general.json"
PARAMETER_PATH = "@COMP/parameter.json"
GENERAL_FORMAT_VERSION = 1
PARAMETER_FORMAT_VERSION = 3  # the lowest version parameter.schema.json accepts
VENDOR_NAME = "continuum-payload"
MODEL_NAME = "Cable-driven continuum arm payload"
URI_LEN = 100  # COMPONENT_METADATA.uri is char[100], zero terminated

_SCHEMA_TYPE = {ParamType.INT32: "Int32", ParamType.REAL32: "Float"}
_VERSION = re.compile(r"^\d+\.\d+\.\d+(\.\d+)?$")


class CompMetadataType(IntEnum):
    """COMP_METADATA_TYPE (in our dialect: the common.xml bundled with pymavlink lacks it)."""

    GENERAL = 0
    PARAMETER = 1


def ftp_uri(path: str, component_id: int) -> str:
    """``mftp://[;comp=191]@COMP/general.json``: a file on our component's FTP server."""
    return f"mftp://[;comp={component_id}]{path}"


def parameter_entry(spec: ParamSpec) -> dict[str, Any]:
    """One parameter of parameter.schema.json."""
    group = spec.config_key.split(".", 1)[0]
    entry: dict[str, Any] = {
        "name": spec.name,
        "type": _SCHEMA_TYPE[spec.type],
        "shortDesc": spec.description,
        "longDesc": f"{spec.description} Config file key: {spec.config_key}.",
        "default": _number(spec, spec.default),
        "min": _number(spec, spec.minimum),
        "max": _number(spec, spec.maximum),
        "group": group.capitalize(),
    }
    if spec.unit:
        entry["units"] = spec.unit
    if spec.decimal_places is not None:
        entry["decimalPlaces"] = spec.decimal_places
    if spec.choices:
        entry["values"] = [{"value": i, "description": c} for i, c in enumerate(spec.choices)]
    return entry


def _number(spec: ParamSpec, value: float) -> float | int:
    return int(value) if spec.type is ParamType.INT32 else float(value)


def parameter_metadata(table: tuple[ParamSpec, ...]) -> dict[str, Any]:
    return {"version": PARAMETER_FORMAT_VERSION,
            "parameters": [parameter_entry(s) for s in table]}


def firmware_version() -> str | None:
    """The installed package's version if it is major.minor.patch[.dev] (the schema's form)."""
    try:
        version = importlib_metadata.version("continuum-payload")
    except importlib_metadata.PackageNotFoundError:
        return None
    return version if _VERSION.match(version) else None


def general_metadata(parameter_uri: str, parameter_crc: int,
                     version: str | None) -> dict[str, Any]:
    out: dict[str, Any] = {
        "version": GENERAL_FORMAT_VERSION,
        "vendorName": VENDOR_NAME,
        "modelName": MODEL_NAME,
        "metadataTypes": [
            {"type": int(CompMetadataType.PARAMETER), "uri": parameter_uri,
             "fileCrc": parameter_crc},
        ],
    }
    if version is not None:
        out["firmwareVersion"] = version
    return out


def _json_bytes(doc: dict[str, Any]) -> bytes:
    return json.dumps(doc, separators=(",", ":")).encode("ascii")  # compact: radio bytes


@dataclass(frozen=True, slots=True)
class MetadataFiles:
    general: bytes
    parameter: bytes
    general_uri: str

    @property
    def general_crc(self) -> int:
        return mavlink_crc32(self.general)

    @property
    def parameter_crc(self) -> int:
        return mavlink_crc32(self.parameter)


def build_metadata(table: tuple[ParamSpec, ...], component_id: int,
                   version: str | None = None) -> MetadataFiles:
    """Both files for our component. The table is fixed at start-up, so they are static (the
    CRCs let a ground station cache them)."""
    parameter = _json_bytes(parameter_metadata(table))
    general = _json_bytes(general_metadata(
        ftp_uri(PARAMETER_PATH, component_id), mavlink_crc32(parameter),
        version if version is not None else firmware_version()))
    uri = ftp_uri(GENERAL_PATH, component_id)
    if len(uri) >= URI_LEN:
        raise MetadataError(f"metadata URI {uri!r} does not fit COMPONENT_METADATA.uri")
    return MetadataFiles(general, parameter, uri)
