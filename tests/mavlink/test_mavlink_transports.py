"""The whole bridge over TCP (as to ArduPilot SITL's SERIAL1, tcp:127.0.0.1:5762), including
recovery after the peer drops the connection, and listening on udpin: for a GCS."""

from __future__ import annotations

from pathlib import Path

from mavlink_bridge.api import CommandResult, TareRequest
from mavlink_bridge.bridge import BridgeConfig, MavlinkBridge
from mavlink_bridge.commands import CMD_ARM_TARE
from mavlink_bridge.params import ParamStore
from payload_app.config import PARAM_TABLE
from testsupport.fakes import FakeHandler
from testsupport.peer import Peer
from testsupport.wait import wait_until


def test_bridge_over_tcp_answers_commands_and_survives_a_dropped_connection(
        tmp_path: Path) -> None:
    server = Peer.open("tcpin:127.0.0.1:0", system_id=255, component_id=190)
    port = server.conn.listen.getsockname()[1]
    handler = FakeHandler()
    bridge = MavlinkBridge(BridgeConfig(connection=f"tcp:127.0.0.1:{port}", system_id=1),
                           handler, ParamStore(PARAM_TABLE, path=tmp_path / "p.json"))
    bridge.start()
    try:
        server.wait_type("HEARTBEAT")
        server.command(CMD_ARM_TARE)
        assert server.wait_type("COMMAND_ACK").result == CommandResult.ACCEPTED
        # the autopilot side drops the TCP connection
        server.conn.port.close()
        server.conn.port = None
        server.conn.fd = server.conn.listen.fileno()
        def reconnected() -> bool:
            server.poll()  # accepts the bridge's new connection
            return bridge.status().counters["reconnects"] >= 1

        wait_until(reconnected, 5.0, "the bridge reconnected", poll_s=0.02)
        assert bridge.status().counters["reconnects"] == 1
        server.wait_type("HEARTBEAT")
        server.command(CMD_ARM_TARE)
        assert server.wait_type("COMMAND_ACK").result == CommandResult.ACCEPTED
        assert handler.commands == [TareRequest(), TareRequest()]
    finally:
        bridge.stop()
        server.close()


def test_bridge_listening_on_udpin_answers_the_gcs_that_spoke(tmp_path: Path) -> None:
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    handler = FakeHandler()
    bridge = MavlinkBridge(BridgeConfig(connection=f"udpin:127.0.0.1:{port}", system_id=1),
                           handler, ParamStore(PARAM_TABLE, path=tmp_path / "p.json"))
    bridge.start()
    gcs = Peer.open(f"udpout:127.0.0.1:{port}")
    try:
        gcs.heartbeat()
        gcs.command(CMD_ARM_TARE)
        assert gcs.wait_type("COMMAND_ACK").result == CommandResult.ACCEPTED
        assert gcs.wait_type("DEBUG_VECT").name == "ARM_FORCE"
    finally:
        bridge.stop()
        gcs.close()
