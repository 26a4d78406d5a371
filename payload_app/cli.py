"""The `continuum-payload` command line.

Each subcommand lives in its own module exposing ``register(subparsers)``, which adds a
parser whose ``func`` default is called with the parsed arguments and returns the exit code
(one of the ``EXIT_*`` codes below).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from continuum_payload import bytecode

# Exit codes (README "Command line"; INTERFACES.md: 0 ok, 2 bad usage or config, 1 runtime
# failure; 3 and 70 are ours).
EXIT_OK = 0
EXIT_FAILURE = 1  # a part failed (the message says which)
EXIT_USAGE = 2  # bad usage, config or input file (the message says what to fix)
EXIT_NO_AUTOPILOT = 3  # `run --duration S` ended without ever hearing an autopilot
EXIT_THREAD_DIED = 70  # sysexits.h EX_SOFTWARE: a thread died and was not restarted (the rule
# of payload_app.thread_guard); the arm was stopped safely and systemd's Restart= brings it back
EXIT_INTERRUPTED = 130  # 128 + SIGINT: Ctrl-C before the command was running

# The subcommands and the module providing each, in the order `--help` lists them.
COMMANDS: dict[str, str] = {
    "model": "payload_app.cmd_model",
    "run": "payload_app.cmd_run",
    "demo": "payload_app.cmd_demo",
    "check-config": "payload_app.cmd_check_config",
    "check-plan": "payload_app.cmd_check_plan",
    "plan": "payload_app.cmd_plan",
    "calibrate-tendons": "payload_app.cmd_calibrate",
    "calibrate-mass": "payload_app.cmd_calibrate_mass",
    "estimate": "payload_app.cmd_estimate",
    "report": "payload_app.cmd_report",
    "validate": "payload_app.cmd_validate",
    "gcs": "payload_app.cmd_gcs",
}


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The command line's parser. Given the arguments ``argv`` that name a command first,
    only that command's module is imported and registered: every module imports what its
    command needs (the service's ``run`` imports none of the ground tools, the planner,
    the report), and the service's first heartbeat waited for all of them (issue 13).
    Without ``argv``, or when ``argv`` names no command (``--help``, a typo), every
    command is registered, so the help and the error list them all."""
    parser = argparse.ArgumentParser(
        prog="continuum-payload",
        description="A cable-driven continuum arm as a MAVLink payload.",
        epilog="Exit codes: 0 ok; 1 a part failed (the message says which); 2 bad usage, "
        "config or input file (the message says what to fix); 3 `run --duration` ended "
        "without any autopilot heard; 130 interrupted before the command was running.",
    )
    parser.add_argument("--version", action=_VersionAction)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    first = argv[0] if argv else None
    names = [first] if first in COMMANDS else list(COMMANDS)
    for name in names:
        importlib.import_module(COMMANDS[name]).register(sub)
    return parser


class _VersionAction(argparse.Action):
    """``--version``: the installed package's version, looked up only when asked for
    (``importlib.metadata`` is a tenth of a second of every start otherwise)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 default: str = argparse.SUPPRESS,
                 help: str = "show program's version number and exit") -> None:
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser: argparse.ArgumentParser, _namespace: argparse.Namespace,
                 _values: object, _option_string: str | None = None) -> None:
        sys.stdout.write(f"{parser.prog} {_version()}\n")  # where argparse's "version" prints
        parser.exit()


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("continuum-payload")
    except PackageNotFoundError:
        return "unknown (not installed)"


def main(argv: Sequence[str] | None = None) -> int:
    bytecode.install()  # before the command's modules are imported (issue 13)
    try:
        args_in = sys.argv[1:] if argv is None else list(argv)
        args = build_parser(args_in).parse_args(args_in)
        code = args.func(args)
        sys.stdout.flush()
    except KeyboardInterrupt:
        # Ctrl-C before a command was up to handle it (e.g. while importing on a busy
        # machine): a message, not a traceback; `run` and `demo` stop cleanly once running
        print("continuum-payload: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # the reader went away (`model ... | head`): stop quietly, the way the Python docs
        # advise (point stdout at devnull so the interpreter's final flush cannot fail again)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_FAILURE
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
