"""`continuum-payload gcs …`: the operator's command line, on :class:`PayloadClient`.

Each subcommand connects, finds component 191 by its heartbeat, does one thing and exits with
a code that follows the MAV_RESULT of the payload's answer (:func:`exit_code`): 0 accepted,
10 + MAV_RESULT otherwise, 1 when the payload could not be reached, 2 for bad usage.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import IO, Any

from mavlink_bridge.api import CommandResult, DriveMode
from mavlink_bridge.commands import COMMAND_NAMES, MOTION_COMMANDS
from mavlink_bridge.link import LinkError, LinkUrlError
from payload_app.client import (
    DEFAULT_URL,
    GCS_IDS,
    ActionTimeoutError,
    ArmTelemetry,
    CommandError,
    CommandReply,
    ParamRejectedError,
    PayloadClient,
    PayloadClientError,
    param_spec,
)
from payload_app.config import PARAM_TABLE

EXIT_OK = 0
EXIT_FAILURE = 1  # the link or the payload could not be reached, or did not answer
EXIT_USAGE = 2
#: A command that did not end ACCEPTED exits with this + its MAV_RESULT: 11 temporarily
#: rejected, 12 denied, 13 unsupported, 14 failed, 15 still in progress when the time ran
#: out, 16 cancelled. A parameter the payload refused exits 12 (denied).
EXIT_MAV_RESULT_BASE = 10


def exit_code(result: CommandResult | None) -> int:
    """The exit code of a command's final MAV_RESULT (None: never answered)."""
    if result is None:
        return EXIT_FAILURE
    if result is CommandResult.ACCEPTED:
        return EXIT_OK
    return EXIT_MAV_RESULT_BASE + int(result)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "gcs", help="command and watch the payload from the ground station",
        description="The operator's command line: connect to the payload (component 191) on "
        "a MAVLink link, directly or through the autopilot, watch it and command it. Exit 0 "
        "when the payload accepted, 10 + MAV_RESULT when it did not (11 temporarily rejected, "
        "12 denied, 13 unsupported, 14 failed, 15 still in progress, 16 cancelled), 1 when it "
        "could not be reached, 2 for bad usage.")
    common = argparse.ArgumentParser(add_help=False)
    g = common.add_argument_group("link")
    g.add_argument("--connect", default=DEFAULT_URL, metavar="URL",
                   help=f"MAVLink link to the payload or the autopilot (default {DEFAULT_URL}: "
                   "where the demo and an autopilot's GCS port send): udpin:/udpout:/tcp:"
                   "HOST:PORT or a serial device[,BAUD]")
    g.add_argument("--baud", type=int, default=57600, help="serial baud (default 57600)")
    g.add_argument("--key-file", default=None, metavar="FILE",
                   help="sign with this MAVLink 2 key (32 bytes or 64 hex characters; the "
                   "payload's mavlink.signing_key_file)")
    g.add_argument("--target-system", type=int, default=None, metavar="ID",
                   help="the payload's system id (default: the first component 191 heard)")
    g.add_argument("--source-system", type=int, default=GCS_IDS[0], metavar="ID",
                   help=f"our system id (default {GCS_IDS[0]})")
    g.add_argument("--source-component", type=int, default=GCS_IDS[1], metavar="ID",
                   help=f"our component id (default {GCS_IDS[1]})")
    g.add_argument("--wait", type=float, default=10.0, metavar="S",
                   help="how long to wait for the payload's heartbeat (default 10 s)")
    g.add_argument("--plain", action="store_true", help="plain lines even on a terminal")
    gsub = p.add_subparsers(dest="gcs_command", metavar="ACTION")
    gsub.required = True

    s = gsub.add_parser("status", parents=[common], help="live view of the arm's state")
    s.add_argument("--once", action="store_true",
                   help="print one complete snapshot and exit")
    s.add_argument("--json", action="store_true", help="with --once: as JSON")
    s.add_argument("--duration", type=float, default=0.0, metavar="S",
                   help="end the live view after S seconds (default: until Ctrl-C)")
    s.set_defaults(func=_run_status)

    s = gsub.add_parser("set-configuration", parents=[common],
                        help="bend the arm to θ, δ (ARM_SET_CONFIGURATION)")
    s.add_argument("--theta-deg", type=float, required=True, help="bending angle θ, deg")
    s.add_argument("--delta-deg", type=float, default=0.0,
                   help="bending-plane angle δ, deg (default 0)")
    s.add_argument("--move-time-s", type=float, default=2.0, help="move time, s (default 2)")
    _timeout(s, None)
    s.set_defaults(func=_command(lambda c, a, cb: c.set_configuration(
        a.theta_deg, a.delta_deg, a.move_time_s, timeout_s=a.timeout, on_progress=cb)))

    s = gsub.add_parser("tip-position", parents=[common],
                        help="move the tip to x, y, z in the arm base frame "
                        "(ARM_SET_TIP_POSITION)")
    for axis in ("x", "y", "z"):
        s.add_argument(f"--{axis}-mm", type=float, required=True, help=f"tip {axis}, mm")
    s.add_argument("--move-time-s", type=float, default=2.0, help="move time, s (default 2)")
    _timeout(s, None)
    s.set_defaults(func=_command(lambda c, a, cb: c.tip_position(
        a.x_mm, a.y_mm, a.z_mm, a.move_time_s, timeout_s=a.timeout, on_progress=cb)))

    s = gsub.add_parser("perch", parents=[common],
                        help="start perching; returns once PERCHED (ARM_PERCH start)")
    s.add_argument("--threshold-n", type=float, default=None,
                   help="contact force threshold, N (default: the payload's PERCH_CONT_THR)")
    s.add_argument("--approach-theta-deg", type=float, default=None,
                   help="approach θ, deg (default: PERCH_APPR_TH)")
    s.add_argument("--approach-delta-deg", type=float, default=None,
                   help="approach δ, deg (default: PERCH_APPR_DL)")
    _timeout(s, 180.0)
    s.set_defaults(func=_command(lambda c, a, cb: c.perch(
        a.threshold_n, a.approach_theta_deg, a.approach_delta_deg, timeout_s=a.timeout,
        on_progress=cb)))

    s = gsub.add_parser("release", parents=[common],
                        help="release the perch and stow; returns once IDLE")
    _timeout(s, 60.0)
    s.set_defaults(func=_command(lambda c, a, cb: c.release(timeout_s=a.timeout,
                                                            on_progress=cb)))

    s = gsub.add_parser("abort", parents=[common], help="abort a perch (ARM_PERCH abort)")
    _timeout(s, 10.0)
    s.set_defaults(func=_command(lambda c, a, _cb: c.abort(timeout_s=a.timeout)))

    s = gsub.add_parser("tare", parents=[common],
                        help="zero the force estimate; the arm must be unloaded (ARM_TARE)")
    _timeout(s, 15.0)
    s.set_defaults(func=_command(lambda c, a, _cb: c.tare(timeout_s=a.timeout)))

    s = gsub.add_parser("mode", parents=[common], help="limp (torque off), hold or stow")
    s.add_argument("mode", choices=[m.name.lower() for m in DriveMode])
    _timeout(s, 30.0)
    s.set_defaults(func=_command(lambda c, a, cb: c.mode(a.mode, timeout_s=a.timeout,
                                                         on_progress=cb)))

    s = gsub.add_parser("cancel", parents=[common],
                        help="cancel the action this ground station started (COMMAND_CANCEL)")
    names = {COMMAND_NAMES[c].lower().removeprefix("arm_").replace("_", "-"): c
             for c in sorted(MOTION_COMMANDS)}
    s.add_argument("--command", choices=sorted(names), default=None,
                   help="which action (default: every long one)")
    s.set_defaults(func=_run_cancel, command_ids=names)

    s = gsub.add_parser("params", parents=[common], help="list the payload's parameters")
    s.add_argument("--json", action="store_true", help="as JSON {name: value}")
    s.set_defaults(func=_run_params)

    s = gsub.add_parser("param", help="read or set one parameter")
    psub = s.add_subparsers(dest="param_action", metavar="get|set")
    psub.required = True
    pg = psub.add_parser("get", parents=[common], help="read one parameter")
    pg.add_argument("name", help="e.g. PERCH_TIMEOUT")
    pg.set_defaults(func=_run_param_get)
    ps = psub.add_parser("set", parents=[common], help="set one parameter")
    ps.add_argument("name", help="e.g. PERCH_TIMEOUT")
    ps.add_argument("value", type=float, help="in the parameter's unit (see `gcs params`)")
    ps.set_defaults(func=_run_param_set)


