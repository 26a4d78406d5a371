"""End to end from the ground: the Python client and `continuum-payload gcs` against the app
(emulated hardware) behind the mocked autopilot, on the autopilot's GCS link, so every command
and every reply goes through the autopilot's routing."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from mavlink_bridge.api import CommandResult, Health
from payload_app.client import CommandDeniedError, PayloadClient
from payload_app.perch import PerchState
from sitl_tests.harness import REPO, App, app_env, run_cli, running_app


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[App]:
    with running_app(tmp_path_factory.mktemp("gcs")) as a:
        yield a


def gcs_url(app: App) -> str:
    return f"udpout:127.0.0.1:{app.autopilot.link_port('gcs')}"


def gcs(app: App, *args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    return run_cli("gcs", *args, "--connect", gcs_url(app), "--plain", timeout_s=timeout_s)


@pytest.fixture
def client(app: App) -> Iterator[PayloadClient]:
    # its own ids: the harness's GCS (255:190) holds no lock, but keep the two apart
    with PayloadClient(gcs_url(app), source_system=254, source_component=190) as c:
        c.connect(timeout_s=15.0)
        # a loaded machine can starve the mocked autopilot's heartbeat into a short failsafe
        # (EMERGENCY, commands DENIED): not what these tests test
        c.wait_telemetry(30.0, lambda t: t.health is Health.ACTIVE)
        yield c
        c.release_control()


def test_the_client_finds_the_payload_through_the_autopilot_and_moves_the_arm(
        client: PayloadClient) -> None:
    assert client.payload_ids == (1, 191)
    snap = client.wait_telemetry(10.0, lambda s: s.complete)
    assert snap.perch_state is PerchState.IDLE
    reply = client.set_configuration(20.0, 90.0, 1.0)
    assert reply.result is CommandResult.ACCEPTED
    moved = client.wait_telemetry(10.0, lambda s: abs(s.theta_deg - 20.0) < 2.0)
    assert abs(moved.delta_deg - 90.0) < 5.0
    assert client.param_get("PERCH_TIMEOUT") == 20.0  # the harness config's perch.timeout_s
    with pytest.raises(CommandDeniedError, match="theta 170 deg outside"):
        client.set_configuration(170.0, 0.0, 1.0)
    client.mode("stow")
    client.wait_telemetry(10.0, lambda s: abs(s.theta_deg) < 2.0)


def test_gcs_status_once_json_is_one_complete_snapshot(app: App) -> None:
    out = gcs(app, "status", "--once", "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert (doc["system_id"], doc["component_id"]) == (1, 191)
    assert doc["complete"] and doc["health_name"] == "ACTIVE"
    assert doc["perch_state_name"] in {s.name for s in PerchState}
    assert len(doc["force_base_n"]) == 3 and all(math.isfinite(v) for v in doc["force_base_n"])


def test_gcs_perch_and_release_end_accepted_with_progress(app: App) -> None:
    out = gcs(app, "perch", "--threshold-n", "0.25", "--approach-theta-deg", "30")
    assert out.returncode == 0, out.stderr
    assert "perch: in progress" in out.stdout and "ARM_PERCH: ACCEPTED" in out.stdout
    doc = json.loads(gcs(app, "status", "--once", "--json").stdout)
    assert doc["perch_state_name"] == "PERCHED" and doc["contact"]
    out = gcs(app, "release")
    assert out.returncode == 0, out.stderr
    doc = json.loads(gcs(app, "status", "--once", "--json").stdout)
    assert doc["perch_state_name"] == "IDLE"


def test_gcs_exit_codes_follow_the_mav_result(app: App) -> None:
    out = gcs(app, "set-configuration", "--theta-deg", "170")
    assert out.returncode == 10 + CommandResult.DENIED, out.stderr
    assert "theta 170 deg outside 0..90 deg" in out.stderr
    out = gcs(app, "release")  # nothing to release while IDLE
    assert out.returncode == 10 + CommandResult.DENIED, out.stderr
    assert "WRONG_STATE" in out.stderr


def test_after_a_gcs_action_another_ground_station_may_command_at_once(
        app: App, client: PayloadClient) -> None:
    out = gcs(app, "set-configuration", "--theta-deg", "10", "--move-time-s", "0.5")
    assert out.returncode == 0, out.stderr
    # the command line released the control lock its command took (else: LOCKED)
    assert client.set_configuration(12.0, 0.0, 0.5).result is CommandResult.ACCEPTED


def test_gcs_cancel_stops_a_running_perch(app: App, tmp_path: Path) -> None:
    perch = subprocess.Popen(
        [sys.executable, "-m", "payload_app", "gcs", "perch", "--connect", gcs_url(app),
         "--plain", "--threshold-n", "40"],  # far above what the bar gives: never perches
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=app_env(tmp_path),
        cwd=REPO)
    try:
        assert perch.stdout is not None
        end = time.monotonic() + 30.0
        line = ""
        while "in progress" not in line and time.monotonic() < end:
            line = perch.stdout.readline()
        assert "in progress" in line
        out = gcs(app, "cancel", "--command", "perch")
        assert out.returncode == 0, out.stderr
        # the mocked autopilot drops COMMAND_CANCEL as ArduPilot does: the payload's own abort,
        # whose ACCEPTED the waiting `gcs perch` (same ids) must not take for "perched"
        assert "ARM_PERCH abort: ACCEPTED" in out.stdout, out.stdout
        _o, err = perch.communicate(timeout=30.0)
        assert perch.returncode == 10 + CommandResult.CANCELLED, err
    finally:
        if perch.poll() is None:
            perch.kill()
            perch.communicate()
    gcs(app, "mode", "stow")


def test_gcs_status_live_prints_a_line_a_second_off_a_terminal(app: App) -> None:
    out = gcs(app, "status", "--duration", "3")
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("1:191 ")]
    assert 2 <= len(lines) <= 4, out.stdout
    assert "perch=" in lines[-1] and "|F|" in lines[-1]


def test_gcs_params_and_param_set(app: App) -> None:
    out = gcs(app, "params", "--json")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["PERCH_TIMEOUT"] == 20.0
    out = gcs(app, "param", "set", "PERCH_TIMEOUT", "25")
    assert out.returncode == 0 and "PERCH_TIMEOUT = 25 s" in out.stdout, out.stderr
    out = run_cli("gcs", "param", "set", "PERCH_TIMEOUT", "9999")  # refused before connecting
    assert out.returncode == 2 and "outside [1, 600] s" in out.stderr
