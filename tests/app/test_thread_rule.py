"""The thread rule (issue 15 §2): a thread that dies is logged with its traceback, raises the
internal_fault failsafe with a STATUSTEXT, and is restarted or ends the process — never a
zombie. Each test injects an exception into one thread of an emulated service (the demo's
config) talking to the mocked autopilot, in process; the exit code is tested in a subprocess.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from payload_app.cli import EXIT_THREAD_DIED
from payload_app.cmd_demo import demo_config
from payload_app.failsafe import Cause
from payload_app.runtime import PayloadService
from payload_app.sim.mock_autopilot import MockAutopilot
from payload_app.thread_guard import ThreadGuard
from testsupport.in_process import running_service
from testsupport.wait import wait_until

REPO = Path(__file__).resolve().parents[2]
# the guard hands each death on to pytest's own thread hook as well, which warns: expected here
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")


class World:
    def __init__(self, service: PayloadService, ap: MockAutopilot, guard: ThreadGuard) -> None:
        self.service, self.ap, self.guard = service, ap, guard

    def thread(self, name: str) -> threading.Thread | None:
        return next((t for t in threading.enumerate() if t.name == name and t.is_alive()), None)

    def saw_text(self, needle: str, timeout_s: float = 3.0) -> bool:
        return self.ap.wait_for(lambda r: r.msg.get_type() == "STATUSTEXT"
                                and needle in r.msg.text, timeout_s) is not None


@pytest.fixture
def world(tmp_path: Path) -> Iterator[World]:
    with running_service(demo_config(str(tmp_path)), gcs=(), ready_timeout_s=20.0,
                         nav_leg_s=0.5) as (service, ap, guard):
        yield World(service, ap, guard)


def fail_times(n: int, real: Callable[..., Any] | None = None) -> Callable[..., Any]:
    """A stand-in that raises the first ``n`` calls (n < 0: always), then calls ``real``."""
    calls = [0]

    def fake(*args: Any, **kwargs: Any) -> Any:
        calls[0] += 1
        if n < 0 or calls[0] <= n:
            raise RuntimeError(f"injected fault #{calls[0]}")
        return real(*args, **kwargs) if real is not None else None
    return fake


def assert_rule(w: World, name: str, caplog: pytest.LogCaptureFixture, *, restarted: bool) -> None:
    wait_until(lambda: any(f.thread == name for f in w.guard.faults), 5.0, f"a fault of {name}")
    fault = next(f for f in w.guard.faults if f.thread == name)
    assert "RuntimeError: injected fault" in fault.error
    assert any(r.levelno == logging.CRITICAL and name in r.getMessage()
               and "Traceback" in r.getMessage() for r in caplog.records)
    # raised (a restarted part's failsafe may already have cleared on a busy machine)
    assert any(t.startswith("Failsafe internal_fault: hold") for t in w.service.messages_text)
    assert f"{name} died" in " ".join(w.service.messages_text)
    if restarted:
        assert fault.restarted and not w.guard.fatal.is_set()
        wait_until(lambda: w.thread(name) is not None, 2.0, f"{name} restarted")
    else:
        assert not fault.restarted and w.guard.fatal.is_set()
        assert w.guard.fatal_fault is not None and w.guard.fatal_fault.thread == name


RESTARTED: dict[str, Callable[[World, pytest.MonkeyPatch], None]] = {
    "imu-loop": lambda w, mp: mp.setattr(w.service, "_process_sample",
                                         fail_times(1, w.service._process_sample)),
    "supervisor": lambda w, mp: mp.setattr(w.service, "_supervise",
                                           fail_times(1, w.service._supervise)),
    "log-writer": lambda w, mp: mp.setattr(w.service._log_wake, "wait",
                                           fail_times(1, w.service._log_wake.wait)),
    # one failed I/O step is only logged; 50 in a row end the thread
    "mavlink-io": lambda w, mp: mp.setattr(w.service.bridge, "step",
                                           fail_times(60, w.service.bridge.step)),
}


@pytest.mark.parametrize("name", sorted(RESTARTED))
def test_a_service_loop_that_dies_is_restarted_after_a_failsafe_and_works_again(
    world: World, name: str, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.CRITICAL, logger="payload_app.threads")
    RESTARTED[name](world, monkeypatch)
    assert_rule(world, name, caplog, restarted=True)
    assert world.saw_text("Failsafe internal_fault: hold", 5.0)
    samples, beats = world.service.imu_samples, len(world.ap.received)
    wait_until(lambda: world.service.imu_samples > samples + 20, 3.0, "20 more IMU samples")
    wait_until(lambda: len(world.ap.received) > beats + 5, 3.0, "the link talking again")
    # the failsafe clears once the part has run for failsafe.recovery_s without dying again
    wait_until(lambda: Cause.INTERNAL_FAULT not in world.service.failsafe.active,
               world.service.cfg.failsafe.recovery_s + 3.0, "the internal-fault failsafe cleared")


def test_a_loop_that_keeps_dying_ends_the_process_after_its_restart_budget(
    world: World, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.CRITICAL, logger="payload_app.threads")
    monkeypatch.setattr(world.service, "_supervise", fail_times(-1))
    budget = world.guard.max_restarts

    def deaths() -> list[Any]:
        return [f for f in world.guard.faults if f.thread == "supervisor"]

    # the fatal death is recorded just after ``fatal`` is set
    wait_until(lambda: world.guard.fatal.is_set() and len(deaths()) > budget, 5.0,
               "the restart budget spent and the guard fatal")
    assert [f.restarted for f in deaths()] == [True] * budget + [False]


FATAL: dict[str, Callable[[World, pytest.MonkeyPatch], None]] = {
    # ~1 s of ticks that all raise end the controller's thread
    "arm-controller": lambda w, mp: mp.setattr(w.service.controller, "tick", fail_times(-1)),
    "servo-emulator": lambda w, mp: mp.setattr(w.service.servo_emulator, "_physics",
                                               fail_times(1)),
    "sim-world": lambda w, mp: mp.setattr(w.service.sim, "step", fail_times(1)),
    "mock-autopilot": lambda w, mp: mp.setattr(w.ap, "_periodic", fail_times(1)),
}


@pytest.mark.parametrize("name", sorted(FATAL))
def test_a_part_that_is_not_restarted_raises_the_failsafe_and_makes_the_process_fatal(
    world: World, name: str, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.CRITICAL, logger="payload_app.threads")
    FATAL[name](world, monkeypatch)
    assert_rule(world, name, caplog, restarted=False)
    if name != "mock-autopilot":  # with the autopilot dead nobody hears the STATUSTEXT
        assert world.saw_text("Failsafe internal_fault: hold", 5.0)


DEMO_WITH_A_DYING_AUTOPILOT = textwrap.dedent("""
    import sys, time
    from payload_app.sim import mock_autopilot
    from payload_app.cli import main

    real = mock_autopilot.MockAutopilot._periodic
    t0 = time.monotonic()

    def periodic(self, t):
        if time.monotonic() - t0 > 4.0:
            raise RuntimeError("injected autopilot fault")
        real(self, t)

    mock_autopilot.MockAutopilot._periodic = periodic
    sys.exit(main(["demo", "--scenario", "idle", "--duration", "30", "--plain",
                   "--mavlink", "udpin:127.0.0.1:0", "--log-dir", sys.argv[1]]))
