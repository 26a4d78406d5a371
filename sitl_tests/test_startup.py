"""End to end: a start is "starting" (BOOT), not a failsafe; a truly silent IMU still raises
``imu_stale``, after ``failsafe.imu_startup_grace_s`` (issue 15, section 3); "Arm ready" comes
with no failsafe active.

Both run ``continuum-payload run`` against the mocked autopilot and watch from a GCS.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from payload_app.sim.mock_autopilot import MockAutopilot
from testsupport.harness import REPO, app_env, running_app, write_config
from testsupport.peer import GCS_IDS, Peer


def app_heartbeats(gcs: Peer, msgs: list) -> list[int]:
    return [m.system_status for m in msgs if m.get_type() == "HEARTBEAT" and gcs.from_app(m)]


def app_texts(gcs: Peer, msgs: list) -> list[str]:
    return [m.text for m in msgs if m.get_type() == "STATUSTEXT" and gcs.from_app(m)]


def test_a_normal_start_is_boot_then_active_with_no_imu_stale(tmp_path: Path) -> None:
    # imu_stale_s at its default (the harness raises it for loaded machines): the false alarm
    # came from counting the bring-up before the IMU loop (0.9-1.3 s under load) as staleness
    with running_app(tmp_path, "[failsafe]\nimu_stale_s = 0.5\n") as app:
        g = app.gcs
        ready_at = next(i for i, m in enumerate(g.seen) if m.get_type() == "STATUSTEXT"
                        and g.from_app(m) and "Arm ready" in m.text)
        # the old false alarm stayed EMERGENCY for recovery_s (1 s here) after ready
        g.pump(2.5)
        texts = app_texts(g, g.seen)
        assert not [t for t in texts if "imu_stale" in t], texts
        # nor heartbeat_lost: an autopilot not heard yet is start-up until LINK_TIMEOUT after
        # the link opened (it used to count from the service's creation: servo and IMU
        # bring-up first, seconds on a busy machine), and "Arm ready" waits for no failsafe
        assert not [t for t in texts if t.startswith("Failsafe")], texts
        before, after = app_heartbeats(g, g.seen[:ready_at]), app_heartbeats(g, g.seen[ready_at:])
        assert set(before) <= {mav.MAV_STATE_BOOT}, before
        assert after and mav.MAV_STATE_EMERGENCY not in after, after
        assert after[-1] == mav.MAV_STATE_ACTIVE, after


def test_an_imu_that_never_sends_raises_imu_stale_after_the_startup_grace(
        tmp_path: Path) -> None:
    grace_s = 2.0
    master, slave = os.openpty()  # a wired port with a silent sensor behind it
    ap = MockAutopilot(companion="tcpin:127.0.0.1:0", gcs=("udpin:127.0.0.1:0",), nav_leg_s=1.0)
    ap.start()
    proc = None
    try:
        cfg = write_config(tmp_path, ap.companion_url,
                           f'[imu]\ndriver = "bno08x-rvc"\nport = "{os.ttyname(slave)}"\n'
                           f"[failsafe]\nimu_stale_s = 0.5\nimu_startup_grace_s = {grace_s}\n")
        gcs = Peer(mavutil.mavlink_connection(f"udpout:127.0.0.1:{ap.link_port('gcs')}",
                                             source_system=GCS_IDS[0],
                                             source_component=GCS_IDS[1],
                                             dialect="ardupilotmega"))
        proc = subprocess.Popen(
            [sys.executable, "-m", "payload_app", "run", "--config", str(cfg), "--log-level",
             "WARNING"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env=app_env(tmp_path), cwd=REPO)
        t_start = time.monotonic()
        raised = gcs.wait_text("Failsafe imu_stale", 20.0)
        assert time.monotonic() - t_start >= grace_s
        assert raised.text.startswith("Failsafe imu_stale: hold; no IMU sample yet")
        age_s = float(raised.text.rsplit(" ", 2)[-2])
        assert age_s >= grace_s, raised.text
        at = next(i for i, m in enumerate(gcs.seen) if m is raised)
        before = app_heartbeats(gcs, gcs.seen[:at])
        # starting, not failsafe, until the failsafe: its EMERGENCY heartbeat may come just
        # before its STATUSTEXT (the text goes through the rate limit)
        while before and before[-1] == mav.MAV_STATE_EMERGENCY:
            before.pop()
        assert before and set(before) == {mav.MAV_STATE_BOOT}, before
        gcs.wait_status(mav.MAV_STATE_EMERGENCY, 3.0)
        assert "Arm ready" not in " ".join(app_texts(gcs, gcs.seen))
    finally:
        if proc is not None:
            proc.terminate()
            try:
                proc.communicate(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()
        ap.stop()
        os.close(master)
        os.close(slave)
