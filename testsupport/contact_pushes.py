"""Contacts pushed on the arm at rest in the emulated world, and when the running app decides.

Shared by ``sitl_tests/test_free_moves.py`` (asserts: every push is a contact, and it ends
when the push does) and ``benchmarks/bench_free_moves.py --contacts N`` (prints the latency).
The app runs as on a companion computer, ``continuum-payload run`` with its real drivers
against the rig (:class:`payload_app.sim.rig.EmulatedRig`: emulated servos with the arm plant,
the BNO08x on a pty, the mocked autopilot) in this process, so the world's force is this
process's to set (:meth:`payload_app.sim.world.SimWorld.push`) and its true value to watch.
The arm carries the demo's 40 g tip mass; the product's contact thresholds decide (0.3 N on,
0.15 N off, ``estimator.contact_debounce_s`` on, ``contact_release_debounce_s`` off).

Each push: the arm goes to a random bent pose (θ 10–40°, any δ), settles, and the world pushes
its tip against the bending direction, in the bending plane, ramping to ``force_n`` (0.5 N) in
``ramp_s``, held, then let go. The onset is the push's start; the crossing is when the true
force (the world's, what the plant carries) first reaches the app's contact threshold. The
app's decision is the first sample of its sample log (``continuum-samples-*.csv``, read with
the product's reader) marked in contact after the onset, at that IMU sample's time (the same
monotonic clock; the estimate is made within ≈ 1 ms of it, ``bench_pipeline.py``).
"""

from __future__ import annotations

import contextlib
import math
import os
import random
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from estimation.replay import read_log_arrays
from mavlink_bridge.commands import CMD_ARM_SET_CONFIGURATION
from payload_app.cmd_demo import DEMO_CONFIG
from payload_app.config import EstimatorConfig
from payload_app.sim.rig import EmulatedRig
from testsupport.harness import start_app, supervised_app

#: the rig's threads above the app's SCHED_FIFO 10 (as the e2e free moves' autopilot)
from testsupport.peer import GCS_IDS, Peer
from testsupport.wait import for_duration

#: the rig's threads above the app's SCHED_FIFO 10 (as the e2e free moves' autopilot)
RIG_RT_PRIORITY = 20


@dataclass
class PushFigures:
    pushes: int = 0
    detected: int = 0  # pushes the app marked in contact while they lasted
    released: int = 0  # pushes after which the contact ended once let go
    threshold_n: float = 0.0
    debounce_s: float = 0.0
    fast_sigma: float = 0.0  # estimator.contact_fast_sigma (0: the confident path off)
    fast_debounce_s: float = 0.0
    #: per push (s): the app's decision after the onset, after the threshold crossing
    from_onset_s: list[float] = field(default_factory=list)
    from_crossing_s: list[float] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for key in ("from_onset_s", "from_crossing_s"):
            x = np.array(d.pop(key)) * 1e3
            name = key.replace("_s", "_ms")
            d[name] = ({"p50": round(float(np.percentile(x, 50)), 1),
                        "p95": round(float(np.percentile(x, 95)), 1),
                        "max": round(float(x.max()), 1)} if x.size else None)
        return d


def push_config(realtime: bool = False, estimator: dict[str, float] | None = None
                ) -> dict[str, dict[str, Any]]:
    """The demo's config in free air (no bar: the world's push is the only contact), with the
    product's own contact thresholds (the demo lowers them), and ``estimator``'s keys over
    them (e.g. ``contact_debounce_s``, ``contact_fast_sigma``)."""
    data = {k: dict(v) for k, v in DEMO_CONFIG.items()}
    data["sim"] = {**data.get("sim", {}), "bar": False}
    product = EstimatorConfig()
    data["estimator"] = {**data.get("estimator", {}),
                         "contact_threshold_n": product.contact_threshold_n,
                         "release_threshold_n": product.release_threshold_n}
    data["estimator"].update(estimator or {})
    if realtime:
        data["realtime"] = {"sched_policy": "fifo", "sched_priority": 10}
    return data


