"""The `continuum-payload` command line.

Each subcommand lives in its own module exposing ``register(subparsers)``, which adds a
parser whose ``func`` default is called with the parsed arguments and returns the exit code
(0 ok, 1 runtime failure, 2 bad usage or config).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# Modules providing subcommands, in the order `--help` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "payload_app.cmd_model",
    "payload_app.cmd_run",
    "payload_app.cmd_demo",
    "payload_app.cmd_check_config",
    "payload_app.cmd_check_plan",
    "payload_app.cmd_calibrate",
    "payload_app.cmd_estimate",
    "payload_app.cmd_validate",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="continuum-payload",
        description="A cable-driven continuum arm as a MAVLink payload.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    code = args.func(args)
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
