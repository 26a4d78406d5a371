"""End to end: `continuum-payload demo` flies its perch mission and prints the summary."""

from __future__ import annotations

import re
import socket
import tempfile
from pathlib import Path

from testsupport.harness import run_cli


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_demo_perches_through_its_mission_and_summarises(tmp_path: Path) -> None:
    port = free_udp_port()
    r = run_cli("demo", "--duration", "60", "--plain", "--mavlink", f"udpout:127.0.0.1:{port}",
                "--log-dir", str(tmp_path), timeout_s=90.0)
    assert r.returncode == 0, r.stderr[-2000:]
    assert any(tmp_path.glob("*.tlog")), sorted(p.name for p in tmp_path.iterdir())
    out = r.stdout
    assert "contact detected at t=" in out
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


def test_a_bad_gcs_url_exits_2_and_leaves_no_folder() -> None:
    before = set(Path(tempfile.gettempdir()).glob("continuum-demo-*"))
    r = run_cli("demo", "--duration", "1", "--mavlink", "serial:/dev/nope")
    assert r.returncode == 2 and "--mavlink" in r.stderr
    assert set(Path(tempfile.gettempdir()).glob("continuum-demo-*")) == before
