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

# Exit codes (README "Command line"; INTERFACES.md: 0 ok, 2 bad usage or config, 1 runtime
# failure; 3 and 70 are ours).
EXIT_OK = 0
EXIT_FAILURE = 1  # a part failed (the message says which)
EXIT_USAGE = 2  # bad usage, config or input file (the message says what to fix)
EXIT_NO_AUTOPILOT = 3  # `run --duration S` ended without ever hearing an autopilot
EXIT_THREAD_DIED = 70  # sysexits.h EX_SOFTWARE: a thread died and was not restarted (the rule
# of payload_app.thread_guard); the arm was stopped safely and systemd's Restart= brings it back
EXIT_INTERRUPTED = 130  # 128 + SIGINT: Ctrl-C before the command was running

# Modules providing subcommands, in the order `--help` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "payload_app.cmd_model",
    "payload_app.cmd_run",
    "payload_app.cmd_demo",
    "payload_app.cmd_check_config",
    "payload_app.cmd_check_plan",
    "payload_app.cmd_plan",
    "payload_app.cmd_calibrate",
    "payload_app.cmd_calibrate_mass",
    "payload_app.cmd_estimate",
    "payload_app.cmd_validate",
    "payload_app.cmd_gcs",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="continuum-payload",
        description="A cable-driven continuum arm as a MAVLink payload.",
        epilog="Exit codes: 0 ok; 1 a part failed (the message says which); 2 bad usage, "
        "config or input file (the message says what to fix); 3 `run --duration` ended "
        "without any autopilot heard; 130 interrupted before the command was running.",
    )
    parser.add_argument("--version", action="version",
                        version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("continuum-payload")
    except PackageNotFoundError:
        return "unknown (not installed)"


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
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
