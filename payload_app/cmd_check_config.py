"""`continuum-payload check-config FILE`: validate a config and print the effective values."""

from __future__ import annotations

import argparse
import sys

from payload_app.config import ConfigError, config_warnings, effective_mapping, load_config, to_toml


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "check-config",
        help="validate a config file and print the effective values",
        description="Validate a TOML config (unknown keys, types, ranges, cross-checks) and "
        "print every effective value, defaults included. Exit 0 if valid, 2 if not. What is "
        "valid but cannot work right now (a serial device for mavlink.connection that does "
        "not exist yet: USB devices may appear later) is printed as a warning on stderr.",
    )
    p.add_argument("file", metavar="FILE", help="the TOML config file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.file)
    except ConfigError as exc:
        print(f"continuum-payload: bad config: {exc}", file=sys.stderr)
        return 2
    for warning in config_warnings(cfg):
        print(f"continuum-payload: warning: {warning}", file=sys.stderr)
    sys.stdout.write(f"# effective configuration of {cfg.source}\n")
    sys.stdout.write(to_toml(effective_mapping(cfg)))
    return 0
