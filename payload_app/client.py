"""The ground side: a client of the payload for ground-station scripts and tools.

:class:`PayloadClient` talks to component 191 over any link the payload's own
:class:`~mavlink_bridge.link.MavLink` opens (``udpin:``, ``udpout:``, ``tcp:``, a serial
device), directly or through an autopilot or a router, and speaks the payload's own codec:
command ids and request types from :mod:`mavlink_bridge.commands` / :mod:`mavlink_bridge.api`,
the parameter table from :mod:`mavlink_bridge.params`, signing from
:mod:`mavlink_bridge.security`, and the ground side of the protocols (retries, progress, the
final result, telemetry decoding) from :mod:`payload_app.ground_protocol`. Nothing here
re-types a number the payload defines.

Threads: one I/O thread owns the link (pymavlink has no locking): it sends our GCS heartbeat
at 1 Hz (an autopilot forwards broadcasts only to links it has heard from), reads everything,
keeps the latest telemetry and hands COMMAND_ACK / PARAM_VALUE / STATUSTEXT to the calls
waiting for them. Calls are blocking and may come from any thread.
"""

from __future__ import annotations

import contextlib
import math
import select
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from mavlink_bridge import dialect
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
from mavlink_bridge.link import MavLink
from mavlink_bridge.params import encode_param_value
from mavlink_bridge.security import Security, SigningKeyError, load_key
from payload_app.config import PARAM_TABLE
from payload_app.ground_protocol import (
    CANCEL_CONFIRM_S,
    PAYLOAD_COMPONENT_ID,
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
    StatusTexts,
    TelemetryDecoder,
    cancel_fallbacks,
    command_error,
    describe_request,
    is_perch_abort,
    param_spec,
    param_value_of,
    text_of,
)
from payload_app.perch import PerchState

__all__ = [
    "DEFAULT_URL", "ActionTimeoutError", "ArmTelemetry", "CancelReport", "CommandCancelledError",
    "CommandDeniedError", "CommandError", "CommandFailedError", "CommandReply",
    "CommandRequestError",
    "CommandTemporarilyRejectedError", "CommandTimeoutError", "CommandUnsupportedError",
    "ParamRejectedError", "ParamTimeoutError", "PayloadClient", "PayloadClientError",
    "PayloadLinkError", "PayloadNotFoundError", "describe_request", "param_spec",
]

