"""MAVLink FTP figures of component 191, printed as JSON.

- mavproxy_param_fetch_s: ``param fetch`` typed into MAVProxy (its FTP path, as it runs by
  default) → "Received 16 parameters (ftp)", against ``continuum-payload run`` behind the mocked
  autopilot's routing (UDP GCS link, TCP companion link), as the README's MAVProxy use. Target
  ≤ 2 s with no fallback wait (MAVProxy waits ~10 s for FTP before the parameter protocol).
- client_download: pymavlink's MAVFTP client (its default 80-byte burst packets) against the
  bridge over UDP loopback: each served file's size, the messages the bridge sent meanwhile
  (FTP replies, and the odd heartbeat or telemetry message) and the download time.

Run: python benchmarks/bench_ftp.py [--fetches N]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.mavftp import MAVFTP, FtpError

from mavlink_bridge.bridge import BridgeConfig, MavlinkBridge
from mavlink_bridge.component_metadata import GENERAL_PATH, PARAMETER_PATH
from mavlink_bridge.ftp_files import PARAM_PCK_PATH
from mavlink_bridge.params import ParamStore
from payload_app.config import PARAM_TABLE
from testsupport.fakes import FakeHandler
from testsupport.peer import Peer


def bench_client_download(repeats: int = 5) -> dict[str, Any]:
    peer = Peer.open("udpin:127.0.0.1:0")
    bridge = MavlinkBridge(BridgeConfig(connection=f"udpout:127.0.0.1:{peer.port}",
                                        system_id=1), FakeHandler(), ParamStore(PARAM_TABLE))
    bridge.start()
    out: dict[str, Any] = {}  # the bridge's FakeHandler streams the default telemetry
    try:
        peer.wait_type("HEARTBEAT", timeout_s=10)
        client = MAVFTP(peer.conn, target_system=1, target_component=191)
        for path in (PARAM_PCK_PATH + "?withdefaults=1", GENERAL_PATH, PARAMETER_PATH):
            times: list[float] = []
            size = packets = 0
            for _ in range(repeats):
                got: list[bytes] = []
                before = bridge.link.counters.messages_out
                t0 = time.perf_counter()
                client.cmd_get([path], callback=lambda fh, got=got: got.append(fh.read()))
                ret = client.process_ftp_reply("OpenFileRO", timeout=30)
                times.append(time.perf_counter() - t0)
                if ret.error_code != FtpError.Success or not got:
                    raise RuntimeError(f"download of {path} failed: {ret.error_code}")
                size = len(got[0])
                packets = bridge.link.counters.messages_out - before  # incl. heartbeats
            out[path] = {"bytes": size, "messages_sent_meanwhile": packets,
                         "median_s": round(statistics.median(times), 4),
                         "max_s": round(max(times), 4)}
    finally:
        bridge.stop()
        peer.close()
    return out


def bench_mavproxy_param_fetch(fetches: int) -> dict[str, Any]:
    if importlib.util.find_spec("MAVProxy") is None:
        return {"skipped": "MAVProxy is not installed"}
    from payload_app.sim.mock_autopilot import MockAutopilot
    from testsupport.harness import NAV_LEG_S, running_app
    from testsupport.mavproxy import MavProxy

    times: list[float] = []
    with tempfile.TemporaryDirectory(prefix="bench-ftp-") as tmp:
        tmp_path = Path(tmp)
        ap = MockAutopilot(companion="tcpin:127.0.0.1:0",
                           gcs=("udpin:127.0.0.1:0", "udpin:127.0.0.1:0"), nav_leg_s=NAV_LEG_S)
        ap.start()
        mavproxy = None
        try:
            with running_app(tmp_path, autopilot=ap):
                mavproxy = MavProxy(0, tmp_path,
                                    master=f"udpout:127.0.0.1:{ap.link_port('gcs1')}",
                                    param_ftp=True)
                t0 = time.perf_counter()
                mavproxy.wait_for("Received 16 parameters (ftp)", timeout_s=60)
                first = time.perf_counter() - t0
                for _ in range(fetches):
                    t0 = time.perf_counter()
                    mavproxy.command("param fetch")
                    mavproxy.wait_for("Received 16 parameters (ftp)", timeout_s=60)
                    times.append(time.perf_counter() - t0)
        finally:
            if mavproxy is not None:
                mavproxy.close()
            ap.stop()
    return {"fetches": fetches, "median_s": round(statistics.median(times), 3),
            "min_s": round(min(times), 3), "max_s": round(max(times), 3),
            "first_fetch_after_mavproxy_start_s": round(first, 3),
            "target_s": 2.0, "within_target": max(times) <= 2.0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fetches", type=int, default=10)
    args = parser.parse_args()
    out = {
        "client_download": bench_client_download(),
        "mavproxy_param_fetch_s": bench_mavproxy_param_fetch(args.fetches),
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
