"""Persistence campaign: writers killed with SIGKILL at random moments while they write
parameters, the IMU frame calibration, the tendon calibration and the signing timestamp
through our persistence functions; after each kill the file is loaded with OUR loader and must
be complete and hold either the last acknowledged version or the one being written."""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from arm.tendon_mapping import TendonCalibrationFileError, TendonMapping
from arm.tendon_mapping import load_calibration as load_tendon_calibration
from estimation.calibration import load_calibration
from mavlink_bridge.params import ParamStore, read_param_file
from payload_app.config import PARAM_TABLE
from sitl_tests.reliability.persist_child import PARAM_VERSION_MOD, TARGETS, writer

REPO = Path(__file__).resolve().parents[2]
FILE_NAMES = {"params": "params.json", "imu_calibration": "imu_calibration.json",
              "tendon_calibration": "tendon_calibration.json",
              "signing_timestamp": "signing.key.timestamp"}


#: What our loaders raise on a bad file (the tendon calibration's error is a RuntimeError).
LOAD_ERRORS = (ValueError, OSError, json.JSONDecodeError, TendonCalibrationFileError)


@dataclass
class PersistenceResult:
    trials: int = 0
    corruptions: int = 0  # unreadable, half-written, mixed or a version that was never written
    lost_acknowledged_writes: int = 0  # older than the last write that had returned
    kills_during_write: int = 0  # a temp file was left: the kill landed inside a write
    writes_completed: int = 0
    by_target: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)


def load_version(target: str, path: Path) -> int:
    """The version in the file, read with our loaders; raises if the file is not whole."""
    if target == "params":
        values = read_param_file(path)  # ParamFileError on a half-written file
        store = ParamStore(PARAM_TABLE, path=path)
        if store.warnings:
            raise ValueError("; ".join(store.warnings))
        for spec in PARAM_TABLE:
            if spec.name != "PERCH_TIMEOUT" and values.get(spec.name) != spec.default:
                raise ValueError(f"{spec.name} = {values.get(spec.name)} is not the written value")
        return int(values["PERCH_TIMEOUT"]) - 1
    if target == "imu_calibration":
        cal = load_calibration(path)
        if cal.note != f"version {cal.n_poses}":
            raise ValueError(f"mixed file: note {cal.note!r}, n_poses {cal.n_poses}")
        return cal.n_poses
    if target == "tendon_calibration":
        mapping = load_tendon_calibration(path, TendonMapping())
        zeros = set(mapping.zero_offsets_ticks)
        if len(zeros) != 1:
            raise ValueError(f"mixed zero offsets {mapping.zero_offsets_ticks}")
        value = zeros.pop()
        if not math.isfinite(value) or value != int(value):
            raise ValueError(f"zero offset {value} was never written")
        return int(value)
    if target == "signing_timestamp":
        data = path.read_bytes()
        if len(data) != 8:
            raise ValueError(f"timestamp file has {len(data)} bytes, not 8")
        return int.from_bytes(data, "little")
    raise ValueError(target)


def _same(target: str, a: int, b: int) -> bool:
    if target == "params":
        return a % PARAM_VERSION_MOD == b % PARAM_VERSION_MOD
    return a == b


class Zygote:
    def __init__(self) -> None:
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
                   PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl_tests.reliability.persist_child"], cwd=REPO, env=env,
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    @property
    def out(self) -> IO[str]:
        assert self.proc.stdout is not None
        return self.proc.stdout

    def close(self) -> None:
        try:
            self.send("quit")
            self.proc.wait(timeout=5)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait(timeout=5)


def run_persistence_campaign(trials: int, seed: int = 8, max_delay_s: float = 0.02,
                             workdir: Path | None = None) -> PersistenceResult:
    rng = random.Random(seed)
    res = PersistenceResult()
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="rel-persist-") as tmp:
        base = workdir or Path(tmp)
        version = {t: 0 for t in TARGETS}
        for target in TARGETS:
            writer(target, base / FILE_NAMES[target])(0)
        zygote = Zygote()
        try:
            for i in range(trials):
                target = TARGETS[i % len(TARGETS)]
                path = base / FILE_NAMES[target]
                start = version[target]
                zygote.send(f"trial {target} {path} {start}")
                last_ack = start
                pid = 0
                while not pid:  # the child may ack a write before the zygote names its pid
                    line = zygote.out.readline().split()
                    if len(line) == 2 and line[0] == "ack":
                        last_ack = int(line[1])
                        res.writes_completed += 1
                    elif len(line) == 2 and line[0] == "pid":
                        pid = int(line[1])
                    else:
                        res.notes.append(f"zygote said {line!r}")
                        break
                if not pid:
                    break
                time.sleep(rng.uniform(0.0, max_delay_s))
                os.kill(pid, signal.SIGKILL)
                zygote.send(f"reap {pid}")
                while True:
                    words = zygote.out.readline().split()
                    if not words:
                        res.notes.append("zygote closed its output")
                        break
                    if words[0] == "ack":
                        last_ack = int(words[1])
                        res.writes_completed += 1
                    elif words[0] == "reaped":
                        break
                leftovers = [p for p in base.iterdir()
                             if p.name.startswith(f".{path.name}.")]
                if leftovers:
                    res.kills_during_write += 1
                    for p in leftovers:
                        p.unlink()
                res.trials += 1
                res.by_target[target] = res.by_target.get(target, 0) + 1
                try:
                    loaded = load_version(target, path)
                except LOAD_ERRORS as exc:
                    res.corruptions += 1
                    res.notes.append(f"trial {i} {target}: {type(exc).__name__}: {exc}")
                    writer(target, path)(last_ack)  # repair and go on
                    version[target] = last_ack
                    continue
                if _same(target, loaded, last_ack):
                    version[target] = last_ack
                elif _same(target, loaded, last_ack + 1):
                    version[target] = last_ack + 1  # the write in flight had landed
                else:
                    older = loaded < last_ack if target != "params" else True
                    if older:
                        res.lost_acknowledged_writes += 1
                    else:
                        res.corruptions += 1
                    res.notes.append(f"trial {i} {target}: loaded {loaded}, acked {last_ack}")
                    version[target] = max(loaded, last_ack) + 1
                    writer(target, path)(version[target])
        finally:
            zygote.close()
    res.seconds = time.monotonic() - t0
    return res
