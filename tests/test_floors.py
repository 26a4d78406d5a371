"""The packages' floors: a package imports only packages below it (at any place in a module,
lazy imports included), so the lower ones can be used, tested and reasoned about alone.
``continuum_payload`` is the lowest floor; ``payload_app`` the top, which nothing imports.
Above the product: ``testsupport`` (what the tests and the benchmarks share, not shipped), which
the product never imports; the benchmarks import it, never the tests themselves."""

from __future__ import annotations

import ast
import tomllib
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


#: the test code above the product; the benchmarks may import only ``testsupport`` of it
TEST_CODE = ("testsupport", "tests", "sitl_tests")


def top_level_imports(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            out.add(node.module.split(".")[0])
    return out


def imported_packages(path: Path) -> set[str]:
    return top_level_imports(path) & set(PRODUCT)


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_a_package_imports_nothing_above_its_floor(package: str) -> None:
    bad = {str(p.relative_to(REPO)): sorted(imported_packages(p) & FORBIDDEN[package])
           for p in sorted((REPO / package).rglob("*.py"))}
    assert not {k: v for k, v in bad.items() if v}, f"{package} imports from above its floor"


def imports_of(folder: str, packages: set[str]) -> dict[str, list[str]]:
    found = {str(p.relative_to(REPO)): sorted(top_level_imports(p) & packages)
             for p in sorted((REPO / folder).rglob("*.py"))}
    return {k: v for k, v in found.items() if v}


@pytest.mark.parametrize("package", PRODUCT)
def test_the_product_imports_no_test_code(package: str) -> None:
    assert not imports_of(package, set(TEST_CODE)), f"{package} imports test code"


def imported_modules(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            out.add(node.module)
    return out


def test_the_benchmarks_share_only_the_support_package_with_the_tests() -> None:
    """``benchmarks/reliability.py`` runs the reliability campaign, which lives with the SITL
    tests (``sitl_tests/reliability``): that one import is what it is for."""
    bad = {str(p.relative_to(REPO)): sorted(
        m for m in imported_modules(p)
        if m.split(".")[0] in ("tests", "sitl_tests")
        and not m.startswith("sitl_tests.reliability"))
        for p in sorted((REPO / "benchmarks").rglob("*.py"))}
    assert not {k: v for k, v in bad.items() if v}, (
        "a benchmark imports a test module: move what it needs to testsupport/")


def test_the_support_package_imports_no_test_module() -> None:
    assert not imports_of("testsupport", {"tests", "sitl_tests"}), (
        "testsupport imports a test module: benchmarks would depend on the tests")


def test_the_wheel_ships_the_product_and_no_test_code() -> None:
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    packages = pyproject["tool"]["hatch"]["build"]["targets"]["wheel"]["packages"]
    assert sorted(packages) == sorted(PRODUCT), packages
