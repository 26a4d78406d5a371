"""No import cycles among the product's modules, and a service that loads no simulation (issue 13).

An edge is every import statement a module holds, at any place in it: module level, inside a
function (a lazy import) or under ``if TYPE_CHECKING``. A lazy import defers a cycle to run
time, and a typing-only one still ties the two modules' meanings together, so each counts as
much as a module-level import (the same rule as ``tests/test_floors.py``). ``from a import b``
is an edge to ``a.b`` when that is a module, else to ``a``; importing ``a.b`` runs ``a``'s
``__init__`` too, but that implicit edge to the parent package is not counted (a package's
``__init__`` that imports its own modules would otherwise be a cycle by construction).
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PRODUCT = ("arm", "estimation", "mavlink_bridge", "payload_app", "continuum_payload")
#: modules the service must not load: the simulation and the drivers' emulators
SIMULATION = ("payload_app.sim", "arm.servo_emulator", "estimation.imu.emulator",
              "estimation.imu.emulated")


def product_modules() -> dict[str, Path]:
    out: dict[str, Path] = {}
    for package in PRODUCT:
        for path in sorted((REPO / package).rglob("*.py")):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def import_edges(modules: dict[str, Path]) -> dict[str, set[str]]:
    edges: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*up, base] if base else up)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                           for a in node.names]
            for target in targets:
                while target and target not in modules:  # a name inside a module
                    target = target.rpartition(".")[0]
                if target and target != name:
                    edges[name].add(target)
    return edges


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for root in sorted(edges):
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            w = next(children, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(edges[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                component = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    component.append(w)
                    if w == v:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_the_cycle_finder_finds_a_cycle() -> None:
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(edges) == [["a", "b", "c"]]


def test_no_import_cycles_in_the_product() -> None:
    found = cycles(import_edges(product_modules()))
    assert found == [], f"import cycles (each a set of modules that import one another): {found}"


def test_the_service_loads_no_simulation() -> None:
    """``payload_app.runtime`` and all it imports know no simulated world: emulated drivers
    reach the service through the driver factories and the world registry
    (:mod:`payload_app.assembly`), loaded only when the config names them."""
    probe = ("import json, sys\nimport payload_app.runtime\n"
             "print(json.dumps(sorted(sys.modules)))")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = subprocess.run([sys.executable, "-c", probe], cwd=REPO, env=env, check=True,
                         capture_output=True, text=True).stdout
    loaded = json.loads(out.splitlines()[-1])
    assert "payload_app.runtime" in loaded
    sim = [m for m in loaded if any(m == s or m.startswith(s + ".") for s in SIMULATION)]
    assert sim == [], f"importing payload_app.runtime loads {sim}"
