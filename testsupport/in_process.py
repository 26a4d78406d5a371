"""The payload service in the test's process against a started mocked autopilot (companion on
TCP unless told; by default one GCS link on UDP), ready, stopped on exit."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any, NamedTuple

from payload_app.config import Config
from payload_app.config_render import with_values
from payload_app.runtime import PayloadService
from payload_app.sim.mock_autopilot import MockAutopilot
from payload_app.thread_guard import ThreadGuard
from testsupport.harness import E2E_OVERRIDES
from testsupport.wait import wait_until

#: What a loaded test machine needs (the emulators' threads run late under a CPU hog), as the
#: e2e harness gives its apps (:data:`testsupport.harness.E2E_OVERRIDES`): for the in-process
#: tests that do not test these failsafes (``running_service(..., tolerate_load=True)``).
LOADED_MACHINE = {
    "failsafe.imu_stale_s": E2E_OVERRIDES["failsafe"]["imu_stale_s"],
    "failsafe.servo_fault_after_failures": E2E_OVERRIDES["failsafe"]["servo_fault_after_failures"],
    "estimator.valid_timeout_s": E2E_OVERRIDES["estimator"]["valid_timeout_s"],
}


class RunningService(NamedTuple):
    service: PayloadService
    autopilot: MockAutopilot
    guard: ThreadGuard


@contextmanager
def running_service(cfg: Config, *, gcs: Sequence[str] = ("udpin:127.0.0.1:0",),
                    ready_timeout_s: float = 30.0, companion: str = "tcpin:127.0.0.1:0",
                    tolerate_load: bool = False, **autopilot: Any) -> Iterator[RunningService]:
    """``companion``: the mocked autopilot's side of the service's link (``udpin:...`` for a
    UDP one); ``tolerate_load``: with :data:`LOADED_MACHINE`'s failsafe timeouts;
    ``autopilot``: further :class:`MockAutopilot` arguments (motion, nav_leg_s, ...)."""
    if tolerate_load:
        cfg = with_values(cfg, LOADED_MACHINE)
    with ThreadGuard() as guard:
        ap = MockAutopilot(companion=companion, gcs=tuple(gcs), **autopilot).start()
        service = PayloadService(cfg, connection=ap.companion_url, guard=guard)
        try:
            service.start()
            wait_until(lambda: service.ready, ready_timeout_s,
                       lambda: f"the service to get ready (tared: {service.estimation.tared}, "
                               f"failsafe: {service.failsafe.action}, IMU samples: "
                               f"{service.imu_samples}, autopilot heard: "
                               f"{service.autopilot_ever_heard})")
            yield RunningService(service, ap, guard)
        finally:
            service.stop()
            ap.stop()
