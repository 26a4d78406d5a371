"""FTP and component metadata over UDP loopback, with an independent client: pymavlink's MAVFTP
(the FTP client MAVProxy's code became) downloads our files, and they agree with the live
parameter list the parameter protocol gives."""

from __future__ import annotations

import errno
import json
import struct
from collections.abc import Iterator
from io import BytesIO
from pathlib import Path
from typing import Any

import pytest
from pymavlink.mavftp import MAVFTP, FtpError

from mavlink_bridge.bridge import MavlinkBridge
from mavlink_bridge.ftp_codec import FtpOpcode, FtpPacket, encode_ftp, mavlink_crc32
from testsupport.fakes import FakeHandler
from testsupport.peer import Peer, m

from .conftest import make_bridge


@pytest.fixture
def ftp_bridge(gcs: Peer, handler: FakeHandler, tmp_path: Path) -> Iterator[MavlinkBridge]:
    b = make_bridge(gcs, handler, tmp_path)
    b.start()
    gcs.wait_type("HEARTBEAT", timeout_s=10)
    gcs.heartbeat()
    yield b
    b.stop()


def live_params(gcs: Peer, count: int) -> dict[str, Any]:
    gcs.send(m.MAVLink_param_request_list_message(1, 191))
    out: dict[str, Any] = {}
    while len(out) < count:
        msg = gcs.wait_type("PARAM_VALUE", timeout_s=10)
        out[msg.param_id] = msg
    return out


def component_metadata(gcs: Peer) -> Any:
    gcs.command(m.MAV_CMD_REQUEST_MESSAGE, 397)
    ack = gcs.wait_type("COMMAND_ACK", timeout_s=10,
                        pred=lambda a: a.command == m.MAV_CMD_REQUEST_MESSAGE)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    return gcs.wait_type("COMPONENT_METADATA", timeout_s=10)


def download(client: MAVFTP, path: str) -> bytes:
    got: list[bytes] = []

    def done(fh: BytesIO | None) -> None:
        assert fh is not None, f"download of {path} failed"
        got.append(fh.read())

    assert client.cmd_get([path], callback=done).error_code == FtpError.Success
    ret = client.process_ftp_reply("OpenFileRO", timeout=30)
    assert ret.error_code == FtpError.Success, ret
    assert got, f"{path}: no data"
    return got[0]


def path_of(uri: str) -> str:
    prefix = "mftp://[;comp=191]"
    assert uri.startswith(prefix), uri
    return uri[len(prefix):]


def test_an_independent_client_downloads_params_and_metadata_that_match_the_live_list(
        ftp_bridge: MavlinkBridge, gcs: Peer) -> None:
    gcs.send(m.MAVLink_param_set_message(1, 191, b"PERCH_TIMEOUT", 45.0, m.MAV_PARAM_TYPE_REAL32))
    gcs.wait_type("PARAM_VALUE", timeout_s=10, pred=lambda v: v.param_id == "PERCH_TIMEOUT")
    live = live_params(gcs, len(ftp_bridge.params))
    meta_msg = component_metadata(gcs)

    client = MAVFTP(gcs.conn, target_system=1, target_component=191)
    pck = MAVFTP.ftp_param_decode(download(client, "@PARAM/param.pck?withdefaults=1"))
    assert pck is not None
    values = {n.decode(): v for n, v, _ in pck.params}
    assert list(values) == sorted(live, key=lambda n: live[n].param_index)
    for name, msg in live.items():
        spec = ftp_bridge.params.spec(name)
        on_wire = msg.param_value
        if msg.param_type == m.MAV_PARAM_TYPE_INT32:  # byte-wise in the float
            on_wire = struct.unpack("<i", struct.pack("<f", on_wire))[0]
        assert values[name] == pytest.approx(on_wire, rel=1e-6), name
        assert {n.decode(): v for n, v, _ in pck.defaults}[name] == pytest.approx(spec.default)
    assert values["PERCH_TIMEOUT"] == 45.0

    general_raw = download(client, path_of(meta_msg.uri))
    assert mavlink_crc32(general_raw) == meta_msg.file_crc
    (param_type,) = json.loads(general_raw)["metadataTypes"]
    param_raw = download(client, path_of(param_type["uri"]))
    assert mavlink_crc32(param_raw) == param_type["fileCrc"]
    described = {p["name"]: p for p in json.loads(param_raw)["parameters"]}
    assert set(described) == set(live)
    for name, msg in live.items():
        entry = described[name]
        assert entry["type"] == ("Int32" if msg.param_type == m.MAV_PARAM_TYPE_INT32
                                 else "Float")
        assert entry["min"] <= values[name] <= entry["max"]


def test_listing_and_crc_through_the_client(ftp_bridge: MavlinkBridge, gcs: Peer) -> None:
    client = MAVFTP(gcs.conn, target_system=1, target_component=191)
    listing = client.cmd_list(["@COMP"])
    assert listing.error_code == FtpError.Success
    sizes = {e.name: e.size_b for e in client.list_result}
    assert sizes == {"general.json": len(ftp_bridge.metadata.general),
                     "parameter.json": len(ftp_bridge.metadata.parameter)}
    assert client.cmd_crc(["@COMP/parameter.json"]).error_code == FtpError.Success
    missing = client.cmd_crc(["@COMP/nothing.json"])
    assert missing.error_code == FtpError.FileNotFound


def test_ftp_for_another_component_is_left_to_it(ftp_bridge: MavlinkBridge,
                                                 gcs: Peer) -> None:
    payload = encode_ftp(FtpPacket(3, 0, FtpOpcode.LIST_DIRECTORY, data=b"/"))
    for target in ((1, 1), (1, 0), (2, 191)):
        gcs.send(m.MAVLink_file_transfer_protocol_message(
            0, target[0], target[1], list(payload.ljust(251, b"\x00"))))
    gcs.send(m.MAVLink_file_transfer_protocol_message(
        0, 1, 191, list(encode_ftp(FtpPacket(9, 0, FtpOpcode.LIST_DIRECTORY,
                                             data=b"/")).ljust(251, b"\x00"))))
    reply = gcs.wait_type("FILE_TRANSFER_PROTOCOL", timeout_s=10)
    # only the request to 1:191 (seq 9) is answered, addressed back to the GCS
    assert (reply.target_system, reply.target_component) == (255, 190)
    assert struct.unpack_from("<H", bytes(reply.payload))[0] == 10
    assert ftp_bridge.ftp.stats.requests == 1


def test_a_traversal_attempt_is_naked_and_reported(ftp_bridge: MavlinkBridge,
                                                   gcs: Peer) -> None:
    gcs.send(m.MAVLink_file_transfer_protocol_message(0, 1, 191, list(encode_ftp(FtpPacket(
        5, 0, FtpOpcode.OPEN_FILE_RO, data=b"@PARAM/../../etc/passwd")).ljust(251, b"\x00"))))
    reply = gcs.wait_type("FILE_TRANSFER_PROTOCOL", timeout_s=10)
    payload = bytes(reply.payload)
    assert (payload[3], payload[12], payload[13]) == (FtpOpcode.NAK, 2, errno.EACCES)
    text = gcs.wait_type("STATUSTEXT", timeout_s=10, pred=lambda t: "FTP" in t.text)
    assert "refused" in text.text and text.severity == 4
