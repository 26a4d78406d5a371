"""Interoperability with MAVProxy (an independent GCS): it sees our heartbeat and DEBUG_VECT
and sets one of our parameters. Skips only if MAVProxy cannot be imported (the README's test
command installs it: ``pip install --no-deps "mavproxy>=1.8.70"``)."""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import pytest

from mavlink_bridge.bridge import BridgeConfig, MavlinkBridge
from mavlink_bridge.params import ParamStore
from payload_app.config import PARAM_TABLE
from testsupport.fakes import FakeHandler
from testsupport.mavproxy import MavProxy, free_udp_port
from testsupport.wait import for_duration, wait_until

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("MAVProxy") is None,
    reason='MAVProxy is not installed (pip install --no-deps "mavproxy>=1.8.70")',
)


def test_mavproxy_sees_heartbeat_and_force_and_sets_a_parameter(tmp_path: Path) -> None:
    port = free_udp_port()
    handler = FakeHandler()
    bridge = MavlinkBridge(BridgeConfig(connection=f"udpout:127.0.0.1:{port}", system_id=1),
                           handler, ParamStore(PARAM_TABLE, path=tmp_path / "params.json"))
    bridge.start()
    mavproxy = MavProxy(port, tmp_path)
    try:
        mavproxy.wait_for("Detected vehicle 1:191")
        mavproxy.command("status HEARTBEAT")
        assert "type : 18" in mavproxy.wait_for("HEARTBEAT {")
        mavproxy.command("status DEBUG_VECT")
        line = mavproxy.wait_for("DEBUG_VECT {")
        assert "ARM_FORCE" in line and "x : 1.0" in line
        # MAVProxy knows a parameter only after its fetch ("Unable to find parameter" until
        # then): retry the set until it lands
        def set_once() -> bool:
            mavproxy.command("param set PERCH_TIMEOUT 44")
            for _ in for_duration(2.0):
                if bridge.params.get("PERCH_TIMEOUT") == 44.0:
                    return True
                time.sleep(0.05)
            return False

        wait_until(set_once, 40.0, "PERCH_TIMEOUT 44 set through MAVProxy", poll_s=0.0)
        assert bridge.params.get("PERCH_TIMEOUT") == 44.0
        assert ParamStore(PARAM_TABLE, path=tmp_path / "params.json").get("PERCH_TIMEOUT") == 44.0
        assert handler.params == [("PERCH_TIMEOUT", 44.0)]
    finally:
        mavproxy.close()
        bridge.stop()
