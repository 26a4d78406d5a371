"""End to end: MAVProxy, a stock ground station, fetches component 191's parameters from the
running app over MAVLink FTP (``@PARAM/param.pck``), through the mocked autopilot's routing,
without falling back to the parameter protocol. How long it takes is a benchmark figure
(``benchmarks/bench_ftp.py``), not asserted here.

Skips if MAVProxy cannot be imported (the README's test command installs it).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from payload_app.sim.mock_autopilot import MockAutopilot, Received
from testsupport.harness import NAV_LEG_S, running_app
from testsupport.mavproxy import MavProxy

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("MAVProxy") is None,
    reason='MAVProxy is not installed (pip install --no-deps "mavproxy>=1.8.70")',
)

MAVPROXY_SYSTEM = 250  # MAVProxy's --source-system


def from_mavproxy(r: Received, kinds: set[str]) -> bool:
    return r.msg.get_srcSystem() == MAVPROXY_SYSTEM and r.msg.get_type() in kinds


def test_mavproxy_param_fetch_of_component_191_uses_ftp_and_no_fallback(tmp_path: Path) -> None:
    ap = MockAutopilot(companion="tcpin:127.0.0.1:0",
                       gcs=("udpin:127.0.0.1:0", "udpin:127.0.0.1:0"), nav_leg_s=NAV_LEG_S,
                       record=200_000)
    ap.start()
    mavproxy = None
    try:
        with running_app(tmp_path, autopilot=ap) as app:
            mavproxy = MavProxy(0, tmp_path, master=f"udpout:127.0.0.1:{ap.link_port('gcs1')}",
                                param_ftp=True)
            # MAVProxy fetches on its own once it hears the vehicle; then once more by hand
            mavproxy.wait_for("Received 16 parameters (ftp)", timeout_s=60)
            mavproxy.command("param fetch")
            mavproxy.wait_for("Requested parameter list (ftp)", timeout_s=30)
            mavproxy.wait_for("Received 16 parameters (ftp)", timeout_s=60)
            mavproxy.command("param show PERCH_TIMEOUT")
            assert "20" in mavproxy.wait_for("PERCH_TIMEOUT", timeout_s=30)  # the config's

            # what the autopilot's router saw MAVProxy send: FTP to 1:191, no parameter
            # protocol request (the fallback), no FTP elsewhere
            ftp = ap.wait_for(lambda r: from_mavproxy(r, {"FILE_TRANSFER_PROTOCOL"}), 5.0)
            assert ftp is not None
            assert (ftp.msg.target_system, ftp.msg.target_component) == (1, 191)
            fallback = ap.wait_for(
                lambda r: from_mavproxy(r, {"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ"}), 0.0)
            assert fallback is None, fallback
            elsewhere = ap.wait_for(
                lambda r: from_mavproxy(r, {"FILE_TRANSFER_PROTOCOL"})
                and (r.msg.target_system, r.msg.target_component) != (1, 191), 0.0)
            assert elsewhere is None, elsewhere
            assert app.proc.poll() is None
    finally:
        if mavproxy is not None:
            mavproxy.close()
        ap.stop()
