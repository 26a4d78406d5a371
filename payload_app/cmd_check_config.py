"""`continuum-payload check-config FILE`: validate a config and print the effective values."""

from __future__ import annotations

import argparse
import sys

from payload_app.config import ConfigError, effective_mapping, load_config, to_toml


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "check-config",
        help="validate a config file and print the effective values",
        description="Validate a TOML config (unknown keys, types, ranges, cross-checks) and "
        "print every effective value, defaults included. Exit 0 if valid, 2 if not.",
    )
    p.add_argument("file", metavar="FILE", help="the TOML config file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.file)
    except ConfigError as exc:
        print(f"continuum-payload: bad config: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(f"# effective configuration of {cfg.source}\n")
    sys.stdout.write(to_toml(effective_mapping(cfg)))
    return 0
