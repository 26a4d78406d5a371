"""Interoperability with MAVSDK (native library bundled in the ``mavsdk`` package), as a
ground station: it finds our component, reads all its parameters, sets one, and sends a
command that we ACK. Skips only if ``mavsdk`` cannot be imported."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest

from mavlink_bridge.api import SetConfigurationRequest
from mavlink_bridge.bridge import BridgeConfig, MavlinkBridge
from mavlink_bridge.commands import CMD_ARM_SET_CONFIGURATION
from mavlink_bridge.params import ParamStore, ParamType
from payload_app.config import PARAM_TABLE
from testsupport.fakes import FakeHandler
from testsupport.wait import wait_until

mavsdk = pytest.importorskip("mavsdk", reason="the mavsdk package is not installed")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage  # noqa: E402
from mavsdk.plugins.param import Param, ParamError, ParamResult, ProtocolVersion  # noqa: E402


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def mavsdk_and_bridge(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    # MAVSDK keeps a file cache under $HOME/.cache/mavsdk (component metadata by CRC): the
    # test's own, so nothing is left behind and every run downloads afresh
    monkeypatch.setenv("HOME", str(tmp_path))
    port = free_udp_port()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    handler = FakeHandler()
    bridge = MavlinkBridge(BridgeConfig(connection=f"udpout:127.0.0.1:{port}", system_id=1),
                           handler, ParamStore(PARAM_TABLE, path=tmp_path / "params.json"))
    bridge.start()
    system = wait_until(lambda: next((s for s in sdk.get_systems() if 191 in s.component_ids()),
                                     None), 10.0, "MAVSDK to see component 191", poll_s=0.05)
    assert system is not None, "MAVSDK never saw component 191"
    yield sdk, system, bridge, handler
    bridge.stop()
    sdk.destroy()


def test_mavsdk_reads_all_parameters_of_our_component(mavsdk_and_bridge) -> None:
    _sdk, system, bridge, _handler = mavsdk_and_bridge
    param = Param(system)
    try:
        param.select_component(191, ProtocolVersion.V1)
    except ParamError as exc:  # upstream returns UNKNOWN although the selection took effect
        assert exc.result == ParamResult.UNKNOWN
    everything = param.get_all_params()
    floats = {p.name: p.value for p in everything.float_params}
    ints = {p.name: p.value for p in everything.int_params}
    assert set(floats) | set(ints) == {s.name for s in PARAM_TABLE}
    assert ints == {s.name: int(s.default) for s in PARAM_TABLE if s.type is ParamType.INT32}
    assert floats["PERCH_TIMEOUT"] == 60.0
    param.set_param_float("PERCH_TIMEOUT", 33.0)
    assert bridge.params.get("PERCH_TIMEOUT") == 33.0


def test_mavsdk_sends_a_command_and_gets_our_ack(mavsdk_and_bridge) -> None:
    _sdk, system, _bridge, handler = mavsdk_and_bridge
    direct = MavlinkDirect(system)
    fields = {"target_system": 1, "target_component": 191, "command": CMD_ARM_SET_CONFIGURATION,
              "confirmation": 0, "param1": 30, "param2": 10, "param3": 2, "param4": 0,
              "param5": 0, "param6": 0, "param7": 0}
    ack = direct.send_command(MavlinkMessage("COMMAND_LONG", 0, 0, 1, 191, json.dumps(fields)))
    reply = json.loads(ack.fields_json)
    assert (ack.system_id, ack.component_id) == (1, 191)
    assert (reply["command"], reply["result"]) == (CMD_ARM_SET_CONFIGURATION, 0)
    assert handler.commands == [SetConfigurationRequest(30.0, 10.0, 2.0)]


def test_mavsdk_fetches_our_parameter_metadata_over_ftp(mavsdk_and_bridge) -> None:
    # MAVSDK's own client of the component information service: REQUEST_MESSAGE
    # COMPONENT_METADATA to 191, the general file over FTP, then the parameter file it names
    from mavsdk.plugins.component_metadata import (
        ComponentMetadata,
        ComponentMetadataError,
        MetadataType,
    )
    _sdk, system, bridge, _handler = mavsdk_and_bridge
    metadata = ComponentMetadata(system)
    metadata.request_component(191)
    def parameter_metadata() -> str | None:
        try:
            return metadata.get_metadata(191, MetadataType.PARAMETER).json_metadata
        except ComponentMetadataError:
            return None

    doc = wait_until(parameter_metadata, 30.0, "component 191's parameter metadata",
                     poll_s=0.1)
    assert doc is not None, "MAVSDK never got component 191's parameter metadata"
    assert json.loads(doc) == json.loads(bridge.metadata.parameter)
    assert bridge.ftp.stats.sessions_opened == 2  # downloaded (general, parameter), not cached
    names = [p["name"] for p in json.loads(doc)["parameters"]]
    assert names == [s.name for s in PARAM_TABLE]