def push_contacts(work: Path, n_pushes: int, *, force_n: float = 0.5, ramp_s: float = 0.02,
                  hold_s: float = 0.4, seed: int = 12, realtime: bool = False,
                  estimator: dict[str, float] | None = None) -> PushFigures:
    """Run the app against a rig and push ``n_pushes`` times (see the module docstring).
    ``realtime``: the app at SCHED_FIFO, and the rig's threads (started here: they stand for
    hardware, which a busy computer does not slow down) above it, where permitted."""
    old = os.sched_getscheduler(0), os.sched_getparam(0)
    if realtime:
        with contextlib.suppress(PermissionError):
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(RIG_RT_PRIORITY))
    try:
        return _push_contacts(work, n_pushes, force_n, ramp_s, hold_s, seed, realtime,
                              estimator)
    finally:
        with contextlib.suppress(PermissionError):
            os.sched_setscheduler(0, *old)


def _push_contacts(work: Path, n_pushes: int, force_n: float, ramp_s: float, hold_s: float,
                   seed: int, realtime: bool, estimator: dict[str, float] | None
                   ) -> PushFigures:
    rng = random.Random(seed)
    work.mkdir(parents=True, exist_ok=True)
    log_dir = work / "logs"
    with EmulatedRig(push_config(realtime, estimator)) as rig:
        assert rig.autopilot is not None and rig.world is not None
        world = rig.world
        est = rig.cfg.estimator
        fig = PushFigures(pushes=n_pushes, threshold_n=est.contact_threshold_n,
                          debounce_s=est.contact_debounce_s,
                          fast_sigma=est.contact_fast_sigma,
                          fast_debounce_s=est.contact_fast_debounce_s)
        gcs = Peer(mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{rig.autopilot.link_port('gcs')}", source_system=GCS_IDS[0],
            source_component=GCS_IDS[1], dialect="ardupilotmega"))
        proc = start_app(rig.write_app_config(log_dir), work)
        windows: list[tuple[float, float | None, float]] = []  # onset, crossing, let go
        try:
            with supervised_app(proc, lambda: gcs.wait_text("Arm ready", 30.0)):
                gcs.pump(1.0)  # the initial tare
                for _ in range(n_pushes):
                    theta = rng.uniform(10.0, 40.0)
                    delta = rng.uniform(-180.0, 180.0)
                    gcs.command(CMD_ARM_SET_CONFIGURATION, theta, delta, 0.5)
                    gcs.wait(lambda m: m.get_type() == "COMMAND_ACK" and gcs.from_app(m)
                             and m.command == CMD_ARM_SET_CONFIGURATION
                             and m.result != mav.MAV_RESULT_IN_PROGRESS, 10.0,
                             "final COMMAND_ACK of ARM_SET_CONFIGURATION")
                    gcs.pump(0.8)  # settle: the low-pass and the contact flag at rest
                    d = math.radians(delta)
                    onset = time.monotonic()
                    world.push([-force_n * math.cos(d), -force_n * math.sin(d), 0.0], ramp_s)
                    crossing = None
                    for _ in for_duration(ramp_s + 0.25):  # the world's true force
                        if crossing is None and world.true_force_n >= est.contact_threshold_n:
                            crossing = time.monotonic()
                        time.sleep(0.001)
                    gcs.pump(max(0.0, hold_s - 0.25))
                    let_go = time.monotonic()
                    world.push([0.0, 0.0, 0.0], ramp_s)
                    windows.append((onset, crossing, let_go))
                    gcs.pump(1.0)
        finally:
            gcs.conn.close()  # its socket, not left to the garbage collector
        logs = sorted(log_dir.glob("continuum-samples-*.csv"))
        if not logs:
            raise AssertionError(f"the app wrote no sample log in {log_dir}")
        arr = read_log_arrays(logs[-1], extra_columns=("contact",))
    t = np.asarray(arr.t_s, dtype=float)
    contact = np.asarray(arr.extra["contact"], dtype=float) > 0.5
    for k, (onset, crossing, let_go) in enumerate(windows):
        end = windows[k + 1][0] if k + 1 < len(windows) else math.inf
        during = (t >= onset) & (t <= let_go)
        hits = t[during & contact]
        if hits.size:
            fig.detected += 1
            fig.from_onset_s.append(float(hits[0] - onset))
            if crossing is not None:
                fig.from_crossing_s.append(float(hits[0] - crossing))
        after = (t > let_go + 0.5) & (t < end)
        if after.any() and not contact[after].any():
            fig.released += 1
    return fig
