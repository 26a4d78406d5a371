"""The service's threads carry their job's name at the OS level (continuum_payload.threads):
what `top -H` and /proc/<pid>/task/<tid>/comm show."""

from __future__ import annotations

import sys
import threading
from pathlib import Path

import pytest

from continuum_payload.threads import OS_NAME_MAX_BYTES, name_this_thread

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="thread names through prctl are Linux's")


def _os_name_in_thread(name: str | None, python_name: str = "py-name") -> tuple[bool, str]:
    out: list[tuple[bool, str]] = []

    def run() -> None:
        ok = name_this_thread(name)
        comm = Path(f"/proc/self/task/{threading.get_native_id()}/comm").read_text().strip()
        out.append((ok, comm))

    t = threading.Thread(target=run, name=python_name)
    t.start()
    t.join(5.0)
    assert out, "the thread did not run"
    return out[0]


def test_a_thread_takes_its_python_name_at_the_os_level() -> None:
    assert _os_name_in_thread(None, "imu-loop") == (True, "imu-loop")


def test_a_long_name_is_cut_to_what_linux_keeps_and_never_inside_a_character() -> None:
    ok, comm = _os_name_in_thread("arm-controller-of-segment-2")
    assert ok and comm == "arm-controller-of-segment-2"[:OS_NAME_MAX_BYTES]
    ok, comm = _os_name_in_thread("capteur-inertiel-é")  # é would straddle byte 15
    assert ok and comm == "capteur-inertie" and len(comm.encode()) <= OS_NAME_MAX_BYTES


def test_the_thread_guard_names_the_threads_it_starts() -> None:
    from payload_app.thread_guard import ThreadGuard

    seen: list[str] = []
    done = threading.Event()

    def target() -> None:
        tid = threading.get_native_id()
        seen.append(Path(f"/proc/self/task/{tid}/comm").read_text().strip())
        done.set()

    guard = ThreadGuard()
    guard.start("supervisor", target)
    assert done.wait(5.0)
    guard.forget("supervisor")
    assert seen == ["supervisor"]
