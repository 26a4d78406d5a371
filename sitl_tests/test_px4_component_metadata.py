"""PX4's own component metadata, fetched the way a ground station fetches ours: REQUEST_MESSAGE
for COMPONENT_METADATA, then pymavlink's MAVFTP client for the files its ``mftp://`` URIs name
(PX4 serves ``/etc/extras/*.json.xz``). The same client code and the same MAVLink schemas that
hold our files (tests/mavlink/test_ftp_loopback.py, test_component_metadata.py) must hold the
real PX4's. Needs ``PX4_SITL_RUN_SIH`` (see test_px4_sitl.py); skips otherwise. ≈ 15 s."""

from __future__ import annotations

import json
import lzma
import time
from io import BytesIO
from pathlib import Path
from typing import Any

import jsonschema
from pymavlink import mavutil
from pymavlink.mavftp import MAVFTP, FtpError

from mavlink_bridge import dialect
from mavlink_bridge.commands import MAV_CMD_REQUEST_MESSAGE
from mavlink_bridge.ftp_codec import mavlink_crc32
from sitl_tests.test_px4_sitl import Px4, _instance, px4_system_id  # skips without PX4
from testsupport.wait import for_duration

SCHEMAS = Path(__file__).resolve().parents[1] / "tests" / "data" / "mavlink_component_metadata"
COMPONENT_METADATA = 397


def _schema_problems(doc: dict[str, Any], name: str) -> list[str]:
    """What MAVLink's schema ``name`` says of ``doc``, besides the file format version (PX4
    serves version 1 files; the current schemas ask for >= 3, ours are 3)."""
    schema = json.loads((SCHEMAS / f"{name}.schema.json").read_text())
    return [f"{list(e.path)}: {e.message}" for e in jsonschema.Draft7Validator(schema)
            .iter_errors(doc) if list(e.path) != ["version"]]


def _download(client: MAVFTP, uri: str) -> bytes:
    assert uri.startswith("mftp://"), uri
    path = "/" + uri[len("mftp://"):].removeprefix("/")
    got: list[bytes] = []

    def done(fh: BytesIO | None) -> None:
        assert fh is not None, f"download of {path} failed"
        got.append(fh.read())

    assert client.cmd_get([path], callback=done).error_code == FtpError.Success
    ret = client.process_ftp_reply("OpenFileRO", timeout=30)
    assert ret.error_code == FtpError.Success, (path, ret)
    assert got and got[0], f"{path}: no data"
    return got[0]


def _unpacked(raw: bytes, uri: str) -> dict[str, Any]:
    data = lzma.decompress(raw) if uri.endswith(".xz") else raw
    return json.loads(data)


def test_px4s_metadata_comes_over_ftp_with_the_client_that_reads_ours(tmp_path: Path) -> None:
    px4 = Px4(tmp_path / "px4", _instance())
    system = px4_system_id(px4.instance)
    px4.start()
    try:
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{18570 + px4.instance}",
                                         source_system=255, source_component=190)
        gcs.first_byte = False
        # our dialect (COMPONENT_METADATA is not in pymavlink's common), in Python: the native
        # parser keeps its own message table and reads 397 as UNKNOWN
        gcs.mav = dialect.load().MAVLink(gcs, srcSystem=255, srcComponent=190,
                                         use_native=False)
        meta = None
        kinds: dict[str, int] = {}
        next_ask = 0.0
        for _ in for_duration(40.0):
            if meta is not None:
                break
            if time.monotonic() >= next_ask:  # PX4 answers once it is up; ask again till then
                next_ask = time.monotonic() + 2.0
                gcs.mav.heartbeat_send(6, 8, 0, 0, 4)
                gcs.mav.command_long_send(system, 1, MAV_CMD_REQUEST_MESSAGE, 0,
                                          COMPONENT_METADATA, 0, 0, 0, 0, 0, 0)
            m = gcs.recv_match(blocking=True, timeout=0.5)
            if m is not None:
                kinds[m.get_type()] = kinds.get(m.get_type(), 0) + 1
            if m is not None and m.get_type() == "COMPONENT_METADATA" \
                    and (m.get_srcSystem(), m.get_srcComponent()) == (system, 1):
                meta = m
        assert meta is not None, f"PX4 sent no COMPONENT_METADATA; got {kinds}"
        client = MAVFTP(gcs, target_system=system, target_component=1)
        general_raw = _download(client, meta.uri)
        general = _unpacked(general_raw, meta.uri)
        assert general["version"] == 1  # found here; the schemas' only complaint
        assert _schema_problems(general, "general") == []
        params = next(t for t in general["metadataTypes"] if t["type"] == 1)  # parameter
        assert {"uri", "fileCrc"} <= set(params)
        param_raw = _download(client, params["uri"])
        described = _unpacked(param_raw, params["uri"])
        assert _schema_problems(described, "parameter") == []
        names = {p["name"] for p in described["parameters"]}
        assert {"MAV_SYS_ID", "COM_DISARM_PRFLT"} <= names
        # the CRCs: ours are over the file as served; PX4's are checked the same way, and the
        # note says which bytes PX4's CRC covers
        crc_served = mavlink_crc32(general_raw) == meta.file_crc
        crc_unpacked = mavlink_crc32(lzma.decompress(general_raw)) == meta.file_crc \
            if meta.uri.endswith(".xz") else crc_served
        assert crc_served or crc_unpacked, "COMPONENT_METADATA.file_crc matches neither form"
        gcs.close()
    finally:
        px4.stop()