""")


def test_the_demo_ends_non_zero_and_says_so_when_its_autopilot_thread_dies(
    tmp_path: Path,
) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    started = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", DEMO_WITH_A_DYING_AUTOPILOT, str(tmp_path)],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == EXIT_THREAD_DIED, proc.stderr[-2000:]
    assert time.monotonic() - started < 25.0  # it did not run on for its 30 s
    assert "demo ended early: thread mock-autopilot died: RuntimeError" in proc.stderr
    assert "Traceback" in proc.stderr and "injected autopilot fault" in proc.stderr
    assert "--- demo summary" in proc.stdout


RUN_WITH_A_DYING_CONTROLLER = textwrap.dedent("""
    import sys, time
    from arm import controller
    from payload_app.cli import main

    real = controller.ArmController.tick
    t0 = time.monotonic()

    def tick(self, now=None):
        if time.monotonic() - t0 > 6.0:
            raise RuntimeError("injected controller fault")
        return real(self, now)

    controller.ArmController.tick = tick
    sys.exit(main(["run", "--config", sys.argv[1], "--duration", "40"]))
""")


def test_run_stops_safely_and_exits_70_when_its_controller_thread_dies(tmp_path: Path) -> None:
    from testsupport.harness import write_config

    ap = MockAutopilot(companion="tcpin:127.0.0.1:0", gcs=("udpin:127.0.0.1:0",))
    ap.start()
    try:
        cfg = write_config(tmp_path, ap.companion_url)
        env = {**os.environ, "PYTHONPATH": str(REPO), "TMPDIR": str(tmp_path)}
        started = time.monotonic()
        proc = subprocess.run([sys.executable, "-c", RUN_WITH_A_DYING_CONTROLLER, str(cfg)],
                              cwd=REPO, env=env, capture_output=True, text=True, timeout=90)
    finally:
        ap.stop()
    assert proc.returncode == EXIT_THREAD_DIED, proc.stderr[-2000:]
    assert time.monotonic() - started < 35.0  # it did not run on for its 40 s
    assert "thread arm-controller died: RuntimeError: injected controller fault" in proc.stderr
    assert "Traceback" in proc.stderr
