"""Ground-side client figures, printed as JSON (the payload's bridge with a fake app behind it,
UDP loopback, one command in flight at a time):

- command_round_trip_ms: PayloadClient.command() of a short command (ARM_TARE answered
  ACCEPTED at once) from call to return (p50, p99, ms)
- param_get_ms: PayloadClient.param_get() from call to return (p50, p99, ms)

(A lost final ACK costs at most ``poll_s`` more: tests/mavlink/test_ground_protocol.py pins
the poll schedule.) Run: python benchmarks/bench_client.py   (a few seconds)
"""

from __future__ import annotations

import json
import socket
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mavlink_bridge.bridge import BridgeConfig, MavlinkBridge
from mavlink_bridge.commands import CMD_ARM_TARE
from mavlink_bridge.params import ParamStore
from payload_app.client import PayloadClient
from payload_app.config import PARAM_TABLE
from testsupport.fakes import FakeHandler


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def pct(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))]


def main() -> None:
    port = free_udp_port()
    handler = FakeHandler()
    bridge = MavlinkBridge(BridgeConfig(connection=f"udpout:127.0.0.1:{port}", system_id=1),
                           handler, ParamStore(PARAM_TABLE))
    bridge.start()
    out: dict[str, object] = {}
    try:
        with PayloadClient(f"udpin:127.0.0.1:{port}") as c:
            c.connect(10.0)
            rtt = []
            for _ in range(300):
                t0 = time.perf_counter()
                c.command(CMD_ARM_TARE, (), timeout_s=5.0)
                rtt.append((time.perf_counter() - t0) * 1e3)
            out["command_round_trip_ms"] = {"p50": round(statistics.median(rtt), 3),
                                            "p99": round(pct(rtt, 0.99), 3), "n": len(rtt)}
            pg = []
            for _ in range(200):
                t0 = time.perf_counter()
                c.param_get("PERCH_TIMEOUT")
                pg.append((time.perf_counter() - t0) * 1e3)
            out["param_get_ms"] = {"p50": round(statistics.median(pg), 3),
                                   "p99": round(pct(pg, 0.99), 3), "n": len(pg)}
    finally:
        bridge.stop()
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
