"""Interoperability with MAVProxy (an independent GCS): it sees our heartbeat and DEBUG_VECT
and sets one of our parameters. Skips only if MAVProxy cannot be imported (the README's test
command installs it: ``pip install --no-deps "mavproxy>=1.8.70"``)."""

from __future__ import annotations

import importlib.util
import os
import queue
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mavlink_bridge.bridge import BridgeConfig, MavlinkBridge
from mavlink_bridge.params import ParamStore

from .fakes import FakeHandler

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("MAVProxy") is None,
    reason='MAVProxy is not installed (pip install --no-deps "mavproxy>=1.8.70")',
)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class MavProxy:
    """MAVProxy as a subprocess, driven through its stdin; its output lines in a queue."""

    def __init__(self, port: int, cwd: Path, master: str | None = None) -> None:
        master = master or f"udpin:127.0.0.1:{port}"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "MAVProxy.mavproxy", f"--master={master}",
             "--no-state", "--target-system=1", "--target-component=191",
             "--source-system=250", "--mav20", "--nowait",
             "--cmd=set param_ftp false"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, cwd=cwd, env=dict(os.environ, MAVLINK20="1"),
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line)

    def command(self, text: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(text + "\n")
        self.proc.stdin.flush()

    def wait_for(self, needle: str, timeout_s: float = 25.0) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            self.seen.append(line)
            if needle in line:
                return line
        raise AssertionError(f"MAVProxy never printed {needle!r}; output:\n{''.join(self.seen)}")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)


def test_mavproxy_sees_heartbeat_and_force_and_sets_a_parameter(tmp_path: Path) -> None:
    port = free_udp_port()
    handler = FakeHandler()
    bridge = MavlinkBridge(BridgeConfig(connection=f"udpout:127.0.0.1:{port}", system_id=1),
                           handler, ParamStore(path=tmp_path / "params.json"))
    bridge.start()
    mavproxy = MavProxy(port, tmp_path)
    try:
        mavproxy.wait_for("Detected vehicle 1:191")
        mavproxy.command("status HEARTBEAT")
        assert "type : 18" in mavproxy.wait_for("HEARTBEAT {")
        mavproxy.command("status DEBUG_VECT")
        line = mavproxy.wait_for("DEBUG_VECT {")
        assert "ARM_FORCE" in line and "x : 1.0" in line
        # MAVProxy knows a parameter only after its fetch ("Unable to find parameter" until
        # then): retry the set until it lands
        end = time.monotonic() + 40
        while bridge.params.get("PERCH_TIMEOUT") != 44.0 and time.monotonic() < end:
            mavproxy.command("param set PERCH_TIMEOUT 44")
            step = time.monotonic() + 2
            while bridge.params.get("PERCH_TIMEOUT") != 44.0 and time.monotonic() < step:
                time.sleep(0.05)
        assert bridge.params.get("PERCH_TIMEOUT") == 44.0
        assert ParamStore(path=tmp_path / "params.json").get("PERCH_TIMEOUT") == 44.0
        assert handler.params == [("PERCH_TIMEOUT", 44.0)]
    finally:
        mavproxy.close()
        bridge.stop()
