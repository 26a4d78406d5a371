"""The packages' floors: a package imports only packages below it (at any place in a module,
lazy imports included), so the lower ones can be used, tested and reasoned about alone.
``continuum_payload`` is the lowest floor; ``payload_app`` the top, which nothing imports."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PRODUCT = ("continuum_payload", "arm", "estimation", "mavlink_bridge", "payload_app")
#: what each package must not import
FORBIDDEN = {
    "continuum_payload": {"arm", "estimation", "mavlink_bridge", "payload_app"},
    "arm": {"payload_app"},
    "estimation": {"payload_app"},
    "mavlink_bridge": {"payload_app"},
}


def imported_packages(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            out.add(node.module.split(".")[0])
    return out & set(PRODUCT)


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_a_package_imports_nothing_above_its_floor(package: str) -> None:
    bad = {str(p.relative_to(REPO)): sorted(imported_packages(p) & FORBIDDEN[package])
           for p in sorted((REPO / package).rglob("*.py"))}
    assert not {k: v for k, v in bad.items() if v}, f"{package} imports from above its floor"
