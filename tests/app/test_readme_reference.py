"""The README documents every config key, CLI command and MAVLink parameter users can set."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

from mavlink_bridge.params import PARAM_TABLE
from payload_app.cli import build_parser
from payload_app.config import SECTIONS

README = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")


def test_every_config_key_is_in_the_readme_reference() -> None:
    missing = []
    for section, cls in SECTIONS.items():
        start = README.find(f"**`[{section}]`**")
        assert start >= 0, f"README has no reference table for [{section}]"
        table = README[start:README.find("\n\n", README.find("| key |", start))]
        missing += [f"{section}.{f.name}" for f in dataclasses.fields(cls)
                    if f"| `{f.name}` |" not in table]
    assert not missing, f"README config reference lacks {missing}"


def test_every_subcommand_is_in_the_readme() -> None:
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name in sub.choices:  # type: ignore[union-attr]
        assert re.search(rf"`continuum-payload {re.escape(name)}\b", README), name


def test_every_mavlink_parameter_is_in_the_readme() -> None:
    for spec in PARAM_TABLE:
        assert f"`{spec.name}`" in README, spec.name
