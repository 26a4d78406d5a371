"""A MAVProxy module for the continuum-arm payload (component 191).

Load it in MAVProxy with ``module load payload_app.mavproxy_payload`` (MAVProxy tries
``MAVProxy.modules.mavproxy_<name>`` first, then imports ``<name>`` as a Python module: the
installed continuum-payload package provides this one). It adds::

    payload status                          the arm's state, one line
    payload set THETA_DEG [DELTA_DEG [MOVE_TIME_S]]
    payload tip X_MM Y_MM Z_MM [MOVE_TIME_S]
    payload perch [THRESHOLD_N [APPROACH_THETA_DEG [APPROACH_DELTA_DEG]]]
    payload release | abort | tare
    payload mode limp|hold|stow
    payload cancel
    payload param get|set NAME [VALUE]
    payload control take|release            the arm's control lock (ARM_CONTROL)

with tab completion, progress lines while an action is IN_PROGRESS, the final result, and the
arm's state in the console's status area (a line whenever the perch state changes). It uses
MAVProxy's own link and loop; the protocol (retries with ``confirmation``, polling a running
action, the final result and its explanation, telemetry decoding) is the payload's own ground
side, :mod:`payload_app.ground_protocol`, as the Python client uses it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from continuum_payload.errors import PayloadOperationError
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
    encode_request,
)
from mavlink_bridge.params import encode_param_value
from payload_app.config import PARAM_TABLE
from payload_app.ground_protocol import (
    CANCEL_CONFIRM_S,
    PAYLOAD_COMPONENT_ID,
    CommandExchange,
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


class ConsoleUsageError(PayloadOperationError, ValueError):
    """A ``payload`` console command that cannot run as typed (its usage is printed)."""


def _mavproxy_module_base() -> type:
    """MAVProxy's module base class; ``object`` where MAVProxy is not installed (then nothing
    loads this module but a tool that imports every module of the package)."""
    try:
        from MAVProxy.modules.lib import mp_module
    except ImportError:
        return object
    return mp_module.MPModule  # type: ignore[no-any-return]


ACTIONS = ("status", "set", "tip", "perch", "release", "abort", "tare", "mode", "cancel",
           "param", "control")
#: MAVProxy completion rules: ``<a|b>`` are the choices of one word. An action with arguments
#: to complete has its own rule only (MAVProxy's completer fails on a rule shorter than the
#: words typed once its first word matches).
COMPLETIONS = [
    f"<{'|'.join(a for a in ACTIONS if a not in ('mode', 'param', 'control'))}>",
    f"mode <{'|'.join(m.name.lower() for m in DriveMode)}>",
    "control <take|release>",
    f"param <get|set> <{'|'.join(s.name for s in PARAM_TABLE)}>",
]
PERCH_DEFAULTS = ("PERCH_CONT_THR", "PERCH_APPR_TH", "PERCH_APPR_DL")
EXPLANATION_WAIT_S = 0.5  # the payload's STATUSTEXT about a denial follows its ACK
PARAM_WAIT_S = 3.0

USAGE = """usage: payload status
       payload set THETA_DEG [DELTA_DEG [MOVE_TIME_S]]
       payload tip X_MM Y_MM Z_MM [MOVE_TIME_S]
       payload perch [THRESHOLD_N [APPROACH_THETA_DEG [APPROACH_DELTA_DEG]]]
       payload release | abort | tare | cancel
       payload mode limp|hold|stow
       payload param get NAME | payload param set NAME VALUE
       payload control take|release"""


class _Pending:
    """A command in flight and how it is reported."""

    def __init__(self, ex: CommandExchange, what: str, texts_before: int) -> None:
        self.ex = ex
        self.what = what
        self.texts_before = texts_before
        self.shown_progress = -1
        self.done_s: float | None = None


class PayloadModule(_mavproxy_module_base()):  # type: ignore[misc]
    def __init__(self, mpstate: Any) -> None:
        # multi_vehicle: MAVProxy passes other components' heartbeats only to those
        super().__init__(mpstate, "payload", "continuum arm payload (component 191)",
                         multi_vehicle=True)
        self.add_command("payload", self.cmd_payload, "continuum arm payload", COMPLETIONS)
        self._m = dialect.load()  # COMMAND_CANCEL (80) is ours, not in MAVProxy's dialect
        self.ids: tuple[int, int] | None = None
        self.telemetry = TelemetryDecoder()
        self.texts = StatusTexts()
        self.params: dict[str, tuple[float, float]] = {}  # name -> (value, time heard)
        self.pending: dict[int, _Pending] = {}
        self._param_waits: list[tuple[float, list[str], Callable[[], None]]] = []
        self._cancelled_s: dict[int, float] = {}  # command -> last final CANCELLED to us
        #: sent, due, ids, whether they are known to run (this module started them)
        self._cancel_check: tuple[float, float, list[int], bool] | None = None
        self._last_state: Any = None

    # --- commands -----------------------------------------------------------------------------
    def cmd_payload(self, args: list[str]) -> None:
        try:
            self._dispatch(args)
        except (ValueError, KeyError, IndexError) as exc:
            print(f"payload: {exc}")
            print(USAGE)

    def _dispatch(self, args: list[str]) -> None:
        if not args:
            print(USAGE)
            return
        action, rest = args[0], args[1:]

        def numbers(least: int, most: int, what: str) -> list[float]:
            if not least <= len(rest) <= most:
                raise ConsoleUsageError(f"{action} takes {what}")
            return [float(v) for v in rest]

        if action == "status":
            print(self.status_line())
        elif action == "set":
            v = numbers(1, 3, "THETA_DEG [DELTA_DEG [MOVE_TIME_S]]")
            v += [0.0, 2.0][len(v) - 1:]
            self.start(SetConfigurationRequest(v[0], v[1], v[2]))
        elif action == "tip":
            v = numbers(3, 4, "X_MM Y_MM Z_MM [MOVE_TIME_S]")
            v += [2.0][len(v) - 3:]
            self.start(SetTipPositionRequest(v[0], v[1], v[2], v[3]))
        elif action == "perch":
            self._perch(numbers(0, 3, "[THRESHOLD_N [APPROACH_THETA_DEG [APPROACH_DELTA_DEG]]]"))
        elif action in ("release", "abort"):
            self.start(PerchRequest(PerchAction[action.upper()]))
        elif action == "tare":
            self.start(TareRequest())
        elif action == "mode":
            if len(rest) != 1:
                raise ConsoleUsageError("mode takes limp, hold or stow")
            self.start(ModeRequest(DriveMode[rest[0].upper()]))
        elif action == "cancel":
            self.cancel()
        elif action == "param":
            self._param(rest)
        elif action == "control":
            if rest not in (["take"], ["release"]):
                raise ConsoleUsageError("control takes take or release")
            self._send_command(CMD_ARM_CONTROL, (1.0 if rest[0] == "take" else 0.0,),
                               f"ARM_CONTROL {rest[0]}", 5.0)
        else:
            raise ConsoleUsageError(f"unknown action {action!r}")

    def _perch(self, given: list[float]) -> None:
        missing = list(PERCH_DEFAULTS[len(given):])
        if not missing:
            self.start(PerchRequest(PerchAction.START, *given[:3]))
            return
        print(f"payload: reading the payload's {', '.join(missing)} for the values not given")

        def go() -> None:
            values = [*given, *(self.params[n][0] for n in missing)]
            self.start(PerchRequest(PerchAction.START, *values[:3]))
        self._after_params(missing, go)

    def _param(self, rest: list[str]) -> None:
        if len(rest) < 2 or rest[0] not in ("get", "set") or (rest[0] == "set") != (len(rest) == 3):
            raise ConsoleUsageError("param get NAME | param set NAME VALUE")
        spec = param_spec(rest[1])
        if rest[0] == "get":
            self._after_params([spec.name], lambda: self._show_param(spec.name))
        else:
            value = spec.check(float(rest[2]))
            target = self._target()
            self.master.mav.param_set_send(target[0], target[1], spec.name.encode("ascii"),
                                           encode_param_value(spec, value), int(spec.type))
            self.params.pop(spec.name, None)
            self._param_waits.append((time.monotonic() + PARAM_WAIT_S, [spec.name],
                                      lambda: self._show_param(spec.name)))

    def _show_param(self, name: str) -> None:
        spec = param_spec(name)
        print(f"payload: {name} = {self.params[name][0]:g} {spec.unit}".rstrip())

    def _after_params(self, names: list[str], then: Callable[[], None]) -> None:
        target = self._target()
        for name in names:
            self.params.pop(name, None)
            self.master.mav.param_request_read_send(target[0], target[1],
                                                    name.encode("ascii"), -1)
        self._param_waits.append((time.monotonic() + PARAM_WAIT_S, names, then))

    def start(self, request: CommandRequest) -> None:
        """Send one of the payload's commands; progress and the result are printed."""
        command, params = encode_request(request)
        timeout_s = getattr(request, "move_time_s", 0.0) + 15.0 if isinstance(
            request, SetConfigurationRequest | SetTipPositionRequest) else 180.0
        self._send_command(command, params, describe_request(request), timeout_s,
                           expect_cancelled_first=is_perch_abort(request))

    def _send_command(self, command: int, params: tuple[float, ...], what: str,
                      timeout_s: float, *, expect_cancelled_first: bool = False) -> None:
        """``expect_cancelled_first``: the command ends a running one of the same id (a perch
        abort), whose CANCELLED comes first and is not this one's answer."""
        self._target()
        now = time.monotonic()
        ex = CommandExchange(command, params, timeout_s=timeout_s, now_s=now)
        ex.expect_stray_cancel = expect_cancelled_first
        older = self.pending.get(command)
        if older is not None:
            older.ex.supersede(ex)
            print(f"payload: {command_error(older.ex, older.what, '', '', self._m)}")
        self.pending[command] = _Pending(ex, what, self.texts.count)
        self._step(now)

    def cancel(self) -> None:
        target = self._target()
        ids = list(self.pending) or sorted(MOTION_COMMANDS)
        for c in ids:
            self.master.mav.send(self._m.MAVLink_command_cancel_message(target[0], target[1], c))
        print("payload: COMMAND_CANCEL sent for "
              + ", ".join(COMMAND_NAMES.get(c, str(c)) for c in ids))
        now = time.monotonic()
        self._cancel_check = (now, now + CANCEL_CONFIRM_S, ids, bool(self.pending))

    def _check_cancel(self, now: float) -> None:
        """No CANCELLED within CANCEL_CONFIRM_S (ArduPilot drops COMMAND_CANCEL): stop the
        actions with their fallback commands (ARM_MODE hold for a move, ARM_PERCH abort for a
        perch: the payload's own abort action)."""
        if self._cancel_check is None or now < self._cancel_check[1]:
            return
        sent, _due, ids, known = self._cancel_check
        self._cancel_check = None
        left = [c for c in ids if self._cancelled_s.get(c, -1.0) < sent]
        perching = self.telemetry.perch_state != PerchState.IDLE
        for request in cancel_fallbacks(left, known=known, perching=perching):
            print(f"payload: no CANCELLED came back (ArduPilot drops COMMAND_CANCEL): "
                  f"sending {describe_request(request)}")
            self.start(request)

    def _target(self) -> tuple[int, int]:
        if self.ids is None:
            raise ConsoleUsageError("no heartbeat of component 191 heard yet")
        return self.ids

    # --- MAVProxy hooks -----------------------------------------------------------------------
    def idle_task(self) -> None:
        now = time.monotonic()
        self._step(now)
        self._check_cancel(now)
        for entry in list(self._param_waits):
            deadline, names, then = entry
            if all(n in self.params for n in names):
                self._param_waits.remove(entry)
                then()
            elif now >= deadline:
                self._param_waits.remove(entry)
                print(f"payload: no PARAM_VALUE for {', '.join(names)} within "
                      f"{PARAM_WAIT_S:g} s (a payload with signing on ignores an unsigned "
                      "PARAM_SET)")

    def _step(self, now: float) -> None:
        for command, p in list(self.pending.items()):
            ex = p.ex
            if ex.step(now) and self.ids is not None:
                self.master.mav.command_long_send(self.ids[0], self.ids[1], ex.command,
                                                  ex.confirmation, *ex.params)
            if ex.result is CommandResult.IN_PROGRESS and ex.progress != p.shown_progress:
                p.shown_progress = ex.progress
                print(f"payload: {COMMAND_NAMES.get(command, command)} in progress "
                      f"{ex.progress} %")
            if not ex.done:
                continue
            if ex.result is CommandResult.ACCEPTED:
                del self.pending[command]
                print(f"payload: {p.what}: ACCEPTED after {now - ex.started_s:.1f} s")
                continue
            p.done_s = p.done_s if p.done_s is not None else now
            text = self.texts.about(command, p.texts_before)
            if text or now - p.done_s >= EXPLANATION_WAIT_S or ex.timed_out:
                del self.pending[command]
                who = f"{self.ids[0]}:{self.ids[1]}" if self.ids else "component 191"
                print(f"payload: {command_error(ex, p.what, who, text, self._m)}")

    def mavlink_packet(self, m: Any) -> None:
        src = (m.get_srcSystem(), m.get_srcComponent())
        kind = m.get_type()
        if kind == "HEARTBEAT" and src[1] == PAYLOAD_COMPONENT_ID and self.ids is None:
            self.ids = src
            print(f"payload: found the continuum arm at {src[0]}:{src[1]}")
        if src != self.ids:
            return
        now = time.monotonic()
        if kind == "COMMAND_ACK":
            p = self.pending.get(m.command)
            to_us = m.target_system in (0, self.master.mav.srcSystem) and \
                m.target_component in (0, self.master.mav.srcComponent)
            if to_us and m.result == CommandResult.CANCELLED:
                self._cancelled_s[m.command] = now
            if p is not None and to_us:
                p.ex.on_ack(m.result, m.progress, m.result_param2, now)
                self._step(now)
        elif kind == "STATUSTEXT":
            self.texts.add(now, m.severity, text_of(m), getattr(m, "id", 0),
                           getattr(m, "chunk_seq", 0))
        elif kind == "PARAM_VALUE":
            name, value = param_value_of(m)
            self.params[name] = (value, now)
        elif self.telemetry.feed(m, now) or kind == "HEARTBEAT":
            self._show_state()

    # --- status -------------------------------------------------------------------------------
    def status_line(self) -> str:
        t = self.telemetry.snapshot(time.monotonic(), self.ids)
        if self.ids is None:
            return "payload: no heartbeat of component 191 heard yet"
        fx, fy, fz = t.force_base_n
        return (f"payload {t.system_id}:{t.component_id}: {t.health_name} "
                f"perch {t.perch_state_name} theta {t.theta_deg:.1f} deg delta "
                f"{t.delta_deg:.1f} deg |F| {t.fmag_n:.2f} N F [{fx:.2f}, {fy:.2f}, {fz:.2f}] "
                f"N contact {'YES' if t.contact else 'no'}")

    def _show_state(self) -> None:
        t = self.telemetry
        self.console.set_status("ARM", f"ARM {getattr(t.perch_state, 'name', t.perch_state)} "
                                f"|F| {t.fmag_n:.2f}N", row=4)
        if t.perch_state != self._last_state:
            if self._last_state is not None:
                print(f"payload: perch state {getattr(t.perch_state, 'name', t.perch_state)}")
            self._last_state = t.perch_state


def init(mpstate: Any) -> PayloadModule:
    """MAVProxy's entry point."""
    return PayloadModule(mpstate)
