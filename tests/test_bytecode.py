"""The project's modules keep their bytecode in the user's cache where Python keeps none
beside them (``continuum_payload.bytecode``): real interpreters in subprocesses, with
``PYTHONDONTWRITEBYTECODE`` set and the cache in a temporary directory."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

PROBE = """
import sys
from continuum_payload import bytecode
sys.path.insert(0, sys.argv[1])
bytecode.install(("probe_pkg",))
import probe_pkg.mod as m
print(m.VALUE, type(m.__loader__).__name__, m.__loader__.get_code("probe_pkg.mod") is not None)
"""


def run_probe(tmp_path: Path) -> tuple[str, list[Path]]:
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", XDG_CACHE_HOME=str(tmp_path / "cache"),
               PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, "-c", PROBE, str(tmp_path / "src")], env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip(), sorted((tmp_path / "cache").rglob("*.pyc"))


def test_bytecode_is_kept_in_the_cache_and_an_edit_is_compiled_again(tmp_path: Path) -> None:
    pkg = tmp_path / "src" / "probe_pkg"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    mod = pkg / "mod.py"
    mod.write_text("VALUE = 1\n")
    out, pycs = run_probe(tmp_path)
    assert out == "1 _CachingLoader True"
    assert [p.name.split("-")[0] for p in pycs] == ["probe_pkg", "probe_pkg.mod"]
    assert not list(pkg.rglob("__pycache__"))  # nothing beside the sources
    first = pycs[1].read_bytes()
    out, pycs = run_probe(tmp_path)  # from the cache: the same file, not rewritten
    assert out == "1 _CachingLoader True" and pycs[1].read_bytes() == first
    mod.write_text("VALUE = 22\n")  # another size: the cached bytecode is stale
    out, pycs = run_probe(tmp_path)
    assert out == "22 _CachingLoader True" and pycs[1].read_bytes() != first


def test_other_packages_are_left_to_python(tmp_path: Path) -> None:
    code = ("import sys; from continuum_payload import bytecode; bytecode.install(); "
            "import json.decoder, arm.params; "
            "print(type(json.decoder.__loader__).__name__, type(arm.params.__loader__).__name__)")
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", XDG_CACHE_HOME=str(tmp_path),
               PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["SourceFileLoader", "_CachingLoader"]
