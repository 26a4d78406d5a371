"""Pipeline benchmark: IMU frame → force estimate → DEBUG_VECT on UDP; CPU; deadline misses.

Runs the service in-process on emulated hardware behind the mocked autopilot (the app talks TCP
to it like SITL's SERIAL1; the autopilot routes to a GCS on UDP loopback) and prints JSON:

- ``latency``: telemetry at the IMU rate (``force_on_sample``, DEBUG_VECT ARM_FORCE per IMU
  sample): time from the emulator writing an RVC frame's last byte into the pty to the
  matching DEBUG_VECT arriving at the GCS's UDP socket, p50/p99/max (ms). Frames, samples and
  DEBUG_VECTs are matched in order (one DEBUG_VECT per sample; unmatched ones are dropped).
- ``nominal``: the configured rates (ARM_FORCE at 10 Hz, IMU 100 Hz, control 50 Hz): CPU use
  of the app's threads (IMU loop, supervisor, controller + servo bus, MAVLink I/O) in % of one
  core, from ``/proc/self/task/<tid>/stat``, separately from the emulation's threads (servo
  and IMU emulators, plant, bar, mocked autopilot); deadline misses and jitter per loop.

Usage: ``PYTHONPATH=. python benchmarks/bench_pipeline.py [--duration S]`` (default 15 s per
scenario). Numbers depend on the machine and on its load; no pass/fail here.
"""

from __future__ import annotations

import argparse
import bisect
import json
import os
import sys
import tempfile
import threading
import time
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
from pymavlink import mavutil

from payload_app.cmd_demo import DEMO_CONFIG
from payload_app.config import parse_config
from payload_app.mock_autopilot import MockAutopilot
from payload_app.runtime import PayloadService

CLK_TCK = os.sysconf("SC_CLK_TCK")
APP_THREADS = ("imu-loop", "supervisor", "arm-controller", "mavlink-io", "servo-faults",
               "log-writer")


def thread_cpu_s() -> dict[str, float]:
    """CPU seconds per Python thread name (user + system), from /proc."""
    by_tid = {t.native_id: t.name for t in threading.enumerate() if t.native_id is not None}
    out: dict[str, float] = {}
    for tid, name in by_tid.items():
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        cpu = (int(fields[11]) + int(fields[12])) / CLK_TCK
        out[name] = out.get(name, 0.0) + cpu
    return out


def config(telemetry_at_imu_rate: bool, log_dir: str) -> Any:
    data = {k: dict(v) for k, v in DEMO_CONFIG.items()}
    data["log"]["directory"] = log_dir
    if telemetry_at_imu_rate:
        data["mavlink"]["force_on_sample"] = True
        data["mavlink"]["force_rate_hz"] = 0.0
    return parse_config(data)


def run(duration_s: float, telemetry_at_imu_rate: bool) -> dict[str, Any]:
    log_dir = tempfile.mkdtemp(prefix="bench-pipeline-")
    cfg = config(telemetry_at_imu_rate, log_dir)
    recv_times: list[float] = []
    stop = threading.Event()
    with MockAutopilot(companion="tcpin:127.0.0.1:0", gcs=("udpin:127.0.0.1:0",)) as ap:
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ap.link_port('gcs')}",
                                         source_system=255, source_component=190,
                                         dialect="ardupilotmega")

        def listen() -> None:
            next_hb = 0.0
            while not stop.is_set():
                now = time.monotonic()
                if now >= next_hb:
                    next_hb = now + 1.0
                    gcs.mav.heartbeat_send(6, 8, 0, 0, 4)
                m = gcs.recv_match(type="DEBUG_VECT", blocking=True, timeout=0.05)
                if m is not None and m.get_srcComponent() == 191:
                    recv_times.append(time.monotonic())

        listener = threading.Thread(target=listen, name="bench-gcs", daemon=True)
        listener.start()
        service = PayloadService(cfg, connection=ap.companion_url)
        service.start()
        deadline = time.monotonic() + 20.0
        while not service.ready and time.monotonic() < deadline:
            time.sleep(0.05)
        frame_times: list[float] = []
        emulator = getattr(service.imu, "emulator", None)
        if emulator is not None:
            original = emulator._write

            def timed_write(data: bytes, _orig: Any = original) -> None:
                _orig(data)
                if len(data) == 19:  # an RVC frame (not the boot banner)
                    frame_times.append(time.monotonic())

            emulator._write = timed_write
        sample_times: list[float] = []
        service.latency_probe = sample_times.append
        recv_times.clear()
        cpu0, wall0 = thread_cpu_s(), time.monotonic()
        sup0 = service.supervisor_stats.deadline_misses
        imu0 = service.imu_stats.deadline_misses
        ctrl0 = service.controller.snapshot().deadline_misses if service.controller else 0
        time.sleep(duration_s)
        cpu1, wall1 = thread_cpu_s(), time.monotonic()
        status = service.status()
        ctrl1 = service.controller.snapshot().deadline_misses if service.controller else 0
        result: dict[str, Any] = {
            "duration_s": round(wall1 - wall0, 2),
            "imu_samples": len(sample_times),
            "deadline_misses": {
                "controller": ctrl1 - ctrl0,
                "supervisor": service.supervisor_stats.deadline_misses - sup0,
                "imu": service.imu_stats.deadline_misses - imu0,
            },
            "loops": [service.supervisor_stats.report().as_dict(),
                      service.imu_stats.report().as_dict()],
            "link": status.link,
        }
        service.latency_probe = None
        stop.set()
        listener.join(timeout=2.0)
        service.stop()
    wall = wall1 - wall0
    cpu = {k: cpu1.get(k, 0.0) - cpu0.get(k, 0.0) for k in cpu1}
    app = {k: round(100.0 * v / wall, 2) for k, v in cpu.items() if k in APP_THREADS}
    emu = {k: round(100.0 * v / wall, 2) for k, v in cpu.items()
           if k not in APP_THREADS and not k.startswith("bench") and k != "MainThread"}
    result["cpu_percent_of_one_core"] = {"app_total": round(sum(app.values()), 2),
                                         "app_threads": app,
                                         "emulation_total": round(sum(emu.values()), 2),
                                         "emulation_threads": emu}
    if telemetry_at_imu_rate:
        result["latency_ms"] = latency(frame_times, sample_times, recv_times)
    return result


def latency(frames: list[float], samples: list[float], recvs: list[float]) -> dict[str, Any]:
    """Frame write → DEBUG_VECT receipt, matched in order (see the module docstring)."""
    lat = []
    j = 0
    for t_sample in samples:
        k = bisect.bisect_right(frames, t_sample) - 1
        if k < 0:
            continue
        t_frame = frames[k]
        while j < len(recvs) and recvs[j] < t_sample:
            j += 1
        if j >= len(recvs):
            break
        d = recvs[j] - t_frame
        j += 1
        if 0.0 <= d < 0.2:
            lat.append(d)
    if not lat:
        return {"matched": 0}
    a = np.array(lat) * 1e3
    return {"matched": len(lat), "p50": round(float(np.percentile(a, 50)), 3),
            "p99": round(float(np.percentile(a, 99)), 3), "max": round(float(a.max()), 3),
            "target_p99": 5.0}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=15.0, help="seconds per scenario")
    args = ap.parse_args()
    out = {
        "benchmark": "pipeline",
        "latency": run(args.duration, telemetry_at_imu_rate=True),
        "nominal": run(args.duration, telemetry_at_imu_rate=False),
        "cpu_count": os.cpu_count(),
        "load_average": os.getloadavg(),
        "cpu_target_percent": 10.0,
    }
    json.dump(out, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
