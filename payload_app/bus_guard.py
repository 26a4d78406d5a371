"""A servo-bus wrapper that delivers fault events outside the bus's lock.

``DynamixelBus.read()`` calls its fault listeners while holding the bus lock, and the
controller's listener takes the controller lock, while ``ArmController.limp()`` (and other
commands) hold the controller lock and then take the bus lock: two threads can deadlock (seen
end to end when a servo stops answering during a limp). Until that lock order is fixed in the
drive, the app hands the controller this wrapper: listeners run on a small dispatcher thread,
in order, never under the bus lock.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Callable
from typing import Any


class DeferredFaultBus:
    def __init__(self, bus: Any) -> None:
        self._bus = bus
        self._queue: queue.SimpleQueue[tuple[Callable[[Any], None], Any] | None] = \
            queue.SimpleQueue()
        self._thread = threading.Thread(target=self._dispatch, name="servo-faults", daemon=True)
        self._thread.start()

    def add_fault_listener(self, callback: Callable[[Any], None]) -> None:
        self._bus.add_fault_listener(lambda fault: self._queue.put((callback, fault)))

    def _dispatch(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            callback, fault = item
            with contextlib.suppress(Exception):
                callback(fault)

    def close(self) -> None:
        try:
            self._bus.close()
        finally:
            self._queue.put(None)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)
