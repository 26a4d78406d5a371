"""The README documents every config key, CLI command and MAVLink parameter users can set."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

from payload_app.cli import build_parser
from payload_app.config import PARAM_TABLE, SECTIONS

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


def _toml_snippets(text: str) -> list[str]:
    """Every fenced ```toml block of the README."""
    return re.findall(r"```toml\n(.*?)```", text, flags=re.S)


def test_every_toml_snippet_in_the_readme_is_accepted_by_the_config_parser() -> None:
    import tomllib

    from payload_app.config import ConfigError, parse_config

    snippets = _toml_snippets(README)
    assert snippets, "the README shows no TOML snippet any more: drop or adapt this test"
    for snippet in snippets:
        data = tomllib.loads(snippet)
        try:
            parse_config(data)
        except ConfigError as exc:
            # a snippet may leave out keys its cross-checks need (e.g. a port); an unknown key
            # or a wrong type is what this test is about
            assert "unknown" not in str(exc) and "must be" not in str(exc), (snippet, exc)


def test_keys_the_readme_calls_section_keys_are_config_keys() -> None:
    """Prose like "`[estimator]` keys: `kind` (...), ..." names only keys the parser takes."""
    for section, cls in SECTIONS.items():
        names = {f.name for f in dataclasses.fields(cls)}
        for m in re.finditer(rf"`\[{section}\]` keys\b(.*?)\n\n", README, flags=re.S):
            listed = set(re.findall(r"`([a-z_][a-z0-9_]*)` \(", m.group(1)))
            assert listed <= names, f"[{section}] keys the parser refuses: {listed - names}"


def test_ci_runs_exactly_the_readme_test_command() -> None:
    block = README[README.index("**Run the tests**"):]
    readme_cmd = next(line.strip() for line in block.splitlines()
                      if line.startswith("    ") and "pytest" in line)
    ci = (Path(__file__).resolve().parents[2] / ".ci" / "run").read_text(encoding="utf-8")
    ci_cmd = next(line.strip() for line in ci.splitlines()
                  if "pytest" in line and not line.lstrip().startswith("#"))
    assert ci_cmd.replace("python -m ", "") == readme_cmd
