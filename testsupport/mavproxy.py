"""MAVProxy as a subprocess, for the interop tests and benchmarks."""

from __future__ import annotations

import queue
import socket
import subprocess
import sys
import threading
from pathlib import Path

from testsupport.wait import wait_until


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class MavProxy:
    """MAVProxy as a subprocess, driven through its stdin; its output lines in a queue."""

    def __init__(self, port: int, cwd: Path, *, master: str | None = None,
                 param_ftp: bool = False) -> None:
        """``master`` defaults to ``udpin:127.0.0.1:PORT``; ``param_ftp`` = MAVProxy fetches
        parameters over MAVLink FTP (its default) rather than PARAM_REQUEST_LIST."""
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "MAVProxy.mavproxy",
             f"--master={master or f'udpin:127.0.0.1:{port}'}",
             "--no-state", "--target-system=1", "--target-component=191",
             "--source-system=250", "--mav20", "--nowait",
             f"--cmd=set param_ftp {str(param_ftp).lower()}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, cwd=cwd,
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
        def line_with_needle() -> str | None:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                return None
            self.seen.append(line)
            return line if needle in line else None

        return wait_until(line_with_needle, timeout_s,
                          lambda: f"MAVProxy to print {needle!r}; output:\n{''.join(self.seen)}",
                          poll_s=0.0)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)
