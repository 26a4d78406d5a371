"""A fake payload app for the bridge tests (tests only)."""

from __future__ import annotations

import threading
from typing import Any

from mavlink_bridge.api import (
    ActionReporter,
    CommandOutcome,
    CommandRequest,
    Health,
    PayloadHandlerBase,
    PeerKind,
    TelemetryState,
)
from payload_app.perch import PerchState
from testsupport.wait import wait_until


class FakeHandler(PayloadHandlerBase):
    """Records every call; answers commands with ``outcome`` (ACCEPTED by default)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.commands: list[CommandRequest] = []
        self.actions: list[ActionReporter] = []
        self.outcome = CommandOutcome.accepted()
        self.cancel_result = True
        self.cancelled: list[ActionReporter] = []
        self.events: list[tuple[str, Any]] = []
        self.params: list[tuple[str, float]] = []
        self.refuse_params: set[str] = set()
        self.state = TelemetryState(force_base_n=(1.0, -2.0, 3.0), theta_deg=30.0,
                                    delta_deg=45.0, fmag_n=3.74, contact=True,
                                    perch_state=PerchState.APPROACH,
                                    health=Health.ACTIVE)

    def on_command(self, request: CommandRequest, action: ActionReporter) -> CommandOutcome:
        with self.lock:
            self.commands.append(request)
            self.actions.append(action)
        return self.outcome

    def on_cancel(self, action: ActionReporter) -> bool:
        self.cancelled.append(action)
        return self.cancel_result

    def telemetry_snapshot(self) -> TelemetryState:
        return self.state

    def on_param_changed(self, name: str, value: float) -> bool:
        self.params.append((name, value))
        return name not in self.refuse_params

    def on_link_lost(self, peer: PeerKind) -> None:
        self.events.append(("lost", peer))

    def on_link_restored(self, peer: PeerKind) -> None:
        self.events.append(("restored", peer))

    def on_attitude(self, sample: Any) -> None:
        self.events.append(("attitude", sample))

    def on_acceleration(self, sample: Any) -> None:
        self.events.append(("acceleration", sample))

    def on_autopilot_state(self, state: Any) -> None:
        self.events.append(("autopilot", state))

    def on_mission(self, mission: Any) -> None:
        self.events.append(("mission", mission))

    def on_mission_current(self, current: Any) -> None:
        self.events.append(("mission_current", current))

    def wait_event(self, name: str, timeout_s: float = 3.0) -> Any:
        found = wait_until(lambda: next(((value,) for ev, value in list(self.events)
                                         if ev == name), None), timeout_s,
                           lambda: f"a {name} event; got {[e for e, _ in self.events]}",
                           poll_s=0.005)
        return found[0]
