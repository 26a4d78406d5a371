"""The payload service in the test's process against a started mocked autopilot (companion on
TCP, one GCS link on UDP), ready, stopped on exit."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from payload_app.config import Config
from payload_app.runtime import PayloadService
from payload_app.sim.mock_autopilot import MockAutopilot, wait_until
from payload_app.thread_guard import ThreadGuard


@contextmanager
def running_service(cfg: Config, ready_timeout_s: float = 30.0
                    ) -> Iterator[tuple[PayloadService, MockAutopilot]]:
    with ThreadGuard() as guard:
        ap = MockAutopilot(companion="tcpin:127.0.0.1:0", gcs=("udpin:127.0.0.1:0",)).start()
        service = PayloadService(cfg, connection=ap.companion_url, guard=guard)
        try:
            service.start()
            assert wait_until(lambda: service.ready, ready_timeout_s), "service never got ready"
            yield service, ap
        finally:
            service.stop()
            ap.stop()