def _timeout(p: argparse.ArgumentParser, default_s: float | None) -> None:
    what = f"default {default_s:g} s" if default_s is not None else "default move time + 15 s"
    p.add_argument("--timeout", type=float, default=default_s, metavar="S",
                   help=f"give up waiting for the final result after S seconds ({what}); "
                   "the action keeps running on the payload")


def _err(text: str) -> None:
    print(f"continuum-payload gcs: {text}", file=sys.stderr)


@contextmanager
def _client(args: argparse.Namespace) -> Iterator[PayloadClient]:
    client = PayloadClient(args.connect, baud=args.baud, key_file=args.key_file,
                           source_system=args.source_system,
                           source_component=args.source_component,
                           target_system=args.target_system)
    try:
        client.connect(timeout_s=args.wait)
        yield client
    finally:
        client.close()


def _guarded(body: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """The errors every subcommand shares, as exit codes with a message."""
    def run(args: argparse.Namespace) -> int:
        try:
            return body(args)
        except ParamRejectedError as exc:
            _err(str(exc))
            return exit_code(CommandResult.DENIED)
        except PayloadClientError as exc:
            _err(str(exc))
            return EXIT_FAILURE
        except LinkUrlError as exc:
            _err(str(exc))
            return EXIT_USAGE
        except LinkError as exc:
            _err(str(exc))
            return EXIT_FAILURE
        except ValueError as exc:  # a bad parameter name or value, key file, mode
            _err(str(exc))
            return EXIT_USAGE
    return run


# --- commands ---------------------------------------------------------------------------------
class ProgressView:
    """A progress bar on a terminal (rich), plain lines otherwise."""

    def __init__(self, label: str, out: IO[str], plain: bool) -> None:
        self.label = label
        self.out = out
        self.tty = out.isatty() and not plain
        self._bar: Any = None
        self._task: Any = None

    def __call__(self, pct: int) -> None:
        if self.tty:
            if self._bar is None:
                from rich.progress import Progress

                self._bar = Progress(transient=True)
                self._bar.start()
                self._task = self._bar.add_task(self.label, total=100)
            self._bar.update(self._task, completed=pct)
        else:
            print(f"{self.label}: in progress {pct} %", file=self.out, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()


def _command(call: Callable[[PayloadClient, argparse.Namespace, Callable[[int], None]],
                            CommandReply]) -> Callable[[argparse.Namespace], int]:
    @_guarded
    def run(args: argparse.Namespace) -> int:
        with _client(args) as client:
            progress = ProgressView(args.gcs_command, sys.stdout, args.plain)
            try:
                reply = call(client, args, progress)
            except KeyboardInterrupt:
                progress.close()
                _err("interrupted: " + client.cancel().describe())
                return exit_code(CommandResult.CANCELLED)
            except ActionTimeoutError as exc:  # still running: this command still holds it
                progress.close()
                _err(str(exc))
                return exit_code(CommandResult.IN_PROGRESS)
            except CommandError as exc:
                progress.close()
                _err(str(exc))
                if exc.result is not None:
                    _let_go(client)
                return exit_code(exc.result)
            progress.close()
            _let_go(client)
        name = COMMAND_NAMES.get(reply.command, str(reply.command))
        print(f"{name}: {reply.result.name} after {reply.elapsed_s:.1f} s")
        return EXIT_OK
    return run


def _let_go(client: PayloadClient) -> None:
    """Release the arm's control lock that a motion command took: a command-line action holds
    the arm while it runs, not until LINK_TIMEOUT after this process is gone."""
    with contextlib.suppress(PayloadClientError):
        client.release_control(timeout_s=3.0)


@_guarded
def _run_cancel(args: argparse.Namespace) -> int:
    with _client(args) as client:
        command = args.command_ids[args.command] if args.command else None
        report = client.cancel(command)
        time.sleep(0.2)  # let the I/O thread send before the link closes
    print(report.describe() + " (the action ends with CANCELLED to the ground station that"
          " started it)")
    return EXIT_OK


@_guarded
def _run_params(args: argparse.Namespace) -> int:
    with _client(args) as client:
        values = client.params()
    if args.json:
        print(json.dumps(values, indent=1))
        return EXIT_OK
    specs = {s.name: s for s in PARAM_TABLE}
    for name, value in values.items():
        spec = specs.get(name)
        if spec is None:
            print(f"{name:<16} {value:>10g}")
            continue
        print(f"{name:<16} {value:>10g} {spec.unit:<4} [{spec.minimum:g} … {spec.maximum:g}]  "
              f"{spec.description}")
    return EXIT_OK


@_guarded
def _run_param_get(args: argparse.Namespace) -> int:
    spec = param_spec(args.name)
    with _client(args) as client:
        value = client.param_get(spec.name)
    print(f"{spec.name} = {value:g} {spec.unit}".rstrip())
    return EXIT_OK


@_guarded
def _run_param_set(args: argparse.Namespace) -> int:
    spec = param_spec(args.name)
    spec.check(args.value)  # before connecting: a bad value needs no link
    with _client(args) as client:
        value = client.param_set(spec.name, args.value)
    print(f"{spec.name} = {value:g} {spec.unit}".rstrip())
    return EXIT_OK


# --- status -----------------------------------------------------------------------------------
def _num(v: float, fmt: str = ".2f") -> str:
    return f"{v:{fmt}}" if math.isfinite(v) else "n/a"


def status_line(t: ArmTelemetry) -> str:
    fx, fy, fz = t.force_base_n
    return (f"{t.system_id}:{t.component_id} {t.health_name:<9} perch={t.perch_state_name:<8} "
            f"theta/delta {_num(t.theta_deg, '.1f')}/{_num(t.delta_deg, '.1f')} deg  "
            f"F [{_num(fx)}, {_num(fy)}, {_num(fz)}] N |F| {_num(t.fmag_n)} N "
            f"contact={int(t.contact)} heartbeat {_num(t.heartbeat_age_s, '.1f')} s ago")


def status_table(t: ArmTelemetry, texts: list[str], url: str) -> Any:
    from rich.table import Table

    table = Table(title=f"continuum arm {t.system_id}:{t.component_id}", show_header=False)
    table.add_column("what", style="bold")
    table.add_column("value")
    style = {"ACTIVE": "green", "STANDBY": "cyan", "CRITICAL": "yellow",
             "EMERGENCY": "red"}.get(t.health_name, "white")
    table.add_row("health", f"[{style}]{t.health_name}[/]")
    table.add_row("perch state", f"{t.perch_state_name} ({int(t.perch_state)})")
    table.add_row("θ / δ (measured)", f"{_num(t.theta_deg, '.1f')}° / "
                  f"{_num(t.delta_deg, '.1f')}°")
    fx, fy, fz = t.force_base_n
    table.add_row("tip force (base frame)", f"[{_num(fx, '+.2f')}, {_num(fy, '+.2f')}, "
                  f"{_num(fz, '+.2f')}] N")
    table.add_row("|F|", f"{_num(t.fmag_n)} N")
    table.add_row("contact", "[bold green]YES[/]" if t.contact else "no")
    link_ok = t.heartbeat_age_s < 3.0
    table.add_row("link", f"{url}: " + ("[green]up[/]" if link_ok else "[red]silent[/]")
                  + f", heartbeat {_num(t.heartbeat_age_s, '.1f')} s ago, "
                  f"{t.messages_in} messages in, {t.drops} lost")
    for text in texts[-3:]:
        table.add_row("message", text)
    return table


@_guarded
def _run_status(args: argparse.Namespace) -> int:
    with _client(args) as client:
        if args.once:
            snap = client.telemetry()
            if not snap.complete:
                try:
                    snap = client.wait_telemetry(args.wait, lambda s: s.complete)
                except TimeoutError:
                    _err(f"no complete telemetry within {args.wait:g} s (is TEL_* 0?); "
                         "printing what arrived")
                    snap = client.telemetry()
            if args.json:
                doc = snap.as_dict()
                doc["texts"] = [text for _t, _s, text in client.texts()]
                print(json.dumps(doc, indent=1))
            else:
                print(status_line(snap))
            return EXIT_OK
        return _live_status(client, args)


def _live_status(client: PayloadClient, args: argparse.Namespace) -> int:
    duration = args.duration if args.duration > 0 else math.inf
    tty = sys.stdout.isatty() and not args.plain
    next_line = 0.0
    try:
        if tty:
            from rich.live import Live

            with Live(refresh_per_second=4) as live:
                for snap in client.stream(duration, period_s=0.25):
                    texts = [t for _s, _v, t in client.texts()]
                    live.update(status_table(snap, texts, client.url))
        else:
            for snap in client.stream(duration):
                if time.monotonic() >= next_line:
                    next_line = time.monotonic() + 1.0
                    print(status_line(snap), flush=True)
    except KeyboardInterrupt:
        pass
    return EXIT_OK
