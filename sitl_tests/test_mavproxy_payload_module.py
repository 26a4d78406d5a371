"""The MAVProxy module (``module load payload_app.mavproxy_payload``) with MAVProxy as a
subprocess against the demo (the app on emulated hardware behind the mocked autopilot, whose
GCS link MAVProxy listens on): the arm found, moved, refused, perched and cancelled, a
parameter set, all with no raw command numbers. Skips only if MAVProxy is not installed."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest

from sitl_tests.harness import REPO, app_env

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("MAVProxy") is None,
    reason='MAVProxy is not installed (pip install --no-deps "mavproxy>=1.8.70")',
)

from tests.mavlink.mavproxy import MavProxy, free_udp_port  # noqa: E402


@pytest.fixture(scope="module")
def mavproxy(tmp_path_factory: pytest.TempPathFactory) -> Iterator[MavProxy]:
    tmp = tmp_path_factory.mktemp("mavproxy-module")
    port = free_udp_port()
    demo = subprocess.Popen(
        [sys.executable, "-m", "payload_app", "demo", "--scenario", "idle", "--duration",
         "150", "--plain", "--log-dir", str(tmp / "logs"), "--mavlink",
         f"udpout:127.0.0.1:{port}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=app_env(tmp),
        cwd=REPO)
    mp = MavProxy(port, REPO)  # MAVProxy runs in the repository: the package is importable
    try:
        mp.command("module load payload_app.mavproxy_payload")
        mp.wait_for("Loaded module payload_app.mavproxy_payload")
        mp.wait_for("payload: found the continuum arm at 1:191", 40.0)
        end = time.monotonic() + 60.0
        while True:  # the demo's service answers commands once it is ready (ACTIVE)
            mp.command("payload status")
            line = mp.wait_for("payload 1:191:", 10.0)
            if "ACTIVE" in line or time.monotonic() > end:
                break
            time.sleep(1.0)
        assert "ACTIVE" in line, line
        yield mp
    finally:
        mp.close()
        demo.terminate()
        try:
            demo.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            demo.kill()
            demo.communicate()


def test_payload_set_moves_the_arm_and_reports_the_final_result(mavproxy: MavProxy) -> None:
    mavproxy.command("payload set 20 0 1")
    mavproxy.wait_for("payload: ARM_SET_CONFIGURATION in progress")
    mavproxy.wait_for("payload: ARM_SET_CONFIGURATION theta 20 deg, delta 0 deg, move_time 1 s:"
                      " ACCEPTED", 20.0)
    mavproxy.command("payload status")
    line = mavproxy.wait_for("payload 1:191:")
    theta = float(line.split("theta ")[1].split(" deg")[0])
    # bent from straight; not exactly 20°: in the demo the bent arm may lean on the bar
    assert 10.0 < theta < 25.0, line


def test_payload_set_out_of_range_is_denied_with_the_payloads_reason(mavproxy: MavProxy) -> None:
    mavproxy.command("payload set 170")
    line = mavproxy.wait_for("payload: ARM_SET_CONFIGURATION theta 170 deg", 20.0)
    assert "DENIED (THETA_RANGE" in line
    assert 'the payload says "ARM_SET_CONFIGURATION denied: theta 170 deg outside 0..90 deg"' \
        in line


def test_payload_perch_uses_the_payloads_defaults_and_cancel_stops_it(
        mavproxy: MavProxy) -> None:
    mavproxy.command("payload perch")
    mavproxy.wait_for("payload: reading the payload's PERCH_CONT_THR, PERCH_APPR_TH, "
                      "PERCH_APPR_DL")
    mavproxy.wait_for("payload: ARM_PERCH in progress", 20.0)
    mavproxy.command("payload cancel")
    mavproxy.wait_for("payload: COMMAND_CANCEL sent for ARM_PERCH")
    # the mocked autopilot drops COMMAND_CANCEL as ArduPilot does: the module aborts instead
    mavproxy.wait_for("payload: no CANCELLED came back (ArduPilot drops COMMAND_CANCEL): "
                      "sending ARM_PERCH abort", 10.0)  # the payload's own abort action
    line = mavproxy.wait_for("payload: ARM_PERCH start, contact_threshold 0.25 N", 20.0)
    # (0.25 N: the demo's perch.contact_threshold_n) the abort, of the same command id, ends it
    assert "superseded by a newer ARM_PERCH" in line, line
    mavproxy.wait_for("payload: ARM_PERCH abort: ACCEPTED", 30.0)


def test_payload_param_set_and_mode(mavproxy: MavProxy) -> None:
    mavproxy.command("payload param set PERCH_TIMEOUT 45")
    mavproxy.wait_for("payload: PERCH_TIMEOUT = 45 s", 10.0)
    mavproxy.command("payload mode stow")
    mavproxy.wait_for("payload: ARM_MODE stow: ACCEPTED", 30.0)
    mavproxy.command("payload control release")
    mavproxy.wait_for("payload: ARM_CONTROL release: ACCEPTED", 10.0)
