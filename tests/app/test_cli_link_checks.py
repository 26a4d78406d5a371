"""`check-config` refuses what `run` would refuse, and `run` says plainly when no autopilot is
ever heard. Real subprocesses of `python -m payload_app`."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from payload_app.config import config_warnings, parse_config

REPO = Path(__file__).resolve().parents[2]


def cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "payload_app", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def write_config(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "payload.toml"
    path.write_text(f'{body}\n[log]\ndirectory = "{tmp_path / "logs"}"\n')
    return path


@pytest.mark.parametrize("connection, expected", [
    ("udpout:127.0.0.1", "expected udpout:HOST:PORT"),
    ("bogus:://", "not a link we know"),
    ("tcp:127.0.0.1:0", "port 1-65535"),
])
def test_check_config_and_run_refuse_a_connection_the_link_cannot_parse(
        tmp_path: Path, connection: str, expected: str) -> None:
    path = write_config(tmp_path, f'[mavlink]\nconnection = "{connection}"\nparam_file = ""')
    for args in (("check-config", str(path)), ("run", "--config", str(path))):
        done = cli(*args)
        assert done.returncode == 2, done.stderr
        assert "bad config: mavlink.connection:" in done.stderr
        assert expected in done.stderr
        assert "Traceback" not in done.stderr


def test_check_config_and_run_refuse_real_servos_without_a_tendon_calibration(
        tmp_path: Path) -> None:
    path = write_config(tmp_path, '[servos]\ndriver = "dynamixel"\nport = "/dev/ttyUSB0"')
    for args in (("check-config", str(path)), ("run", "--config", str(path))):
        done = cli(*args)
        assert done.returncode == 2, done.stderr
        assert "servos.calibration_file: is required" in done.stderr
        assert "calibrate-tendons" in done.stderr


@pytest.mark.parametrize("baud", [100000, 19200, 4500000])
def test_check_config_and_run_refuse_a_servo_baud_the_sdk_or_the_xl430_cannot_use(
        tmp_path: Path, baud: int) -> None:
    # 100000: neither; 19200: the SDK only; 4500000: the XL430 only (run refused it at start)
    path = write_config(tmp_path, f'[servos]\ndriver = "dynamixel"\nport = "/dev/ttyUSB0"\n'
                        f'baud = {baud}\ncalibration_file = "tendons.json"')
    for args in (("check-config", str(path)), ("run", "--config", str(path))):
        done = cli(*args)
        assert done.returncode == 2, done.stderr
        assert f"bad config: servos.baud: {baud} is not a rate" in done.stderr
        assert "57600, 115200, 1000000" in done.stderr and "Traceback" not in done.stderr


def test_a_serial_device_that_does_not_exist_yet_is_a_warning_not_an_error(
        tmp_path: Path) -> None:
    # a USB autopilot or a udev name may appear after start-up: the link keeps reopening it
    path = write_config(tmp_path, '[mavlink]\nconnection = "/dev/ttyNOPE,921600"')
    done = cli("check-config", str(path))
    assert done.returncode == 0, done.stderr
    assert "warning: mavlink.connection: serial device /dev/ttyNOPE does not exist" in done.stderr


def test_config_warnings_are_empty_for_a_network_link() -> None:
    assert config_warnings(parse_config({"mavlink": {"connection": "tcp:127.0.0.1:5762"}})) == []


def test_run_with_a_link_that_never_opens_says_so_and_exits_3(tmp_path: Path) -> None:
    path = write_config(tmp_path, '[mavlink]\nconnection = "tcp:127.0.0.1:1"\n'
                                  'param_file = ""\nlink_timeout_s = 0.5')
    done = cli("run", "--config", str(path), "--duration", "2")
    assert done.returncode == 3, done.stderr
    err = done.stderr
    assert "WARNING payload_app: mavlink: cannot open tcp:127.0.0.1:1" in err
    assert "no autopilot heard on tcp:127.0.0.1:1" in err
    summary = json.loads(err.split("run summary: ", 1)[1].splitlines()[0])
    assert summary["link_state"] == {
        "url": "tcp:127.0.0.1:1", "connected": False, "ever_opened": False,
        "autopilot_heard": False, "last_error": summary["link_state"]["last_error"]}
    assert "Connection refused" in summary["link_state"]["last_error"]
    assert err.rstrip().endswith("the link never opened (cannot open tcp:127.0.0.1:1: "
                                 "[Errno 111] Connection refused)")


def test_run_refuses_a_negative_duration(tmp_path: Path) -> None:
    path = write_config(tmp_path, "")
    done = cli("run", "--config", str(path), "--duration", "-1")
    assert done.returncode == 2
    assert "--duration must be a time >= 0 s" in done.stderr
