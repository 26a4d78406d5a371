"""`continuum-payload demo --sitl PATH`: the perching demo with the real ArduCopter SITL as its
autopilot, started and stopped by the demo itself (needs ARDUPILOT_SITL_BIN; ≈ 110 s). The bar
is fixed at the perch point: the contact comes from SITL flying the vehicle onto it, on the
mission's slow final leg with the arm deployed (nothing of the world moves the vehicle)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from sitl_tests import ardupilot as ap

SITL_BIN = ap.sitl_bin_or_skip()

from payload_app.cmd_demo import demo_config  # noqa: E402
from payload_app.demo_sitl import perch_point_seq, sitl_perch_mission  # noqa: E402
from testsupport.harness import REPO, app_env  # noqa: E402

#: the final leg onto the bar (its waypoint is the perch point), then the perch item
FINAL_LEG_SEQ = perch_point_seq(sitl_perch_mission(demo_config("unused")))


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
    # a readable message (a tuple's repr is cut short in pytest's report)
    said = "\n".join([summary, "--- events and payload texts:", *events])
    # (not "no contact detected", which holds the same words)
    assert re.search(r"^contact detected at", summary, re.M), said
    states = next(line for line in summary.splitlines() if line.startswith("perch states:"))
    assert "PERCHED -> RELEASE -> STOW -> IDLE" in states, said
    # the contact was with the bar fixed at the perch point, the vehicle there (SITL's
    # LOCAL_POSITION_NED at the CONTACT state), flown onto it by SITL on the final leg (or
    # just arrived: the perch item), and the bar's true force on the tip
    assert re.search(r"^bar: fixed at .* at the perch waypoint", summary, re.M), summary
    touch = re.search(r"^bar contact at the waypoint: vehicle at N (\S+) E (\S+) D (\S+) m, "
                      r"(\S+) m from the waypoint, during mission item (\d+), true force "
                      r"(\S+) N", summary, re.M)
    assert touch, said
    north, _east, down, off_m, seq, true_n = (float(v) for v in touch.groups())
    assert 9.5 < north < 10.5 and -5.5 < down < -4.5, summary
    assert off_m < 0.25 and true_n > 0.0, summary
    assert seq in (FINAL_LEG_SEQ, FINAL_LEG_SEQ + 1), summary  # not on the way in or down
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
