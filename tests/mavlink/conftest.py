from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from mavlink_bridge.bridge import BridgeConfig, MavlinkBridge
from mavlink_bridge.params import ParamStore
from payload_app.config import PARAM_TABLE
from testsupport.fakes import FakeHandler
from testsupport.peer import Peer


@pytest.fixture
def handler() -> FakeHandler:
    return FakeHandler()


@pytest.fixture
def gcs() -> Iterator[Peer]:
    peer = Peer.open("udpin:127.0.0.1:0", system_id=255, component_id=190)
    yield peer
    peer.close()


def make_bridge(peer: Peer, handler: FakeHandler, tmp_path: Path, **config: Any
                ) -> MavlinkBridge:
    params = config.pop("params", None) or ParamStore(PARAM_TABLE, path=tmp_path / "params.json")
    cfg = BridgeConfig(connection=f"udpout:127.0.0.1:{peer.port}",
                       system_id=config.pop("system_id", 1), **config)
    return MavlinkBridge(cfg, handler, params)


@pytest.fixture
def bridge(gcs: Peer, handler: FakeHandler, tmp_path: Path) -> Iterator[MavlinkBridge]:
    b = make_bridge(gcs, handler, tmp_path)
    b.start()
    gcs.wait_type("HEARTBEAT")  # the bridge is up and the peer knows its address
    gcs.heartbeat()
    yield b
    b.stop()
