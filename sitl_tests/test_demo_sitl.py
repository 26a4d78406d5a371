"""`continuum-payload demo --sitl PATH`: the perching demo with the real ArduCopter SITL as its
autopilot, started and stopped by the demo itself (needs ARDUPILOT_SITL_BIN; ≈ 95 s). The bar
is fixed at the perch waypoint: the contact comes from where SITL really flew the vehicle."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from sitl_tests import ardupilot as ap

SITL_BIN = ap.sitl_bin_or_skip()

from testsupport.harness import REPO, app_env  # noqa: E402

PERCH_ITEM_SEQ = 3  # NAV_SCRIPT_TIME perch in demo_sitl.sitl_perch_mission (0 = home)


def _payload_texts(log_dir: Path) -> list[str]:
    """The payload's STATUSTEXTs in its tlog (what it said about the mission), for a failure."""
    from pymavlink import mavutil

    texts = []
    for path in sorted(log_dir.glob("*.tlog")):
        log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
        while (m := log.recv_match(type="STATUSTEXT")) is not None:
            texts.append(m.text)
    return texts[-30:]


def test_the_demo_flies_a_perching_mission_on_sitl_and_ends_by_itself(tmp_path: Path) -> None:
    env = app_env(tmp_path)
    done = subprocess.run([sys.executable, "-m", "payload_app", "demo", "--sitl", SITL_BIN,
                           "--plain", "--log-dir", str(tmp_path / "logs")],
                          capture_output=True, text=True, env=env, cwd=REPO, timeout=420)
    out = done.stdout
    events = [line for line in out.splitlines() if "failsafe=ok" not in line][-40:]
    assert done.returncode == 0, (done.returncode, done.stderr[-3000:], events)
    summary = out[out.index("--- demo summary"):]
    events += _payload_texts(tmp_path / "logs")
    assert "contact detected" in summary, (summary, events)
    states = next(line for line in summary.splitlines() if line.startswith("perch states:"))
    assert "PERCHED -> RELEASE -> STOW -> IDLE" in states, (summary, events)
    # the contact was with the bar fixed at the waypoint, the vehicle there (SITL's
    # LOCAL_POSITION_NED at the CONTACT state) and the bar's true force on the tip
    assert re.search(r"^bar: fixed at .* at the perch waypoint", summary, re.M), summary
    touch = re.search(r"^bar contact at the waypoint: vehicle at N (\S+) E (\S+) D (\S+) m, "
                      r"(\S+) m from the waypoint, during mission item (\d+), true force "
                      r"(\S+) N", summary, re.M)
    assert touch, (summary, events)
    north, _east, down, off_m, seq, true_n = (float(v) for v in touch.groups())
    assert 9.5 < north < 10.5 and -5.5 < down < -4.5, summary
    assert off_m < 0.25 and true_n > 0.0, summary
    assert seq == PERCH_ITEM_SEQ, summary  # in the perch item, not on the way down
    assert "landed" in summary.splitlines()[-1], summary
    # SITL's scratch folder is gone, and so is SITL (no process runs from that folder)
    assert not list((tmp_path / "tmp").glob("continuum-sitl-*"))
    scratch = str(tmp_path / "tmp").encode()
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            assert scratch not in cmdline.read_bytes(), f"left running: {cmdline.parent.name}"
        except OSError:
            continue  # a process that ended meanwhile
    assert list((tmp_path / "logs").glob("*.tlog"))
