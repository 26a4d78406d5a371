"""What a user expects of any command line: --version, help that says what options do,
messages in the flags' units, a quiet end when the reader goes away, a log level that works,
and one meaning of `--duration 0`. Real subprocesses of `python -m payload_app`."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from testsupport.wait import wait_until

REPO = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-m", "payload_app"]


def cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


def test_version_prints_the_package_version() -> None:
    done = cli("--version")
    assert done.returncode == 0
    assert done.stdout.startswith("continuum-payload ")


def test_each_command_is_registered_by_the_module_cli_names_for_it() -> None:
    from payload_app.cli import COMMANDS, build_parser

    def commands(parser: Any) -> list[str]:
        sub = next(a for a in parser._actions if a.dest == "command")
        return list(sub.choices)

    assert commands(build_parser()) == list(COMMANDS)
    for name in COMMANDS:  # a named command: its module alone
        assert commands(build_parser([name, "--help"])) == [name]
    assert commands(build_parser(["--help"])) == list(COMMANDS)
    assert commands(build_parser(["no-such-command"])) == list(COMMANDS)


def test_run_imports_no_other_command_and_no_package_metadata() -> None:
    code = ("import sys; from payload_app.cli import build_parser; build_parser(['run']); "
            "print(sorted(m for m in sys.modules if m.startswith('payload_app.cmd_') "
            "or m == 'importlib.metadata'))")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "['payload_app.cmd_run']"


def test_a_typo_lists_every_command() -> None:
    done = cli("rnu")
    assert done.returncode == 2
    assert "invalid choice: 'rnu'" in done.stderr and "calibrate-tendons" in done.stderr


def test_model_refuses_a_negative_theta_in_degrees_not_radians() -> None:
    done = cli("model", "--theta-deg", "-5")
    assert done.returncode == 2
    assert "--theta-deg must be >= 0 deg" in done.stderr and "got -5" in done.stderr
    assert "rad" not in done.stderr


def test_model_refuses_a_theta_beyond_the_arm_limit_in_degrees() -> None:
    done = cli("model", "--theta-deg", "500")
    assert done.returncode == 2
    assert "at most arm.theta_max_deg = 90 deg, got 500" in done.stderr


def test_a_reader_that_goes_away_ends_the_command_without_a_traceback() -> None:
    proc = subprocess.Popen([*CLI, "model", "--theta-deg", "30", "--json"], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.read(10)
    proc.stdout.close()  # like `| head -c 10`
    err = proc.stderr.read().decode()
    proc.wait(timeout=30)
    assert "Traceback" not in err and "BrokenPipeError" not in err
    assert err == ""


def test_help_texts_say_what_the_options_do() -> None:
    demo = " ".join(cli("demo", "--help").stdout.split())
    assert "{perch,idle}" in demo and "flies nothing" in demo and "perches" in demo
    validate = " ".join(cli("validate", "--help").stdout.split())
    assert "default validation.md" in validate
    calibrate = cli("calibrate-tendons", "--help").stdout
    assert "``" not in calibrate and ":class:" not in calibrate
    assert "servos.calibration_file" in calibrate


def test_log_level_debug_shows_more_than_info(tmp_path: Path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[mavlink]\nconnection = "udpout:127.0.0.1:9"\nparam_file = ""\n'
                   f'[log]\ndirectory = "{tmp_path}"\n')
    debug = cli("run", "--config", str(cfg), "--duration", "0.5", "--log-level", "DEBUG")
    info = cli("run", "--config", str(cfg), "--duration", "0.5", "--log-level", "INFO")
    assert " DEBUG payload_app: start-up: servos up after" in debug.stderr
    assert " DEBUG " not in info.stderr


def test_demo_refuses_a_negative_duration() -> None:
    done = cli("demo", "--duration", "-1")
    assert done.returncode == 2
    assert "--duration must be a time >= 0 s" in done.stderr


def test_demo_duration_0_runs_until_signalled_like_run(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([*CLI, "demo", "--duration", "0", "--plain", "--scenario", "idle",
                             "--mavlink", "udpout:127.0.0.1:9", "--log-dir", str(tmp_path)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    lines: queue.Queue[str] = queue.Queue()
    first: list[str] = []
    reader = threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout],
                              daemon=True)
    reader.start()
    try:
        # up and running first (a busy machine took > 6 s to import, and the SIGINT then hit
        # the imports), then running for a while by itself
        def running() -> bool:
            assert proc.poll() is None, (first, proc.poll())
            try:
                first.append(lines.get(timeout=0.5))
            except queue.Empty:
                pass
            return any("until Ctrl-C" in line for line in first)

        wait_until(running, 60.0, "the demo to say it runs until Ctrl-C", poll_s=0.0)
        time.sleep(3.0)
        assert proc.poll() is None, "demo --duration 0 ended by itself"
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
        reader.join(10)
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    out = "".join(first) + "".join(lines.get() for _ in range(lines.qsize()))
    assert proc.returncode == 0, err
    assert "until Ctrl-C" in out and "--- demo summary" in out


def test_ctrl_c_before_a_command_is_running_exits_130_without_a_traceback(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    import payload_app.cmd_model as cmd_model
    from payload_app.cli import EXIT_INTERRUPTED, main

    def interrupted(_args: object) -> int:
        raise KeyboardInterrupt

    monkeypatch.setattr(cmd_model, "main", interrupted)
    assert main(["model", "--theta-deg", "10"]) == EXIT_INTERRUPTED == 130
    err = capsys.readouterr().err
    assert err == "continuum-payload: interrupted\n"


def test_demo_sitl_with_a_path_that_is_no_binary_says_so_and_exits_2(tmp_path: Path) -> None:
    done = subprocess.run([*CLI, "demo", "--sitl", str(tmp_path / "nope"), "--plain"],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "--sitl" in done.stderr and "no such file" in done.stderr
    assert "Traceback" not in done.stderr
