"""One rule for every thread, in the service and in the demo's simulated world alike.

A thread whose target raises is never left dead behind a live process. :class:`ThreadGuard`
is the one place that handles it: installed as :data:`threading.excepthook`, it sees every
thread's uncaught exception (the service's own loops, the MAVLink I/O thread, the arm
controller, the emulators, the mocked autopilot, …) and

1. logs it at CRITICAL with its traceback;
2. tells its listeners (:meth:`add_listener`): the payload service raises the
   ``internal_fault`` failsafe with a STATUSTEXT (:class:`~payload_app.failsafe.Cause`);
3. then either **restarts** the part, if it was started with :meth:`start` (or registered with
   :meth:`restartable`) and has not already been restarted ``max_restarts`` times within
   ``window_s``, or declares the process **fatal**: :attr:`fatal` is set and the ``on_fatal``
   callback runs. ``run`` and ``demo`` then stop safely and exit with
   :data:`payload_app.cli.EXIT_THREAD_DIED`;
   under systemd ``Restart=on-failure`` brings the service back.

Which parts restart and which end the process is decided where they are started (the
runtime's and the demo's docstrings list them); an unknown thread ends the process.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any

from continuum_payload.threads import name_this_thread

log = logging.getLogger("payload_app.threads")



@dataclass(frozen=True, slots=True)
class ThreadFault:
    """An uncaught exception in a thread: which thread, what, and what the guard did."""

    thread: str
    error: str  # "ValueError: cannot convert float NaN to integer"
    traceback: str
    restarted: bool

    @property
    def text(self) -> str:
        return f"{self.thread} died: {self.error}"


class ThreadGuard:
    """See the module docstring. Use as a context manager (installs / uninstalls the hook)."""

    def __init__(self, *, on_fatal: Callable[[ThreadFault], None] | None = None,
                 max_restarts: int = 3, window_s: float = 60.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.max_restarts = max_restarts
        self.window_s = window_s
        self._clock = clock
        self._on_fatal = on_fatal
        self._lock = threading.Lock()
        self._restarters: dict[str, Callable[[], object]] = {}
        self._restarts: dict[str, deque[float]] = {}
        self._listeners: list[Callable[[ThreadFault], None]] = []
        self._previous: Any = None
        self.faults: list[ThreadFault] = []
        self.fatal = threading.Event()
        self.fatal_fault: ThreadFault | None = None

    # -- installation -----------------------------------------------------------------------
    @property
    def installed(self) -> bool:
        return threading.excepthook == self._hook

    def install(self) -> ThreadGuard:
        if not self.installed:
            self._previous = threading.excepthook
            threading.excepthook = self._hook
        return self

    def uninstall(self) -> None:
        if self.installed:
            threading.excepthook = self._previous or threading.__excepthook__
            self._previous = None

    def __enter__(self) -> ThreadGuard:
        return self.install()

    def __exit__(self, *_exc: object) -> None:
        self.uninstall()

    # -- parts ------------------------------------------------------------------------------
    def add_listener(self, callback: Callable[[ThreadFault], None]) -> None:
        """``callback(fault)`` in the dying thread, before the restart or the fatal verdict."""
        self._listeners.append(callback)

    def remove_listener(self, callback: Callable[[ThreadFault], None]) -> None:
        if callback in self._listeners:
            self._listeners.remove(callback)

    def restartable(self, name: str, restart: Callable[[], object]) -> None:
        """A thread called ``name`` is restarted by calling ``restart()`` when it dies."""
        self._restarters[name] = restart

    def forget(self, name: str) -> None:
        self._restarters.pop(name, None)

    def start(self, name: str, target: Callable[[], None], *,
              on_start: Callable[[threading.Thread], object] | None = None) -> threading.Thread:
        """Start ``target`` in a daemon thread called ``name``, restarted the same way if it
        dies (within the budget); ``on_start(thread)`` is called for each new thread (to join
        it later). Returns the first thread."""
        def run() -> None:
            name_this_thread(name)  # `top -H` shows the loop by its job
            target()

        t = threading.Thread(target=run, name=name, daemon=True)
        self.restartable(name, lambda: self.start(name, target, on_start=on_start))
        if on_start is not None:
            on_start(t)
        t.start()
        return t

    # -- the hook ---------------------------------------------------------------------------
    def _may_restart(self, name: str) -> bool:
        if name not in self._restarters:
            return False
        now = self._clock()
        times = self._restarts.setdefault(name, deque())
        while times and now - times[0] > self.window_s:
            times.popleft()
        if len(times) >= self.max_restarts:
            return False
        times.append(now)
        return True

    def _hook(self, args: threading.ExceptHookArgs) -> None:
        if args.exc_type is SystemExit:
            return
        self.handle(args.thread.name if args.thread is not None else "?",
                    args.exc_value, args.exc_traceback)
        previous = self._previous
        if previous is not None and previous is not threading.__excepthook__:
            previous(args)  # an outer hook (a test runner's) hears of it too

    def handle(self, name: str, exc: BaseException | None,
               tb: TracebackType | None = None) -> ThreadFault:
        """Apply the rule to thread ``name`` dying of ``exc`` (the hook calls this)."""
        with self._lock:
            restart = not self.fatal.is_set() and self._may_restart(name)
        error = f"{type(exc).__name__}: {exc}" if exc is not None else "unknown error"
        text = "".join(traceback.format_exception(type(exc), exc, tb)) if exc else ""
        fault = ThreadFault(name, error, text, restart)
        verdict = "restarting it" if restart else "ending the process"
        log.critical("thread %s died (%s): %s\n%s", name, verdict, error, text.rstrip())
        for cb in list(self._listeners):
            try:
                cb(fault)
            except Exception:
                log.exception("thread fault listener failed")
        if restart:
            # recorded before the restart: the new thread may die (and be recorded) at once
            self.faults.append(fault)
            try:
                self._restarters[name]()
                return fault
            except Exception:
                log.exception("restarting thread %s failed", name)
                self.faults.remove(fault)
                fault = dataclasses.replace(fault, restarted=False)
        self.fatal_fault = self.fatal_fault or fault
        self.fatal.set()
        # recorded last: whoever sees a fault in ``faults`` sees it handled (logged, the
        # listeners' failsafe raised, restarted or fatal)
        self.faults.append(fault)
        if self._on_fatal is not None:
            self._on_fatal(fault)
        return fault
