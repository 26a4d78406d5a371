"""End-to-end harness: the app as a subprocess from a config, a mocked autopilot, a GCS.

Everything is observed from the outside: MAVLink in and out through the mocked autopilot's
routing (the GCS is a plain pymavlink peer on a UDP link of the autopilot), the process's exit
code and stderr.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink import mavutil

from payload_app.cmd_demo import DEMO_CONFIG
from payload_app.config import SimConfig, to_toml
from payload_app.sim.mock_autopilot import MockAutopilot
from testsupport.peer import Peer
from testsupport.wait import for_duration

REPO = Path(__file__).resolve().parents[1]

#: What the e2e tests change of the demo's config (``DEMO_CONFIG``, = configs/demo.toml): where
#: the app talks and logs, faster telemetry, shorter moves and timeouts, and the tolerances a
#: loaded machine needs. ``{connection}`` and ``{log_dir}`` are filled in by ``str.format``.
E2E_OVERRIDES: dict[str, dict[str, Any]] = {
    "estimator": {
        # an attitude stream starved past the product's 1 s under a CPU hog (the SITL flight
        # raised estimator_invalid): not what these tests test
        "valid_timeout_s": 3.0,
    },
    "mavlink": {"connection": "{connection}", "angles_rate_hz": 10.0, "state_rate_hz": 10.0,
                "link_timeout_s": 2.0},
    "perch": {"move_time_s": 1.0, "timeout_s": 20.0},
    "failsafe": {
        "recovery_s": 1.0,
        "shutdown_timeout_s": 3.0,
        # a loaded CI machine starves the emulators: 1.52 s seen in the ArduPilot SITL flight
        # with a CPU hog per core and two test workers (SITL, two apps). Not what these tests
        # test; the IMU failsafe tests give their own shorter value or a longer outage
        "imu_stale_s": 3.0,
        # the same for the emulated servos' replies (the product's 3 in a row is 60 ms at 50 Hz)
        "servo_fault_after_failures": 10,
    },
    "log": {"directory": "{log_dir}", "max_total_mb": 500.0},  # the demo keeps 50 MB
    "sim": {"approach_time_s": 2.0,
            # the demo's is 1 cm longer for its tip mass's sag; these tests' arm has none
            "approach_distance_m": SimConfig().approach_distance_m},
    # The demo's 40 g tip mass stays out of the shared base: `continuum-payload estimate`
    # replays a sample log with the paper's massless arm (it takes no arm config), and the
    # replay test compares it with the service. Tests of the self-load add it themselves.
    "arm": {"tip_mass_kg": 0.0},
}
BASE_CONFIG = to_toml({name: {**DEMO_CONFIG.get(name, {}), **E2E_OVERRIDES.get(name, {})}
                       for name in {**DEMO_CONFIG, **E2E_OVERRIDES}})


#: How long the mocked autopilot flies each NAV item in these tests. Over two periods of the
#: 1 Hz MISSION_CURRENT the app asks for: a 1 s take-off under a CPU hog went by between two
#: MISSION_CURRENTs, and the DO item after it never ran (the app saw 0 -> 3). Real legs are
#: longer; the README says a NAV item shorter than that period can be missed.
NAV_LEG_S = 2.5


def app_env(tmp: Path | None = None) -> dict[str, str]:
    """The environment an app or demo subprocess runs in. With ``tmp`` (a test's own folder)
    its temporary files (the emulators' pty folders) go under ``tmp/tmp``, so an app the test
    kills with SIGKILL, which cannot clean up, leaves nothing outside the test's folder."""
    env = dict(os.environ)
    if tmp is not None:
        (tmp / "tmp").mkdir(parents=True, exist_ok=True)
        env["TMPDIR"] = str(tmp / "tmp")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def start_app(config: Path, work: Path, log_level: str = "INFO") -> subprocess.Popen[str]:
    """``continuum-payload run --config CONFIG`` in the background, its stderr in
    ``work/app.err`` (the test's folder, kept for a look after a failure)."""
    return subprocess.Popen([sys.executable, "-m", "payload_app", "run", "--config",
                             str(config), "--log-level", log_level], cwd=REPO,
                            env=app_env(work), stdout=subprocess.DEVNULL,
                            stderr=(work / "app.err").open("w"), text=True)


def stop_app(proc: subprocess.Popen[str] | None, timeout_s: float = 20.0) -> None:
    """SIGTERM, then SIGKILL if it has not ended within ``timeout_s``."""
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)


def run_cli(*args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "payload_app", *args], capture_output=True,
                          text=True, env=app_env(), timeout=timeout_s, cwd=REPO)


def tlog_messages(log_dir: Path, kind: str | None = None) -> list[Any]:
    """The messages (all, or those of type ``kind``) of the app's tlogs in ``log_dir``, in and
    out, in order. Each has ``_timestamp`` (UNIX s, when the app logged it) and
    ``get_msgbuf()`` (its bytes as sent or received). Read with pymavlink's ardupilotmega
    dialect, so our own ARM_STATUS shows as ``UNKNOWN_31010``."""
    out = []
    for path in sorted(log_dir.glob("*mavlink*.tlog")):
        log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
        while True:
            msg = log.recv_match(type=kind)
            if msg is None:
                break
            if msg.get_type() != "BAD_DATA":
                out.append(msg)
        log.close()
    return out


