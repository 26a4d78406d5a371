"""The service's side of the MAVLink bridge: each callback of
:class:`mavlink_bridge.api.PayloadHandlerBase`, handed to the part it is for.

- a command, its cancel, a parameter change → :mod:`payload_app.commanding` (what it does or
  why it is refused), :mod:`payload_app.motion_actions` (the running action it cancels);
- the mission, MISSION_CURRENT, the autopilot's kind → the
  :class:`~payload_app.mission_follow.MissionFollower`, whose due items
  :mod:`payload_app.commanding` runs; the periodic re-download
  (:meth:`ServiceHandler.ask_for_mission_if_due`, from the supervisor loop);
- the vehicle's attitude and acceleration → :class:`~payload_app.vehicle_inputs.VehicleInputs`;
- the GCS link lost or back → the hold of a commanded motion
  (:meth:`~payload_app.supervision.Supervision.hold_commanded_motion`);
- the telemetry snapshot → the caller's ``telemetry`` (published values only).

Change what a MAVLink message does to the service here; what a command does in
:mod:`payload_app.commanding`.

Threads: the callbacks run on the bridge's I/O thread and take the service's ``lock`` around
what the supervisor loop also touches (commanding, follower, running actions, tare).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from mavlink_bridge import dialect
from mavlink_bridge.api import (
    AccelerometerSample,
    ActionReporter,
    AttitudeSample,
    AutopilotState,
    CommandOutcome,
    CommandRequest,
    Mission,
    MissionCurrent,
    PayloadHandlerBase,
    PeerKind,
    TelemetryState,
)
from mavlink_bridge.bridge import MavlinkBridge, Severity
from payload_app.commanding import Commanding, as_payload_command
from payload_app.force_estimate import ForceEstimation
from payload_app.mission_follow import MissionEntry, MissionFollower
from payload_app.motion_actions import MotionActions
from payload_app.supervision import Supervision
from payload_app.vehicle_inputs import VehicleInputs

log = logging.getLogger("payload_app")

MAV_AUTOPILOT_PX4: int = dialect.load().MAV_AUTOPILOT_PX4
#: how often the supervisor asks whether the mission should be downloaded again, s
MISSION_CHECK_S = 2.0


class ServiceHandler(PayloadHandlerBase):
    """The MAVLink callbacks (see the module docstring), built from the parts they reach.

    Args:
        lock: the service's lock (taken by the supervisor loop around the same parts).
        bridge: the bridge once it is up (None before: nothing is sent).
        telemetry: the telemetry snapshot the bridge streams.
        started: the service has started (a cancel before it is a programming error).
        say: a STATUSTEXT (and log line).
        now: the service's time, s since it was built.
    """

    def __init__(self, *, lock: threading.Lock, commanding: Commanding,
                 follower: MissionFollower, actions: MotionActions, estimation: ForceEstimation,
                 inputs: VehicleInputs, supervision: Supervision,
                 bridge: Callable[[], MavlinkBridge | None],
                 telemetry: Callable[[], TelemetryState], started: Callable[[], bool],
                 say: Callable[[str, int], None], now: Callable[[], float]) -> None:
        self._lock = lock
        self._commanding = commanding
        self._follower = follower
        self._actions = actions
        self._estimation = estimation
        self._inputs = inputs
        self._supervision = supervision
        self._bridge = bridge
        self._telemetry = telemetry
        self._started = started
        self._say = say
        self._now = now
        #: no GCS heartbeat for LINK_TIMEOUT (bridge thread writes, supervisor reads)
        self.gcs_link_down = False
        self._next_mission_check = 0.0

    # ------------------------------------------------------------------ commands, params
    def on_command(self, request: CommandRequest, action: ActionReporter) -> CommandOutcome:
        cmd = as_payload_command(request)
        with self._lock:
            if cmd is not None and self._follower.is_duplicate(cmd, self._now()):
                return CommandOutcome.accepted()  # PX4 re-sent a mission item we already ran
            return self._commanding.execute(request, action)

    def on_cancel(self, action: ActionReporter) -> bool:
        assert self._started()
        with self._lock:
            if self._actions.cancel(action, self._now()):
                return True
            if self._estimation.tare_pending is action:
                self._estimation.tare_pending = None
                return True
        return False

    def on_param_changed(self, name: str, value: float) -> bool:
        with self._lock:
            return self._commanding.param_changed(name, value)

    def telemetry_snapshot(self) -> TelemetryState:
        return self._telemetry()

    # ------------------------------------------------------------------ links
    def on_link_lost(self, peer: PeerKind) -> None:
        if peer is PeerKind.AUTOPILOT:
            self._follower.invalidate()
        elif peer is PeerKind.GCS:
            self.gcs_link_down = True
            if not self.hold_commanded_motion("GCS link lost"):
                log.info("GCS link lost, but the commander of the running move is still heard:"
                         " it goes on while the commander is heard")

    def on_link_restored(self, peer: PeerKind) -> None:
        if peer is PeerKind.GCS:
            self.gcs_link_down = False

    def hold_commanded_motion(self, why: str) -> bool:
        """The GCS link is lost (no GCS heartbeat): stop where the arm is if the commander of a
        running motion is silent too (a motion a GCS commanded is not carried on unsupervised;
        mission motions have no reporter and go on). A commander still heard from goes on
        until it falls silent (the supervisor asks again): the GCS whose heartbeats stopped
        may be another one, e.g. one that just left while the commander's first heartbeat is
        on its way. False when the commander is still heard."""
        bridge = self._bridge()
        with self._lock:
            held = self._supervision.hold_commanded_motion(
                why, bridge.silent if bridge is not None else None)
        if held is None:
            return True
        if held:
            self._say(f"{why}: holding the arm", Severity.WARNING)
        return held

    # ------------------------------------------------------------------ the vehicle
    def on_attitude(self, sample: AttitudeSample) -> None:
        self._inputs.on_attitude(sample)

    def on_acceleration(self, sample: AccelerometerSample) -> None:
        self._inputs.on_acceleration(sample)

    # ------------------------------------------------------------------ the mission
    def on_autopilot_state(self, state: AutopilotState) -> None:
        # ArduPilot runs a NAV item's DO items as it starts; PX4 when they are reached, one
        # after the other (mission_follow, PX4 personality). Others (MAVSDK's generic
        # autopilot) keep the ArduPilot rule.
        with self._lock:
            self._follower.do_items_when_reached = state.autopilot == MAV_AUTOPILOT_PX4

    def on_mission(self, mission: Mission) -> None:
        entries = [MissionEntry(i.seq, i.command, i.param1, i.param2, i.param3, i.param4)
                   for i in mission.items]
        with self._lock:
            self._follower.set_mission(entries, self._now())
        self._say(f"Mission: {len(entries)} items downloaded", Severity.INFO)

    def on_mission_current(self, current: MissionCurrent) -> None:
        with self._lock:
            total = current.total
            if self._follower.mission is not None and total == len(self._follower.mission) - 1:
                total += 1  # ArduPilot's total excludes home
            due = self._follower.on_mission_current(current.seq, total,
                                                    current.mission_state, self._now())
            for cmd in due:
                self._commanding.run_mission_command(cmd, current.seq)
            self._commanding.retry_deferred(current.seq)

    def ask_for_mission_if_due(self, now_abs: float, now: float) -> None:
        """mavlink.mission_refresh_s: autopilots that do not announce a new upload to us
        (MISSION_ACK routed to the uploading GCS only, MISSION_CURRENT without total or
        mission_id, e.g. MAVSDK's mission server) are asked again now and then (checked every
        :data:`MISSION_CHECK_S` of ``now_abs``, the clock's time; ``now``: the service's)."""
        bridge = self._bridge()
        if bridge is None or now_abs < self._next_mission_check:
            return
        self._next_mission_check = now_abs + MISSION_CHECK_S
        with self._lock:
            due = self._follower.mission is not None and self._follower.needs_download(now)
        if due:
            bridge.request_mission_download()
