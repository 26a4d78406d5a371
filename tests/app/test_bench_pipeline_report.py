"""The pipeline benchmark's report: each issue-13 figure next to its target, and the deadline
misses in % of the loops' periods (the figures themselves are the benchmark's, not asserted)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

from payload_app.config import parse_config

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_pipeline.py"


def bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_pipeline_under_test", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def a_run(rss: float, hb: float | None, ready: float, cpu: float,
          p99: float | None = None) -> dict[str, Any]:
    run: dict[str, Any] = {"peak_rss_mb": rss, "launch_to_first_heartbeat_s": hb,
                           "launch_to_arm_ready_s": ready, "cpu_percent_of_one_core": cpu}
    if p99 is not None:
        run["latency_ms"] = {"matched": 100, "p50": 1.0, "p99": p99}
    return run


def test_summary_puts_each_target_next_to_the_median_and_range() -> None:
    b = bench()
    latency = [a_run(80.0, 0.8, 3.0, 7.0, p99=1.5), a_run(100.0, 0.9, 3.5, 7.5, p99=2.5)]
    nominal = [a_run(85.0, None, 3.2, 5.0), a_run(86.0, 1.2, 3.9, 6.5)]
    t = b.summary(latency, nominal)["targets"]
    assert set(t) == {"peak_rss_mb", "launch_to_first_heartbeat_s", "launch_to_arm_ready_s",
                      "cpu_percent_nominal", "latency_p99_ms"}
    assert t["peak_rss_mb"] == {"measured": {"median": 85.5, "min": 80.0, "max": 100.0},
                                "target_max": 90.0, "met": True}
    assert t["launch_to_first_heartbeat_s"]["measured"]["median"] == 0.9  # None left out
    assert t["launch_to_first_heartbeat_s"]["met"] is True
    assert t["cpu_percent_nominal"]["measured"]["median"] == 5.75  # nominal runs only
    assert t["latency_p99_ms"]["measured"]["median"] == 2.0
    assert t["latency_p99_ms"]["target_max"] == 2.0
    assert t["launch_to_arm_ready_s"]["target_max"] == 4.0


def test_the_cpu_by_thread_is_the_median_over_the_nominal_runs() -> None:
    nominal = [a_run(85.0, 0.8, 3.2, 5.0), a_run(86.0, 0.9, 3.9, 6.5), a_run(86.0, 0.9, 3.9, 6.0)]
    for run, imu in zip(nominal, (3.0, 4.0, 5.0), strict=True):
        run["cpu_percent_by_thread"] = {"imu-loop": imu, "arm-controller": 1.0}
    nominal[2]["cpu_percent_by_thread"]["log-writer"] = 0.6  # absent from the others: 0
    by_thread = bench().summary([], nominal)["cpu_percent_by_thread_nominal"]
    assert by_thread == {"imu-loop": 4.0, "arm-controller": 1.0, "log-writer": 0.0}


def test_a_scenario_that_did_not_run_has_no_verdict() -> None:
    t = bench().summary([], [])["targets"]
    assert all(v["measured"] is None and v["met"] is None for v in t.values())


def test_deadline_misses_are_a_percentage_of_each_loops_periods_since_ready() -> None:
    cfg = parse_config({"servos": {"control_rate_hz": 50.0}, "imu": {"rate_hz": 100.0}})
    summary = {"loops": {"controller": {"iterations": 900, "deadline_misses_since_ready": 5},
                         "imu": {"iterations": 1800, "deadline_misses_since_ready": 20},
                         "supervisor": {"iterations": 900}}}
    assert bench().miss_percent(summary, cfg, 10.0) == {"controller": 1.0, "imu": 2.0}
    assert bench().miss_percent(None, cfg, 10.0) == {}


def test_latency_matches_a_sample_stamped_before_its_frame_was_written_to_that_frame() -> None:
    # the app's frame clock stamps a sample with the frame grid at the earliest arrival seen,
    # a little before the rig's late-waking writer wrote most frames: the frame written
    # nearest the stamp is the sample's own, not the one 10 ms before it
    b = bench()
    frames = [1.0000, 1.0103, 1.0201, 1.0305]
    forces = [(1.0125, 1.0100), (1.0222, 1.0200), (1.0330, 1.0300)]  # (received, stamp)
    lat = b.latency(frames, forces)
    assert lat["matched"] == 3
    assert abs(lat["max"] - 2.5) < 1e-6  # 1.0330 - 1.0305, not 1.0330 - 1.0201
    assert lat["frame_to_sample"]["max"] < 0.0  # each stamp is before its frame's write


def test_latency_never_matches_a_frame_written_after_the_debug_vect_arrived() -> None:
    b = bench()
    frames = [1.0000, 1.0100]
    lat = b.latency(frames, [(1.0060, 1.0070)])  # nearest is 1.0100, written after receipt
    assert lat["matched"] == 1 and abs(lat["p50"] - 6.0) < 1e-6
