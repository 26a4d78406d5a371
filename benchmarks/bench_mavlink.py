"""MAVLink bridge figures, printed as JSON.

- encode_send_us: encode + send one DEBUG_VECT through our link (UDP loopback), µs
- receive_dispatch_us: parse + dispatch one incoming COMMAND_LONG through the bridge
  (handler, ACK encode + send included), µs
- command_throughput_per_s: COMMAND_LONGs per second with their COMMAND_ACKs over UDP
  loopback, pymavlink as the commander, one command in flight at a time and with a window
- send_force_now_latency: app call → DEBUG_VECT parsed by the receiver (p50, p99 µs)
- idle_cpu_percent_default_telemetry: process CPU while the bridge streams the defaults
- default_telemetry_bytes_per_s: default streams + heartbeat (unsigned and signed) vs the
  20 % budget of a 57,600-baud radio

Run: python benchmarks/bench_mavlink.py
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mavlink_bridge.bridge import BridgeConfig, MavlinkBridge
from mavlink_bridge.commands import (
    CMD_ARM_SET_CONFIGURATION,
    CMD_ARM_TARE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
)
from mavlink_bridge.params import ParamStore
from mavlink_bridge.telemetry import Stream, default_byte_rate
from payload_app.config import PARAM_TABLE
from testsupport.fakes import FakeHandler
from testsupport.peer import Peer, m
from testsupport.wait import for_duration


def bench_encode_send(n: int = 20000) -> float:
    peer = Peer.open("udpin:127.0.0.1:0")
    cfg = BridgeConfig(connection=f"udpout:127.0.0.1:{peer.port}", system_id=1)
    bridge = MavlinkBridge(cfg, FakeHandler(), ParamStore(PARAM_TABLE))
    bridge.link.open()
    t0 = time.perf_counter()
    for i in range(n):
        bridge.link.send(m.MAVLink_debug_vect_message(b"ARM_FORCE", i, 1.0, 2.0, 3.0))
    dt = time.perf_counter() - t0
    bridge.link.close()
    peer.close()
    return dt / n * 1e6


def bench_receive_dispatch(n: int = 5000) -> float:
    peer = Peer.open("udpin:127.0.0.1:0")
    cfg = BridgeConfig(connection=f"udpout:127.0.0.1:{peer.port}", system_id=1)
    bridge = MavlinkBridge(cfg, FakeHandler(), ParamStore(PARAM_TABLE))
    mav = m.MAVLink(None, 255, 190)
    packets = []
    for i in range(n):
        mav.seq = i % 256
        packets.append(bytes(m.MAVLink_command_long_message(
            1, 191, CMD_ARM_SET_CONFIGURATION, 0, 10.0 + (i % 50), 0, 1, 0, 0, 0, 0).pack(mav)))
    bridge.link.open()
    t0 = time.perf_counter()
    for pkt in packets:
        for msg in bridge.link.feed(pkt):
            bridge._dispatch(msg)
    dt = time.perf_counter() - t0
    bridge.link.close()
    peer.close()
    return dt / n * 1e6


def bench_throughput(duration_s: float = 2.0, window: int = 1) -> float:
    peer = Peer.open("udpin:127.0.0.1:0")
    with tempfile.TemporaryDirectory() as tmp:
        cfg = BridgeConfig(connection=f"udpout:127.0.0.1:{peer.port}", system_id=1)
        store = ParamStore(PARAM_TABLE, path=Path(tmp) / "p.json")
        bridge = MavlinkBridge(cfg, FakeHandler(), store)
        bridge.start()
        peer.wait_type("HEARTBEAT")
        for s in Stream:  # quiet link: measure commands, not telemetry
            peer.command(MAV_CMD_SET_MESSAGE_INTERVAL, s.message_id, -1)
        peer.collect(0.3)
        acked = 0
        in_flight = 0
        t0 = time.perf_counter()
        for _ in for_duration(duration_s):
            while in_flight < window:
                peer.command(CMD_ARM_TARE)
                in_flight += 1
            for msg in peer.poll():
                if msg.get_type() == "COMMAND_ACK" and msg.command == CMD_ARM_TARE:
                    acked += 1
                    in_flight -= 1
        dt = time.perf_counter() - t0
        bridge.stop()
    peer.close()
    return acked / dt


def bench_force_now_latency(n: int = 300) -> dict[str, float]:
    """send_force_now() call → DEBUG_VECT parsed on a plain UDP socket woken by select (µs)."""
    import select
    import socket
    from dataclasses import replace

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    parser = m.MAVLink(None, 255, 190)
    handler = FakeHandler()
    cfg = BridgeConfig(connection=f"udpout:127.0.0.1:{rx.getsockname()[1]}", system_id=1)
    params = ParamStore(PARAM_TABLE, config_values={f"mavlink.{k}_rate_hz": 0.0
                                       for k in ("force", "angles", "state", "status")})
    bridge = MavlinkBridge(cfg, handler, params)  # streams off: only pushed DEBUG_VECTs
    bridge.start()
    lat: list[float] = []
    for i in range(n):
        state = replace(handler.state, force_base_n=(float(i), 0.0, 0.0))
        t0 = time.perf_counter()
        bridge.send_force_now(state)
        done = False
        while not done and time.perf_counter() - t0 < 1.0:
            if select.select([rx], [], [], 0.1)[0]:
                for msg in parser.parse_buffer(rx.recv(4096)) or []:
                    done = done or (msg.get_type() == "DEBUG_VECT" and msg.x == float(i))
        lat.append((time.perf_counter() - t0) * 1e6)
    bridge.stop()
    rx.close()
    lat.sort()
    return {"p50_us": round(lat[len(lat) // 2], 1), "p99_us": round(lat[int(len(lat) * 0.99)], 1)}


def bench_idle_cpu(duration_s: float = 3.0) -> float:
    """CPU share of the bridge (I/O thread) streaming the default telemetry, in %."""
    import resource

    peer = Peer.open("udpin:127.0.0.1:0")
    cfg = BridgeConfig(connection=f"udpout:127.0.0.1:{peer.port}", system_id=1)
    bridge = MavlinkBridge(cfg, FakeHandler(), ParamStore(PARAM_TABLE))
    bridge.start()
    time.sleep(0.5)
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.perf_counter()
    time.sleep(duration_s)
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    dt = time.perf_counter() - t0
    bridge.stop()
    peer.close()
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return 100.0 * cpu / dt


def main() -> None:
    defaults = {s: ParamStore(PARAM_TABLE).get(s.param_name) for s in Stream}
    budget = 0.2 * 57600 / 10
    out = {
        "encode_send_us": round(bench_encode_send(), 2),
        "receive_dispatch_us": round(bench_receive_dispatch(), 2),
        "command_throughput_per_s_window1": round(bench_throughput(window=1), 1),
        "command_throughput_per_s_window8": round(bench_throughput(window=8), 1),
        "send_force_now_latency": bench_force_now_latency(),
        "idle_cpu_percent_default_telemetry": round(bench_idle_cpu(), 2),
        "default_telemetry_bytes_per_s": round(default_byte_rate(m, defaults), 1),
        "default_telemetry_bytes_per_s_signed": round(default_byte_rate(m, defaults, True), 1),
        "radio_budget_bytes_per_s": budget,
        "default_rates_hz": {s.name: defaults[s] for s in Stream},
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
