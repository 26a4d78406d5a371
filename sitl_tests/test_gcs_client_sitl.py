"""The ground side against a real ArduPilot SITL (ArduCopter): the app on SERIAL1, the Python
client and `continuum-payload gcs` on SERIAL2 (a second GCS link), so every command and reply
goes through ArduPilot's own routing. Runs only when ``ARDUPILOT_SITL_BIN`` names an
``arducopter`` SITL binary; skips otherwise (the setup is the one of test_ardupilot_sitl)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
from collections.abc import Iterator

import pytest

from mavlink_bridge.api import CommandResult
from payload_app.client import CommandDeniedError, PayloadClient
from payload_app.perch import PerchState
from sitl_tests import ardupilot as ap
from sitl_tests.test_ardupilot_sitl import Setup, setup  # noqa: F401 (the SITL + app fixture)
from testsupport.harness import REPO, run_cli
from testsupport.wait import wait_until


def serial2_url(s: Setup) -> str:
    return f"tcp:127.0.0.1:{s.sitl.user_gcs_port}"


@pytest.fixture
def client(setup: Setup) -> Iterator[PayloadClient]:  # noqa: F811
    # SITL's TCP ports take one client at a time: each test connects and leaves
    wait_until(lambda: not ap.port_free(setup.sitl.user_gcs_port), 30.0, "SERIAL2 listening",
               poll_s=0.1)
    with PayloadClient(serial2_url(setup), source_system=254, source_component=190) as c:
        c.connect(timeout_s=30.0)
        yield c


def gcs(s: Setup, *args: str, timeout_s: float = 90.0) -> subprocess.CompletedProcess[str]:
    return run_cli("gcs", *args, "--connect", serial2_url(s), "--plain", "--wait", "30",
                   timeout_s=timeout_s)


def test_the_client_finds_the_payload_through_ardupilot_and_commands_it(
        client: PayloadClient) -> None:
    assert client.payload_ids == (1, 191)
    snap = client.wait_telemetry(15.0, lambda t: t.complete)
    assert snap.perch_state is PerchState.IDLE
    assert client.set_configuration(25.0, 0.0, 1.0).result is CommandResult.ACCEPTED
    client.wait_telemetry(10.0, lambda t: abs(t.theta_deg - 25.0) < 2.0)
    with pytest.raises(CommandDeniedError, match="theta 170 deg outside"):
        client.set_configuration(170.0, 0.0, 1.0)
    assert client.param_set("PERCH_TIMEOUT", 30.0) == 30.0
    assert client.params()["PERCH_TIMEOUT"] == 30.0
    client.mode("stow")
    client.release_control()


def test_a_cancel_through_ardupilot_stops_the_move_with_a_hold(client: PayloadClient) -> None:
    """ArduPilot drops COMMAND_CANCEL: the client sees no CANCELLED and holds the arm with
    ARM_MODE hold, which ends the move CANCELLED."""
    import threading

    from mavlink_bridge.commands import CMD_ARM_SET_CONFIGURATION
    from payload_app.client import CommandCancelledError

    client.wait_telemetry(15.0, lambda t: t.complete)
    ended: list[BaseException | None] = []

    def move() -> None:
        try:
            client.set_configuration(60.0, 0.0, 12.0)
            ended.append(None)
        except BaseException as exc:  # handed to the test thread
            ended.append(exc)

    t = threading.Thread(target=move, daemon=True)
    t.start()
    client.wait_telemetry(15.0, lambda s: s.theta_deg > 5.0)
    report = client.cancel(CMD_ARM_SET_CONFIGURATION)
    t.join(30.0)
    assert report.confirmed == (), report  # the COMMAND_CANCEL never arrived
    assert report.fallbacks == ("ARM_MODE hold: ACCEPTED",), report
    assert ended and isinstance(ended[0], CommandCancelledError), ended
    theta = client.wait_telemetry(5.0, lambda s: True).theta_deg
    assert theta < 50.0, theta  # held on the way, far from 60 deg
    client.mode("stow")
    client.release_control()


def test_gcs_commands_reach_the_payload_through_ardupilot(setup: Setup) -> None:  # noqa: F811
    out = gcs(setup, "status", "--once", "--json")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["component_id"] == 191
    out = gcs(setup, "perch", "--threshold-n", "0.25", "--approach-theta-deg", "30")
    assert out.returncode == 0, out.stderr
    assert "ARM_PERCH: ACCEPTED" in out.stdout
    out = gcs(setup, "release")
    assert out.returncode == 0, out.stderr
    out = gcs(setup, "set-configuration", "--theta-deg", "170")
    assert out.returncode == 10 + CommandResult.DENIED, out.stderr


@pytest.mark.skipif(importlib.util.find_spec("MAVProxy") is None,
                    reason='MAVProxy is not installed (pip install --no-deps "mavproxy>=1.8.70")')
def test_the_mavproxy_module_commands_the_payload_through_ardupilot(
        setup: Setup) -> None:  # noqa: F811
    from testsupport.mavproxy import MavProxy

    mp = MavProxy(0, REPO, master=serial2_url(setup))
    try:
        mp.command("module load payload_app.mavproxy_payload")
        mp.wait_for("payload: found the continuum arm at 1:191", 30.0)
        mp.command("payload set 15 0 1")
        mp.wait_for("payload: ARM_SET_CONFIGURATION theta 15 deg, delta 0 deg, move_time 1 s:"
                    " ACCEPTED", 30.0)
        mp.command("payload param get PERCH_TIMEOUT")
        mp.wait_for("payload: PERCH_TIMEOUT = ", 15.0)
        mp.command("payload mode stow")
        mp.wait_for("payload: ARM_MODE stow: ACCEPTED", 30.0)
    finally:
        mp.close()
