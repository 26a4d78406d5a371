"""The writer side of the persistence campaign: a single-threaded "zygote" process that has
imported our persistence functions and forks one writer per trial (so a trial costs a fork, not
an interpreter start).

Protocol on stdin/stdout, one line each:

- ``trial TARGET PATH`` → the zygote forks a writer and answers ``pid N``; the writer writes
  versions 1, 2, 3, ... of TARGET at PATH through OUR persistence function, printing
  ``ack K`` after each write returned, until it is killed;
- ``reap N`` → the zygote waits for child N and answers ``reaped N``;
- ``quit``.

Run as ``python -m sitl_tests.reliability.persist_child``.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path

from arm.tendon_mapping import TendonMapping
from arm.tendon_mapping import save_calibration as save_tendon_calibration
from estimation.calibration import FrameCalibration, save_calibration
from mavlink_bridge.params import ParamStore
from mavlink_bridge.security import write_timestamp
from payload_app.config import PARAM_TABLE

PARAM_VERSION_MOD = 599  # PERCH_TIMEOUT holds 1 + version % 599 (its range is 1..600 s)
TARGETS = ("params", "imu_calibration", "tendon_calibration", "signing_timestamp")


def writer(target: str, path: Path) -> Callable[[int], None]:
    """A function writing version ``k`` of ``target`` through the project's own code."""
    if target == "params":
        store = ParamStore(PARAM_TABLE, path=path)

        def write_params(k: int) -> None:
            store.set("PERCH_TIMEOUT", float(1 + k % PARAM_VERSION_MOD))
        return write_params
    if target == "imu_calibration":
        def write_cal(k: int) -> None:
            save_calibration(FrameCalibration(n_poses=k, note=f"version {k}",
                                              residual_rad=0.001), path)
        return write_cal
    if target == "tendon_calibration":
        mapping = TendonMapping()

        def write_tendon(k: int) -> None:
            save_tendon_calibration(path, mapping.with_zero_offsets([float(k)] * mapping.n))
        return write_tendon
    if target == "signing_timestamp":
        def write_ts(k: int) -> None:
            write_timestamp(path, k)
        return write_ts
    raise ValueError(f"unknown target {target!r}; one of {', '.join(TARGETS)}")


def _child(target: str, path: Path, start: int) -> None:
    write = writer(target, path)
    out = sys.stdout
    k = start
    while True:
        k += 1
        write(k)
        out.write(f"ack {k}\n")
        out.flush()


def main() -> int:
    for line in sys.stdin:
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "quit":
            return 0
        if parts[0] == "trial":
            target, path, start = parts[1], Path(parts[2]), int(parts[3])
            pid = os.fork()
            if pid == 0:
                try:
                    _child(target, path, start)
                finally:
                    os._exit(0)
            sys.stdout.write(f"pid {pid}\n")
            sys.stdout.flush()
        elif parts[0] == "reap":
            pid = int(parts[1])
            os.waitpid(pid, 0)
            sys.stdout.write(f"reaped {pid}\n")
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
