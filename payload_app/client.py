"""The ground side: a client of the payload for ground-station scripts and tools.

:class:`PayloadClient` talks to component 191 over any link the payload's own
:class:`~mavlink_bridge.link.MavLink` opens (``udpin:``, ``udpout:``, ``tcp:``, a serial
device), directly or through an autopilot or a router, and speaks the payload's own codec:
command ids and request types from :mod:`mavlink_bridge.commands` / :mod:`mavlink_bridge.api`,
the parameter table from :mod:`mavlink_bridge.params`, signing from
:mod:`mavlink_bridge.security`, and the ground side of the protocols (retries, progress, the
final result, telemetry decoding) from :mod:`payload_app.ground_protocol`. Nothing here
re-types a number the payload defines.

Threads: one I/O thread owns the link (:class:`payload_app.client_link.ClientLink`: our GCS
heartbeat, every message read, the latest telemetry, the ACKs, PARAM_VALUEs and STATUSTEXTs
handed to the calls waiting for them). Calls are blocking and may come from any thread.

Where a change goes: a typed command, the command protocol's loop, a cancel or the telemetry
calls, here; the parameter calls, :mod:`payload_app.client_params`; what is done with a
received message, :mod:`payload_app.client_link`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from continuum_payload.waiting import for_duration
from mavlink_bridge.api import (
    CommandRequest,
    CommandResult,
    DriveMode,
    ModeRequest,
    PerchAction,
    PerchRequest,
    SetConfigurationRequest,
    SetTipPositionRequest,
    TareRequest,
)
from mavlink_bridge.commands import (
    CMD_ARM_CONTROL,
    COMMAND_NAMES,
    MOTION_COMMANDS,
    CommandRequestError,
    encode_request,
)
from payload_app.client_link import ClientLink
from payload_app.client_params import all_params, param_get, param_set
from payload_app.ground_errors import TelemetryTimeoutError
from payload_app.ground_protocol import (
    CANCEL_CONFIRM_S,
    ActionTimeoutError,
    ArmTelemetry,
    CancelReport,
    CommandCancelledError,
    CommandDeniedError,
    CommandError,
    CommandExchange,
    CommandFailedError,
    CommandReply,
    CommandTemporarilyRejectedError,
    CommandTimeoutError,
    CommandUnsupportedError,
    ParamRejectedError,
    ParamTimeoutError,
    PayloadClientError,
    PayloadLinkError,
    PayloadNotFoundError,
    cancel_fallbacks,
    command_error,
    describe_request,
    is_perch_abort,
    param_spec,
)
from payload_app.perch import PerchState

__all__ = [
    "DEFAULT_URL", "ActionTimeoutError", "ArmTelemetry", "CancelReport", "CommandCancelledError",
    "CommandDeniedError", "CommandError", "CommandFailedError", "CommandReply",
    "CommandRequestError",
    "CommandTemporarilyRejectedError", "CommandTimeoutError", "CommandUnsupportedError",
    "ParamRejectedError", "ParamTimeoutError", "PayloadClient", "PayloadClientError",
    "PayloadLinkError", "PayloadNotFoundError", "TelemetryTimeoutError", "describe_request",
    "param_spec",
]

#: Where a ground station listens by default (the demo and MAVProxy's convention).
DEFAULT_URL = "udpin:0.0.0.0:14550"
GCS_IDS = (255, 190)  # MAVProxy's/QGC's usual system id, MAV_COMP_ID_MISSIONPLANNER


class PayloadClient:
    """A ground-side client of the continuum-arm payload (component 191).

    ::

        with PayloadClient("udpin:0.0.0.0:14550", key_file=None) as arm:
            arm.connect(timeout_s=10)
            arm.set_configuration(theta_deg=30, delta_deg=0, move_time_s=2)
            arm.perch(threshold_n=0.3, approach_theta_deg=30,
                      on_progress=lambda pct: print(pct, "%"))
            print(arm.telemetry().fmag_n)
            arm.release()
    """

    def __init__(
        self,
        url: str = DEFAULT_URL,
        *,
        baud: int = 57600,
        key_file: str | Path | None = None,
        source_system: int = GCS_IDS[0],
        source_component: int = GCS_IDS[1],
        target_system: int | None = None,
        ack_timeout_s: float = 1.0,
        retries: int = 3,
        poll_s: float = 2.0,
        heartbeat_hz: float = 1.0,
        tlog_path: Path | None = None,
    ) -> None:
        self._io = ClientLink(url, baud=baud, key_file=key_file, source_system=source_system,
                              source_component=source_component, target_system=target_system,
                              heartbeat_hz=heartbeat_hz, tlog_path=tlog_path)
        self.url = url
        self.source = (source_system, source_component)
        self.ack_timeout_s = ack_timeout_s
        self.retries = retries
        self.poll_s = poll_s

    # --- lifetime ---------------------------------------------------------------------------
    def __enter__(self) -> PayloadClient:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Open the link and start the I/O thread (``connect`` does it if needed)."""
        self._io.open()

    def connect(self, timeout_s: float = 10.0) -> tuple[int, int]:
        """Open the link and wait for the payload's heartbeat; returns its (system, component).
        Raises :class:`PayloadNotFoundError` if none arrives within ``timeout_s``."""
        self.open()
        return self._io.wait_payload(timeout_s)

    def close(self) -> None:
        self._io.close()

    @property
    def payload_ids(self) -> tuple[int, int] | None:
        with self._io.cond:
            return self._io.payload

    # --- typed commands -----------------------------------------------------------------------
    def set_configuration(self, theta_deg: float, delta_deg: float, move_time_s: float, *,
                          timeout_s: float | None = None,
                          on_progress: Callable[[int], None] | None = None) -> CommandReply:
        """ARM_SET_CONFIGURATION; returns when the arm got there (final ACK)."""
        return self.execute(SetConfigurationRequest(theta_deg, delta_deg, move_time_s),
                            timeout_s=timeout_s if timeout_s is not None else move_time_s + 15.0,
                            on_progress=on_progress)

    def tip_position(self, x_mm: float, y_mm: float, z_mm: float, move_time_s: float, *,
                     timeout_s: float | None = None,
                     on_progress: Callable[[int], None] | None = None) -> CommandReply:
        """ARM_SET_TIP_POSITION (arm base frame, mm)."""
        return self.execute(SetTipPositionRequest(x_mm, y_mm, z_mm, move_time_s),
                            timeout_s=timeout_s if timeout_s is not None else move_time_s + 15.0,
                            on_progress=on_progress)

    def perch(self, threshold_n: float | None = None, approach_theta_deg: float | None = None,
              approach_delta_deg: float | None = None, *, timeout_s: float = 180.0,
              on_progress: Callable[[int], None] | None = None) -> CommandReply:
        """ARM_PERCH start; returns once PERCHED. A value left out is the payload's own
        default (its PERCH_CONT_THR, PERCH_APPR_TH, PERCH_APPR_DL parameters, read first)."""
        if threshold_n is None:
            threshold_n = self.param_get("PERCH_CONT_THR")
        if approach_theta_deg is None:
            approach_theta_deg = self.param_get("PERCH_APPR_TH")
        if approach_delta_deg is None:
            approach_delta_deg = self.param_get("PERCH_APPR_DL")
        return self.execute(PerchRequest(PerchAction.START, threshold_n, approach_theta_deg,
                                         approach_delta_deg),
                            timeout_s=timeout_s, on_progress=on_progress)

    def release(self, *, timeout_s: float = 60.0,
                on_progress: Callable[[int], None] | None = None) -> CommandReply:
        """ARM_PERCH release; returns once stowed (IDLE)."""
        return self.execute(PerchRequest(PerchAction.RELEASE), timeout_s=timeout_s,
                            on_progress=on_progress)

    def abort(self, *, timeout_s: float = 10.0) -> CommandReply:
        """ARM_PERCH abort (the payload's abort action, then IDLE)."""
        return self.execute(PerchRequest(PerchAction.ABORT), timeout_s=timeout_s)

    def tare(self, *, timeout_s: float = 15.0) -> CommandReply:
        """ARM_TARE: zero the force estimate (the arm must be unloaded)."""
        return self.execute(TareRequest(), timeout_s=timeout_s)

    def mode(self, mode: DriveMode | str, *, timeout_s: float = 30.0,
             on_progress: Callable[[int], None] | None = None) -> CommandReply:
        """ARM_MODE: ``"limp"`` (torque off), ``"hold"`` or ``"stow"`` (or a DriveMode)."""
        if isinstance(mode, str):
            try:
                mode = DriveMode[mode.upper()]
            except KeyError:
                names = ", ".join(m.name.lower() for m in DriveMode)
                raise CommandRequestError(f"mode {mode!r}: use one of {names}") from None
        return self.execute(ModeRequest(mode), timeout_s=timeout_s, on_progress=on_progress)

    def take_control(self, *, timeout_s: float = 5.0) -> CommandReply:
        """ARM_CONTROL 1: hold the arm's control lock (motion commands take it implicitly)."""
        return self.command(CMD_ARM_CONTROL, (1.0,), timeout_s=timeout_s)

    def release_control(self, *, timeout_s: float = 5.0) -> CommandReply:
        """ARM_CONTROL 0: let other ground stations command the arm."""
        return self.command(CMD_ARM_CONTROL, (0.0,), timeout_s=timeout_s)

    def execute(self, request: CommandRequest, *, timeout_s: float,
                on_progress: Callable[[int], None] | None = None) -> CommandReply:
        """Send one of the payload's command requests (the bridge's own types) and wait for
        its final result."""
        command, params = encode_request(request)
        return self.command(command, params, timeout_s=timeout_s, on_progress=on_progress,
                            what=describe_request(request),
                            expect_cancelled_first=is_perch_abort(request))

    # --- the command protocol ---------------------------------------------------------------
    def command(self, command: int, params: Sequence[float], *, timeout_s: float,
                on_progress: Callable[[int], None] | None = None,
                what: str | None = None, expect_cancelled_first: bool = False) -> CommandReply:
        """COMMAND_LONG to the payload with retries, progress and a final result
        (:class:`~payload_app.ground_protocol.CommandExchange`). Returns on ACCEPTED;
        raises one of the :class:`CommandError` types otherwise. ``expect_cancelled_first``:
        the command ends a running one of the same id (an ARM_PERCH abort of a perch another
        tool started with our ids), whose CANCELLED comes first and is not this answer."""
        target = self._io.require_payload()
        what = what or COMMAND_NAMES.get(command, f"command {command}")
        ex = CommandExchange(command, tuple(params), timeout_s=timeout_s,
                             now_s=time.monotonic(), ack_timeout_s=self.ack_timeout_s,
                             retries=self.retries, poll_s=self.poll_s)
        ex.expect_stray_cancel = expect_cancelled_first
        seen_progress = -1
        with self._io.cond:
            texts_before = self._io.texts.count
            older = self._io.exchanges.get(command)
            if older is not None:  # e.g. abort() from another thread while perch() waits
                older.supersede(ex)
                self._io.cond.notify_all()
            self._io.exchanges[command] = ex
            try:
                while True:
                    self._io.check_io()
                    now = time.monotonic()
                    if ex.step(now):
                        self._io.post(self._io.m.MAVLink_command_long_message(
                            target[0], target[1], ex.command, ex.confirmation, *ex.params))
                    if ex.done:
                        break
                    if ex.result is CommandResult.IN_PROGRESS and ex.progress != seen_progress:
                        seen_progress = ex.progress
                        if on_progress is not None:
                            self._io.cond.release()  # the callback may draw, or call us
                            try:
                                on_progress(ex.progress)
                            finally:
                                self._io.cond.acquire()
                            continue
                    self._io.cond.wait(max(0.005, ex.wake_s(now) - now))
            finally:
                if self._io.exchanges.get(command) is ex:
                    del self._io.exchanges[command]
        if ex.result is CommandResult.ACCEPTED:
            return CommandReply(command, ex.result, ex.progress, ex.attempts,
                                time.monotonic() - ex.started_s)
        raise command_error(ex, what, self._io.who(), self._explanation(ex, texts_before),
                            self._io.m)

    def _explanation(self, ex: CommandExchange, texts_before: int) -> str:
        """The payload's STATUSTEXT about a command that did not end ACCEPTED (it is sent
        just after the ACK, through a rate limit: wait for it a little)."""
        with self._io.cond:  # the link notifies on every message it keeps
            return self._io.cond.wait_for(
                lambda: self._io.texts.about(ex.command, texts_before),
                0.5 if ex.final else 0.0)

    def cancel(self, command: int | None = None, *,
               confirm_s: float = CANCEL_CONFIRM_S) -> CancelReport:
        """Stop ``command``'s action (default: each of this client's commands in flight, else
        every long command of the payload). First COMMAND_CANCEL: the action ends with ACK
        CANCELLED to the commander that started it (the same system/component ids as ours;
        the cancel itself gets no ACK). Where no CANCELLED comes within ``confirm_s``, as
        through ArduPilot, which drops COMMAND_CANCEL, the command of
        :data:`~payload_app.ground_protocol.CANCEL_FALLBACK` stops it (ARM_MODE hold for a
        move, ARM_PERCH abort for a perch: the payload's own ``perch.abort_action``);
        ``confirm_s`` = 0 sends COMMAND_CANCEL only."""
        target = self._io.require_payload()
        with self._io.cond:
            running = list(self._io.exchanges)
        if command is not None:
            ids = [command]
        elif running:
            ids = running
        else:
            ids = sorted(MOTION_COMMANDS)
        t0 = time.monotonic()
        for c in ids:
            self._io.post(self._io.m.MAVLink_command_cancel_message(target[0], target[1], c))
        if confirm_s <= 0.0:
            return CancelReport(tuple(ids), (), ())
        def confirmed_now() -> list[int]:
            return [c for c in ids if self._io.cancelled_s.get(c, -math.inf) >= t0]

        with self._io.cond:
            self._io.cond.wait_for(lambda: len(confirmed_now()) == len(ids),
                                   max(0.0, t0 + confirm_s - time.monotonic()))
            confirmed = confirmed_now()
        stopped: list[str] = []
        with self._io.cond:
            perching = self._io.telemetry.perch_state != PerchState.IDLE
        for request in cancel_fallbacks([c for c in ids if c not in confirmed],
                                        known=command is not None or bool(running),
                                        perching=perching):
            what = describe_request(request)
            try:
                self.execute(request, timeout_s=30.0)  # a stow takes some seconds
                stopped.append(f"{what}: ACCEPTED")
            except CommandError as exc:
                stopped.append(f"{what}: {exc}")
        return CancelReport(tuple(ids), tuple(confirmed), tuple(stopped))

    # --- parameters (payload_app.client_params) ---------------------------------------------
    def param_get(self, name: str, *, timeout_s: float = 3.0) -> float:
        """One parameter's value (PARAM_REQUEST_READ; INT32 values decoded byte-wise)."""
        return param_get(self._io, name, retries=self.retries, timeout_s=timeout_s)

    def param_set(self, name: str, value: float, *, timeout_s: float = 3.0) -> float:
        """Set a parameter; returns the value in force. Checks the name and range against
        the payload's table first (:class:`~mavlink_bridge.params.ParamRangeError`), raises
        :class:`ParamRejectedError` if the payload kept another value and
        :class:`ParamTimeoutError` if it did not answer (an unsigned or unauthorised set
        gets no answer)."""
        return param_set(self._io, name, value, retries=self.retries, timeout_s=timeout_s)

    def params(self, *, timeout_s: float = 5.0) -> dict[str, float]:
        """Every parameter (PARAM_REQUEST_LIST; the missing ones asked by index)."""
        return all_params(self._io, timeout_s=timeout_s)

    # --- telemetry ----------------------------------------------------------------------------
    def telemetry(self) -> ArmTelemetry:
        """The latest state (NaN where nothing was heard yet)."""
        with self._io.cond:
            return self._io.snapshot(time.monotonic())

    def wait_telemetry(self, timeout_s: float = 5.0,
                       pred: Callable[[ArmTelemetry], bool] | None = None) -> ArmTelemetry:
        """The next telemetry update (that satisfies ``pred``); TimeoutError otherwise."""
        with self._io.cond:
            seen = self._io.telemetry.updates

            def update() -> ArmTelemetry | None:
                nonlocal seen
                self._io.check_io()
                if self._io.telemetry.updates == seen:
                    return None
                seen = self._io.telemetry.updates
                snap = self._io.snapshot(time.monotonic())
                return snap if pred is None or pred(snap) else None

            got = self._io.cond.wait_for(update, timeout_s)  # notified on every update
        if got is None:
            raise TelemetryTimeoutError(f"no telemetry update from {self._io.who()} within "
                                        f"{timeout_s:g} s")
        return got

    def stream(self, duration_s: float = math.inf, *,
               period_s: float = 0.0) -> Iterator[ArmTelemetry]:
        """Snapshots as telemetry arrives (at most one per ``period_s``), for ``duration_s``.
        Ends early if the link's I/O stops."""
        next_s = 0.0
        for left in for_duration(duration_s):
            try:
                snap = self.wait_telemetry(min(left, 1.0))
            except TimeoutError:
                continue
            if time.monotonic() >= next_s:
                next_s = time.monotonic() + period_s
                yield snap

    def on_telemetry(self, callback: Callable[[ArmTelemetry], None]) -> None:
        """Call ``callback`` (on the I/O thread: return quickly) with every update."""
        with self._io.cond:
            self._io.listeners.append(callback)

    def texts(self, since_s: float = -math.inf) -> list[tuple[float, int, str]]:
        """The payload's STATUSTEXTs (monotonic time, MAV_SEVERITY, text), oldest first."""
        with self._io.cond:
            return [t for t in self._io.texts.done if t[0] >= since_s]
