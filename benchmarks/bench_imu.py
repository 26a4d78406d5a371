"""IMU parse-rate benchmark: prints JSON figures (frames/s) for the RVC and SH-2 parsers.

Run: ``python benchmarks/bench_imu.py [--frames N]``. Figures are single-core, pure Python,
measured on a pre-built byte stream fed in 4 KiB chunks (as a serial read delivers it).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from estimation.frames import quat_wxyz_to_ypr_zyx
from estimation.imu import shtp_parser as sh
from estimation.imu.emulator import RvcEmulator, ShtpEmulator, constant_trajectory
from estimation.imu.rvc_parser import RvcParser, encode_rvc_frame
from estimation.imu.shtp_parser import ShtpParser
from estimation.imu.sources import ImuSource, RvcSerialSource, ShtpSerialSource
from testsupport.wait import for_duration


def _quats(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    return q


def rvc_stream(n: int) -> bytes:
    out = bytearray()
    for i, q in enumerate(_quats(n)):
        y, p, r = (math.degrees(a) for a in quat_wxyz_to_ypr_zyx(q))
        out += encode_rvc_frame(i, y, p, r, (12, -30, 1000))
    return bytes(out)


def shtp_stream(n: int) -> bytes:
    out = bytearray()
    for i, q in enumerate(_quats(n)):
        rec = sh.rotation_report(sh.REPORT_ROTATION_VECTOR, i, tuple(q), accuracy_rad=0.05)
        out += sh.shtp_message(sh.CHANNEL_REPORTS, i, sh.base_timestamp_record(0) + rec)
    return bytes(out)


def measure(parser_factory, stream: bytes, expected: int, repeats: int = 3) -> dict:
    best = math.inf
    for _ in range(repeats):
        parser = parser_factory()
        got = 0
        t0 = time.perf_counter()
        for i in range(0, len(stream), 4096):
            got += len(parser.feed(stream[i : i + 4096], 0.0))
        dt = time.perf_counter() - t0
        if got != expected:
            raise SystemExit(f"parser decoded {got} of {expected} frames")
        best = min(best, dt)
    return {
        "frames": expected,
        "bytes": len(stream),
        "seconds_best": round(best, 4),
        "repeats": repeats,
        "frames_per_s": round(expected / best),
        "mbytes_per_s": round(len(stream) / best / 1e6, 2),
    }


def reader_cost(make_source, emulator, duration_s: float) -> dict:
    """CPU time of the reading thread only (``time.thread_time``) over wall time, reading a
    live emulator through pty + pyserial + parser, and the samples per second received."""
    with emulator:
        src: ImuSource = make_source(emulator.port)
        try:
            for _ in for_duration(0.5):  # open, configure, warm up
                src.read(timeout_s=0.05)
            n = 0
            cpu0, t0 = time.thread_time(), time.monotonic()
            for _ in for_duration(duration_s):
                n += len(src.read(timeout_s=0.05))
            cpu, wall = time.thread_time() - cpu0, time.monotonic() - t0
        finally:
            src.close()
    return {
        "samples_per_s": round(n / wall, 1),
        "reader_cpu_percent_of_one_core": round(100.0 * cpu / wall, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=50_000)
    ap.add_argument("--live-seconds", type=float, default=3.0)
    args = ap.parse_args()
    n = args.frames
    rvc = measure(RvcParser, rvc_stream(n), n)
    shtp = measure(ShtpParser, shtp_stream(n), n)
    traj = constant_trajectory((0.9, 0.1, 0.3, 0.2))
    live_rvc = reader_cost(RvcSerialSource, RvcEmulator(traj), args.live_seconds)
    live_shtp = reader_cost(
        lambda port: ShtpSerialSource(port, report="rotation-vector", rate_hz=400),
        ShtpEmulator(traj),
        args.live_seconds,
    )
    print(
        json.dumps(
            {
                "benchmark": "imu_parse_rate",
                "python": platform.python_version(),
                "machine": platform.machine(),
                "rvc": {**rvc, "target_frames_per_s": 20_000, "sensor_rate_hz": 100},
                "shtp_rotation_vector": {**shtp, "sensor_rate_max_hz": 400},
                "live_rvc_100hz_pty": live_rvc,
                "live_shtp_400hz_pty": live_shtp,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
