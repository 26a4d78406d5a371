"""End to end: `continuum-payload demo` flies its perch mission, prints the summary, and its own
logs make a flight report that says what happened (one 60 s demo flight for both: each test ran
its own before, ≈ 40 s of suite time)."""

from __future__ import annotations

import csv
import html
import json
import math
import re
import subprocess
import tempfile
from pathlib import Path

import pytest

from testsupport.harness import run_cli
from testsupport.mavproxy import free_udp_port


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess[str],
                                                               Path]:
    """The demo's perch scenario, flown once: its CLI result and its log folder."""
    logs = tmp_path_factory.mktemp("demo") / "logs"
    r = run_cli("demo", "--duration", "60", "--plain", "--mavlink",
                f"udpout:127.0.0.1:{free_udp_port()}", "--log-dir", str(logs), timeout_s=90.0)
    return r, logs


def test_the_demo_perches_through_its_mission_and_summarises(
        flight: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    r, logs = flight
    assert r.returncode == 0, r.stderr[-2000:]
    assert any(logs.glob("*.tlog")), sorted(p.name for p in logs.iterdir())
    out = r.stdout
    assert "contact detected at t=" in out, out[-3000:]
    # the scenario ends the demo, not the 60 s cap (a fixed 30 s cut a late scenario mid-release)
    assert "ended: mission complete, arm stowed" in out, out[-3000:]
    assert "perch states: DEPLOY -> APPROACH -> CONTACT -> PERCHED -> RELEASE -> STOW -> IDLE" \
        in out
    assert "deadline misses:" in out and "MAVLink messages sent by the payload:" in out
    # After release and stow the estimate returns to zero with the true force (issue 15: it
    # stayed at 0.077 N, the observer's unobservable axial component). Bound 0.03 N: the
    # unloaded arm's estimate holds 0.001-0.01 N (0.05° IMU noise through the 10 Hz low-pass),
    # well under the contact release threshold (0.1 N) and the old residual.
    m = re.search(r"force after stow: (\d+\.\d+) N \(true (\d+\.\d+) N\)", out)
    assert m, out
    assert float(m.group(2)) == 0.0 and float(m.group(1)) < 0.03, m.group(0)


def test_the_report_of_a_demo_flight_shows_its_perch(
        flight: tuple[subprocess.CompletedProcess[str], Path], tmp_path: Path) -> None:
    demo, logs = flight
    assert demo.returncode == 0, demo.stderr[-2000:]
    # the app's logs carry what the report needs: a run record with its summary, and the
    # estimator's 1σ beside each sample
    (record,) = logs.glob("continuum-run-*.json")
    data = json.loads(record.read_text())
    assert "deadline_misses" in data["summary"]["loops"]["imu"]
    assert data["config"]["estimator"]["kind"] == "observer"
    (samples,) = logs.glob("continuum-samples-*.csv")
    with open(samples, newline="") as f:
        rows = list(csv.DictReader(f))
    sigma = [float(r["sigma_x_n"]) for r in rows if r["valid"] == "1"]
    assert sigma and all(math.isfinite(s) and s > 0 for s in sigma)

    page = tmp_path / "report.html"
    done = run_cli("report", str(logs), "--out", str(page), timeout_s=120.0)
    assert done.returncode == 0, done.stderr
    text = page.read_text(encoding="utf-8")
    summary = {html.unescape(k): html.unescape(v)
               for k, v in re.findall(r"<tr><th>(.*?)</th><td>(.*?)</td></tr>", text)}
    assert "ended: mission complete, arm stowed" in demo.stdout, demo.stdout[-3000:]
    assert summary["Contacts"].startswith("1: first at"), summary
    assert summary["Perch outcome"].startswith("perched, held"), summary
    assert "released, stowed, ended in IDLE" in summary["Perch outcome"], summary
    # the report's sequence is the app's own (the demo prints its perch log)
    states = re.search(r"perch states: (.*)", demo.stdout)
    assert states, demo.stdout
    flown = " → ".join(s for s in states.group(1).split(" -> ") if s != "IDLE")
    assert f"({flown})" in summary["Perch outcome"], (flown, summary)
    assert summary["Contact threshold"] == "0.2 N (from the run record's config)"
    assert summary["Deadline misses"].startswith("controller "), summary
    # (no claim on failsafes: on a loaded machine the IMU loop can stall past imu_stale_s, and
    # the report then rightly shows imu_stale)
    assert "Incomplete logs" not in text
    # the report's peak is the demo's own summary's: both the largest estimate while ARM_CONT
    # is 1, the report's from every sample-log row (100 Hz), the demo's from the estimates the
    # supervisor saw (50 Hz, a subset of them): never above the report's, and below it by at
    # most the force's change between two ticks the supervisor sees (more under a CPU hog)
    demo_peak = re.search(r"peak force \(estimated, while in contact\): (\d+\.\d+) N",
                          demo.stdout)
    report_peak = re.search(r"(\d+\.\d+) N while in contact", summary["Peak force"])
    assert demo_peak and report_peak, (demo.stdout, summary["Peak force"])
    peaks = float(demo_peak.group(1)), float(report_peak.group(1))
    assert peaks[1] - 0.1 <= peaks[0] <= peaks[1], peaks


def test_a_bad_gcs_url_exits_2_and_leaves_no_folder() -> None:
    before = set(Path(tempfile.gettempdir()).glob("continuum-demo-*"))
    r = run_cli("demo", "--duration", "1", "--mavlink", "serial:/dev/nope")
    assert r.returncode == 2 and "--mavlink" in r.stderr
    assert set(Path(tempfile.gettempdir()).glob("continuum-demo-*")) == before
