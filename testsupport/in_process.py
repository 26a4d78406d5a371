"""The payload service in the test's process against a started mocked autopilot (companion on
TCP unless told; by default one GCS link on UDP), ready, stopped on exit."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any, NamedTuple

from payload_app.config import Config
from payload_app.runtime import PayloadService
from payload_app.sim.mock_autopilot import MockAutopilot
from payload_app.thread_guard import ThreadGuard
from testsupport.wait import wait_until


class RunningService(NamedTuple):
    service: PayloadService
    autopilot: MockAutopilot
    guard: ThreadGuard


@contextmanager
def running_service(cfg: Config, *, gcs: Sequence[str] = ("udpin:127.0.0.1:0",),
                    ready_timeout_s: float = 30.0, companion: str = "tcpin:127.0.0.1:0",
                    **autopilot: Any) -> Iterator[RunningService]:
    """``companion``: the mocked autopilot's side of the service's link (``udpin:...`` for a
    UDP one); ``autopilot``: further :class:`MockAutopilot` arguments (motion, nav_leg_s,
    ...)."""
    with ThreadGuard() as guard:
        ap = MockAutopilot(companion=companion, gcs=tuple(gcs), **autopilot).start()
        service = PayloadService(cfg, connection=ap.companion_url, guard=guard)
        try:
            service.start()
            wait_until(lambda: service.ready, ready_timeout_s, "the service to get ready")
            yield RunningService(service, ap, guard)
        finally:
            service.stop()
            ap.stop()