@dataclass(frozen=True)
class ParamList:
    """What a GCS got of a component's parameters: ``first_pass`` distinct names after the
    PARAM_REQUEST_LIST alone, ``values`` (name → PARAM_VALUE) after the re-requests too."""

    count: int
    first_pass: int
    values: dict[str, Any]


def request_param_list(g: Peer, target: tuple[int, int], count: int, *,
                       first_pass_s: float = 15.0, rounds: int = 3) -> ParamList:
    """PARAM_REQUEST_LIST to ``target`` (``count`` parameters expected), then, as GCSs (QGC,
    MAVSDK) do when a router thins the burst, PARAM_REQUEST_READ by index for each index not
    heard yet, ``rounds`` times."""
    def heard() -> list[Any]:
        return [m for m in g.seen[first:] if m.get_type() == "PARAM_VALUE"
                and (m.get_srcSystem(), m.get_srcComponent()) == target]

    first = g.mark()
    g.conn.mav.param_request_list_send(*target)
    names: set[str] = set()
    for _ in for_duration(first_pass_s):
        if len(names) >= count:
            break
        g.pump(0.2)
        names = {m.param_id for m in heard()}
    first_pass = len(names)
    for _round in range(rounds):
        missing = sorted(set(range(count)) - {m.param_index for m in heard()})
        if not missing:
            break
        for idx in missing:
            g.conn.mav.param_request_read_send(*target, b"", idx)
            g.pump(0.05)
        g.pump(1.0)
    return ParamList(count, first_pass, {m.param_id: m for m in heard()})


@dataclass
class App:
    proc: subprocess.Popen[str]
    autopilot: MockAutopilot
    gcs: Peer
    log_dir: Path
    config_path: Path

    def terminate(self, sig: int = signal.SIGTERM, timeout_s: float = 20.0) -> tuple[int, str]:
        self.proc.send_signal(sig)
        try:
            _out, err = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _out, err = self.proc.communicate()
            raise AssertionError(f"app did not stop within {timeout_s} s:\n{err[-3000:]}") \
                from None
        return self.proc.returncode, err


def write_config(tmp: Path, connection: str, extra: str = "") -> Path:
    log_dir = tmp / "logs"
    text = BASE_CONFIG.format(connection=connection, log_dir=log_dir) + "\n" + extra
    path = tmp / "app.toml"
    path.write_text(_merge(text))
    return path


def _merge(text: str) -> str:
    """Let ``extra`` override keys of a section given twice (TOML forbids duplicates)."""
    sections: dict[str, dict[str, str]] = {}
    order: list[str] = []
    current = ""
    for line in text.splitlines():
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        if s.startswith("["):
            current = s
            if current not in sections:
                sections[current] = {}
                order.append(current)
            continue
        key, _, value = s.partition("=")
        sections[current][key.strip()] = value.strip()
    return "\n".join(f"{sec}\n" + "\n".join(f"{k} = {v}" for k, v in sections[sec].items())
                     + "\n" for sec in order)


@contextmanager
def supervised_app(proc: subprocess.Popen[str], wait_ready: Callable[[], Any]) -> Iterator[None]:
    """Wait until the app process is ready (``wait_ready`` raises AssertionError if not: the
    app is killed and its stderr reported), and SIGTERM it (kill after 15 s) at the end."""
    try:
        try:
            wait_ready()
        except AssertionError:
            proc.kill()
            _o, err = proc.communicate()
            raise AssertionError(f"app never became ready; stderr:\n{err[-3000:]}") from None
        yield
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.communicate(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()


@contextmanager
def running_app(tmp: Path, extra_config: str = "", *, ready_timeout_s: float = 20.0,
                autopilot: MockAutopilot | None = None) -> Iterator[App]:
    ap = autopilot or MockAutopilot(companion="tcpin:127.0.0.1:0",
                                    gcs=("udpin:127.0.0.1:0",), nav_leg_s=NAV_LEG_S)
    if autopilot is None:
        ap.start()
    cfg = write_config(tmp, ap.companion_url, extra_config)
    proc = subprocess.Popen(
        [sys.executable, "-m", "payload_app", "run", "--config", str(cfg), "--log-level",
         "WARNING"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=app_env(tmp), cwd=REPO)
    gcs = Peer.open(f"udpout:127.0.0.1:{ap.link_port('gcs')}", dialect="ardupilotmega",
                    heartbeat=True)
    app = App(proc, ap, gcs, tmp / "logs", cfg)
    try:
        with supervised_app(proc, lambda: gcs.wait_text("Arm ready", ready_timeout_s)):
            yield app
    finally:
        if autopilot is None:
            ap.stop()
