"""The OS-level name of a thread: ``top -H``, ``ps -L``, ``htop`` and
``/proc/<pid>/task/<tid>/comm`` show the service's threads by their job (``imu-loop``,
``arm-controller``, ``mavlink-io``, ...) instead of ``python``, so that a companion computer's
operator, and ``benchmarks/bench_pipeline.py``, can tell where the CPU goes.

Python 3.11 names its threads for Python only; Linux's ``prctl(PR_SET_NAME)`` names the
calling thread (15 bytes at most). Elsewhere, or if the C library refuses, nothing changes.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys
import threading

__all__ = ["OS_NAME_MAX_BYTES", "name_this_thread"]

#: Linux's TASK_COMM_LEN (16) less the terminating NUL
OS_NAME_MAX_BYTES = 15
_PR_SET_NAME = 15


def _prctl() -> object | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _prctl()


def name_this_thread(name: str | None = None) -> bool:
    """Name the calling thread at the OS level: ``name``, or its Python name, cut to
    :data:`OS_NAME_MAX_BYTES` bytes of UTF-8. True if the OS took it."""
    if _PRCTL is None:
        return False
    raw = (name if name is not None else threading.current_thread().name).encode()
    raw = raw[:OS_NAME_MAX_BYTES]
    while raw:
        try:
            raw.decode()  # not cut inside a character
            break
        except UnicodeDecodeError:
            raw = raw[:-1]
    return _PRCTL(_PR_SET_NAME, ctypes.c_char_p(raw), 0, 0, 0) == 0  # type: ignore[operator]