#: Where a ground station listens by default (the demo and MAVProxy's convention).
DEFAULT_URL = "udpin:0.0.0.0:14550"
GCS_IDS = (255, 190)  # MAVProxy's/QGC's usual system id, MAV_COMP_ID_MISSIONPLANNER
_mav = dialect.load()
MAV_TYPE_GCS: int = _mav.MAV_TYPE_GCS
MAV_AUTOPILOT_INVALID: int = _mav.MAV_AUTOPILOT_INVALID
MAV_STATE_ACTIVE: int = _mav.MAV_STATE_ACTIVE
PAYLOAD_SWITCH_S = 3.0  # silence after which another system's component 191 is followed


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
        self._link = MavLink(url, baud=baud, source_system=source_system,
                             source_component=source_component, tlog_path=tlog_path)
        self._m = self._link.module
        self._security: Security | None = None
        if key_file is not None:
            try:
                key = load_key(Path(key_file))
            except SigningKeyError as exc:  # its text names the payload's config key
                raise SigningKeyError(str(exc).replace("mavlink.signing_key_file",
                                                       "signing key file", 1)) from None
            self._security = Security(key=key)
            self._security.apply(self._link.mav)
        self.url = url
        self.source = (source_system, source_component)
        self._want_system = target_system
        self.ack_timeout_s = ack_timeout_s
        self.retries = retries
        self.poll_s = poll_s
        self._heartbeat_period_s = 1.0 / heartbeat_hz
        self._cond = threading.Condition()
        self._outbox: deque[Any] = deque()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._io_error = ""
        # state below is written by the I/O thread under _cond
        self._payload: tuple[int, int] | None = None
        self._telemetry = TelemetryDecoder()
        self._exchanges: dict[int, CommandExchange] = {}
        self._cancelled_s: dict[int, float] = {}  # command -> last final CANCELLED to us
        self._params: dict[str, tuple[float, int, int, float]] = {}  # value, index, count, t
        self._texts = StatusTexts()
        self._listeners: list[Callable[[ArmTelemetry], None]] = []

    # --- lifetime ---------------------------------------------------------------------------
    def __enter__(self) -> PayloadClient:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Open the link and start the I/O thread (``connect`` does it if needed)."""
        if self._thread is not None:
            return
        if not self._link.open():
            raise PayloadLinkError(f"{self._link.last_error}: check the connection URL "
                                   "(udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or "
                                   "a serial device)")
        self._thread = threading.Thread(target=self._run, name="payload-client-io",
                                        daemon=True)
        self._thread.start()

    def connect(self, timeout_s: float = 10.0) -> tuple[int, int]:
        """Open the link and wait for the payload's heartbeat; returns its (system, component).
        Raises :class:`PayloadNotFoundError` if none arrives within ``timeout_s``."""
        self.open()
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._payload is None:
                self._check_io()
                left = deadline - time.monotonic()
                if left <= 0:
                    who = (f"system {self._want_system}, component {PAYLOAD_COMPONENT_ID}"
                           if self._want_system else f"component {PAYLOAD_COMPONENT_ID}")
                    raise PayloadNotFoundError(
                        f"no heartbeat of the payload ({who}) on {self.url} within "
                        f"{timeout_s:g} s: is the payload running, and does this link reach "
                        "it (an autopilot forwards it to the GCS links it has heard from)?")
                self._cond.wait(min(left, 0.1))
            return self._payload

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._link.close()
        self._wake_r.close()
        self._wake_w.close()

    @property
    def payload_ids(self) -> tuple[int, int] | None:
        with self._cond:
            return self._payload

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
        target = self._require_payload()
        what = what or COMMAND_NAMES.get(command, f"command {command}")
        ex = CommandExchange(command, tuple(params), timeout_s=timeout_s,
                             now_s=time.monotonic(), ack_timeout_s=self.ack_timeout_s,
                             retries=self.retries, poll_s=self.poll_s)
        ex.expect_stray_cancel = expect_cancelled_first
        seen_progress = -1
        with self._cond:
            texts_before = self._texts.count
            older = self._exchanges.get(command)
            if older is not None:  # e.g. abort() from another thread while perch() waits
                older.supersede(ex)
                self._cond.notify_all()
            self._exchanges[command] = ex
            try:
                while True:
                    self._check_io()
                    now = time.monotonic()
                    if ex.step(now):
                        self._post(self._m.MAVLink_command_long_message(
                            target[0], target[1], ex.command, ex.confirmation, *ex.params))
                    if ex.done:
                        break
                    if ex.result is CommandResult.IN_PROGRESS and ex.progress != seen_progress:
                        seen_progress = ex.progress
                        if on_progress is not None:
                            self._cond.release()  # the callback may draw, or call us
                            try:
                                on_progress(ex.progress)
                            finally:
                                self._cond.acquire()
                            continue
                    self._cond.wait(max(0.005, ex.wake_s(now) - now))
            finally:
                if self._exchanges.get(command) is ex:
                    del self._exchanges[command]
        if ex.result is CommandResult.ACCEPTED:
            return CommandReply(command, ex.result, ex.progress, ex.attempts,
                                time.monotonic() - ex.started_s)
        raise command_error(ex, what, self._who(), self._explanation(ex, texts_before), self._m)

    def _explanation(self, ex: CommandExchange, texts_before: int) -> str:
        """The payload's STATUSTEXT about a command that did not end ACCEPTED (it is sent
        just after the ACK, through a rate limit: wait for it a little)."""
        end = time.monotonic() + (0.5 if ex.final else 0.0)
        with self._cond:
            text = self._texts.about(ex.command, texts_before)
            while not text and time.monotonic() < end:
                self._cond.wait(0.05)
                text = self._texts.about(ex.command, texts_before)
        return text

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
        target = self._require_payload()
        with self._cond:
            running = list(self._exchanges)
        if command is not None:
            ids = [command]
        elif running:
            ids = running
        else:
            ids = sorted(MOTION_COMMANDS)
        t0 = time.monotonic()
        for c in ids:
            self._post(self._m.MAVLink_command_cancel_message(target[0], target[1], c))
        if confirm_s <= 0.0:
            return CancelReport(tuple(ids), (), ())
        end = t0 + confirm_s
        with self._cond:
            while True:
                confirmed = [c for c in ids if self._cancelled_s.get(c, -math.inf) >= t0]
                left = end - time.monotonic()
                if len(confirmed) == len(ids) or left <= 0.0:
                    break
                self._cond.wait(min(left, 0.05))
        stopped: list[str] = []
        with self._cond:
            perching = self._telemetry.perch_state != PerchState.IDLE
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

    # --- parameters -------------------------------------------------------------------------
    def param_get(self, name: str, *, timeout_s: float = 3.0) -> float:
        """One parameter's value (PARAM_REQUEST_READ; INT32 values decoded byte-wise)."""
        spec = param_spec(name)
        target = self._require_payload()
        t_sent = time.monotonic()
        for _ in range(max(1, self.retries)):
            self._post(self._m.MAVLink_param_request_read_message(
                target[0], target[1], spec.name.encode("ascii"), -1))
            got = self._wait_param(spec.name, t_sent, timeout_s / max(1, self.retries))
            if got is not None:
                return got
        raise ParamTimeoutError(f"no PARAM_VALUE for {spec.name} from {self._who()} within "
                                f"{timeout_s:g} s")

    def param_set(self, name: str, value: float, *, timeout_s: float = 3.0) -> float:
        """Set a parameter; returns the value in force. Checks the name and range against
        the payload's table first (:class:`~mavlink_bridge.params.ParamRangeError`), raises
        :class:`ParamRejectedError` if the payload kept another value and
        :class:`ParamTimeoutError` if it did not answer (an unsigned or unauthorised set
        gets no answer)."""
        spec = param_spec(name)
        checked = spec.check(value)
        target = self._require_payload()
        texts_before = self._texts.count
        t_sent = time.monotonic()
        got: float | None = None
        for _ in range(max(1, self.retries)):
            self._post(self._m.MAVLink_param_set_message(
                target[0], target[1], spec.name.encode("ascii"),
                encode_param_value(spec, checked), int(spec.type)))
            got = self._wait_param(spec.name, t_sent, timeout_s / max(1, self.retries))
            if got is not None:
                break
        if got is None:
            raise ParamTimeoutError(
                f"no PARAM_VALUE for {spec.name} from {self._who()} within {timeout_s:g} s "
                "after PARAM_SET: a payload with signing on ignores an unsigned set or one "
                "from a commander it does not allow")
        if not _same_float32(got, checked):
            with self._cond:
                end = time.monotonic() + 0.5
                text = self._param_text(texts_before)
                while not text and time.monotonic() < end:
                    self._cond.wait(0.05)
                    text = self._param_text(texts_before)
            raise ParamRejectedError(
                f"{spec.name} = {_with_unit(checked, spec.unit)}: the payload kept "
                f"{_with_unit(got, spec.unit)}" + (f" ({text})" if text else ""),
                name=spec.name, value_in_force=got)
        return got

    def params(self, *, timeout_s: float = 5.0) -> dict[str, float]:
        """Every parameter (PARAM_REQUEST_LIST; the missing ones asked by index)."""
        target = self._require_payload()
        t_sent = time.monotonic()
        self._post(self._m.MAVLink_param_request_list_message(target[0], target[1]))
        deadline = t_sent + timeout_s
        quiet_s = 0.5
        with self._cond:
            while True:
                fresh = {k: v for k, v in self._params.items() if v[3] >= t_sent}
                count = max((v[2] for v in fresh.values()), default=len(PARAM_TABLE))
                if fresh and len(fresh) >= count:
                    break
                last = max((v[3] for v in fresh.values()), default=t_sent)
                now = time.monotonic()
                if now >= deadline:
                    missing = sorted({s.name for s in PARAM_TABLE} - set(fresh))
                    raise ParamTimeoutError(
                        f"only {len(fresh)} of {count} parameters from {self._who()} within "
                        f"{timeout_s:g} s" + (f" (missing {', '.join(missing)})"
                                               if missing else ""))
                if now - last >= quiet_s:  # ask for the missing ones by index
                    have = {v[1] for v in fresh.values()}
                    for index in range(count):
                        if index not in have:
                            self._post(self._m.MAVLink_param_request_read_message(
                                target[0], target[1], b"", index))
                    quiet_s += 0.5
                self._cond.wait(0.05)
            ordered = sorted(fresh.items(), key=lambda kv: kv[1][1])
        return {k: v[0] for k, v in ordered}

    def _wait_param(self, name: str, since_s: float, timeout_s: float) -> float | None:
        end = time.monotonic() + timeout_s
        with self._cond:
            while True:
                self._check_io()
                got = self._params.get(name)
                if got is not None and got[3] >= since_s:
                    return got[0]
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(min(left, 0.1))

    def _param_text(self, since: int) -> str:
        return next((t for _s, _v, t in reversed(self._texts.since(since))
                     if t.startswith("param")), "")

    # --- telemetry ----------------------------------------------------------------------------
    def telemetry(self) -> ArmTelemetry:
        """The latest state (NaN where nothing was heard yet)."""
        with self._cond:
            return self._snapshot(time.monotonic())

    def wait_telemetry(self, timeout_s: float = 5.0,
                       pred: Callable[[ArmTelemetry], bool] | None = None) -> ArmTelemetry:
        """The next telemetry update (that satisfies ``pred``); TimeoutError otherwise."""
        end = time.monotonic() + timeout_s
        with self._cond:
            seen = self._telemetry.updates
            while True:
                self._check_io()
                if self._telemetry.updates != seen:
                    seen = self._telemetry.updates
                    snap = self._snapshot(time.monotonic())
                    if pred is None or pred(snap):
                        return snap
                left = end - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no telemetry update from {self._who()} within "
                                       f"{timeout_s:g} s")
                self._cond.wait(min(left, 0.1))

    def stream(self, duration_s: float = math.inf, *,
               period_s: float = 0.0) -> Iterator[ArmTelemetry]:
        """Snapshots as telemetry arrives (at most one per ``period_s``), for ``duration_s``.
        Ends early if the link's I/O stops."""
        end = time.monotonic() + duration_s
        next_s = 0.0
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            try:
                snap = self.wait_telemetry(min(left, 1.0))
            except TimeoutError:
                continue
            if time.monotonic() >= next_s:
                next_s = time.monotonic() + period_s
                yield snap

    def on_telemetry(self, callback: Callable[[ArmTelemetry], None]) -> None:
        """Call ``callback`` (on the I/O thread: return quickly) with every update."""
        with self._cond:
            self._listeners.append(callback)

    def texts(self, since_s: float = -math.inf) -> list[tuple[float, int, str]]:
        """The payload's STATUSTEXTs (monotonic time, MAV_SEVERITY, text), oldest first."""
        with self._cond:
            return [t for t in self._texts.done if t[0] >= since_s]

    def _snapshot(self, now_s: float) -> ArmTelemetry:
        c = self._link.counters
        return self._telemetry.snapshot(now_s, self._payload, c.messages_in, c.drops)

    # --- I/O thread -----------------------------------------------------------------------
    def _post(self, msg: Any) -> None:
        with self._cond:
            self._outbox.append(msg)
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")

    def _require_payload(self) -> tuple[int, int]:
        with self._cond:
            self._check_io()
            if self._payload is None:
                raise PayloadNotFoundError("not connected: call connect() first")
            return self._payload

    def _check_io(self) -> None:
        if self._io_error:
            raise PayloadLinkError(self._io_error)
        if self._thread is None:
            raise PayloadLinkError("the client is not open (call connect())")

    def _who(self) -> str:
        ids = self._payload
        return f"{ids[0]}:{ids[1]}" if ids else f"component {PAYLOAD_COMPONENT_ID}"

    def _run(self) -> None:
        next_hb = 0.0
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if not self._link.maintain():
                    self._stop.wait(0.1)
                    continue
                if now >= next_hb:
                    next_hb = now + self._heartbeat_period_s
                    self._link.send(self._m.MAVLink_heartbeat_message(
                        MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3))
                while True:
                    with self._cond:
                        msg = self._outbox.popleft() if self._outbox else None
                    if msg is None:
                        break
                    self._link.send(msg)
                fds: list[Any] = [self._wake_r]
                fd = self._link.fileno()
                if fd is not None:
                    fds.append(fd)
                wait_s = max(0.0, min(0.05, next_hb - time.monotonic()))
                ready, _, _ = select.select(fds, [], [], wait_s)
                if self._wake_r in ready:
                    with contextlib.suppress(BlockingIOError):
                        self._wake_r.recv(4096)
                for m in self._link.receive():
                    self._on_message(m)
            with self._cond:  # closing: what was posted last (a cancel) still goes out
                pending, self._outbox = list(self._outbox), deque()
            for msg in pending:
                self._link.send(msg)
        except Exception as exc:  # the I/O thread ends: every waiting call is told why
            with self._cond:
                self._io_error = f"link {self.url} stopped: {exc}"
                self._cond.notify_all()
        if self._security is not None:
            with contextlib.suppress(OSError):
                self._security.persist_timestamp()

    def _on_message(self, msg: Any) -> None:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        now = time.monotonic()
        listeners: list[Callable[[ArmTelemetry], None]] = []
        snap: ArmTelemetry | None = None
        with self._cond:
            if kind == "HEARTBEAT" and src[1] == PAYLOAD_COMPONENT_ID and (
                    self._want_system is None or src[0] == self._want_system):
                if self._payload is None or (
                        src != self._payload
                        and now - self._telemetry.heartbeat_s > PAYLOAD_SWITCH_S):
                    # the first payload heard; another system's 191 only once the first one
                    # fell silent (with system_id "auto" the payload changes its id once it
                    # has heard the autopilot)
                    self._payload = src
                elif src != self._payload:
                    return
            if src != self._payload:
                return
            if kind == "COMMAND_ACK":
                if msg.result == CommandResult.CANCELLED and msg.target_system in (
                        0, self.source[0]) and msg.target_component in (0, self.source[1]):
                    self._cancelled_s[msg.command] = now
                ex = self._exchanges.get(msg.command)
                if ex is not None and msg.target_system in (0, self.source[0]) and \
                        msg.target_component in (0, self.source[1]):
                    ex.on_ack(msg.result, msg.progress, msg.result_param2, now)
            elif kind == "PARAM_VALUE":
                name, value = param_value_of(msg)
                self._params[name] = (value, msg.param_index, msg.param_count, now)
            elif kind == "STATUSTEXT":
                self._texts.add(now, msg.severity, text_of(msg), getattr(msg, "id", 0),
                                getattr(msg, "chunk_seq", 0))
            elif self._telemetry.feed(msg, now):
                listeners = list(self._listeners)
                if listeners:
                    snap = self._snapshot(now)
            elif kind != "HEARTBEAT":
                return
            self._cond.notify_all()
        for cb in listeners:
            assert snap is not None
            with contextlib.suppress(Exception):
                cb(snap)


def _with_unit(value: float, unit: str) -> str:
    return f"{value:g} {unit}" if unit else f"{value:g}"


def _same_float32(a: float, b: float) -> bool:
    return struct.pack("<f", a) == struct.pack("<f", b)
