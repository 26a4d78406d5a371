"""Our MAVLink dialect (``xml/continuum.xml``, includes common.xml) as a pymavlink module.

The generated module is committed under ``mavlink_bridge/generated/continuum.py`` (excluded from
ruff). If it is missing (e.g. someone deleted it), :func:`load` regenerates it with mavgen into a
cache directory and imports it from there, so a fresh clone always works. Regenerate the
committed file after editing the XML with ``python -m mavlink_bridge.dialect``.

The module is 1.8 MB of source. Compiled at every start (no ``__pycache__`` beside it:
``PYTHONDONTWRITEBYTECODE``, or a read-only install such as the systemd unit's
``ProtectSystem=strict``), it cost 1.2 s and 64 MB of peak heap per process, more than the
rest of the app; from its bytecode, 0.1 s and 4 MB. So :func:`load` keeps that bytecode in
the user's cache directory when Python has none of its own beside the source.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import importlib.machinery
import importlib.util
import io
import os
import py_compile
import shutil
import sys
import tempfile
from pathlib import Path
from types import ModuleType

import pymavlink

from continuum_payload import bytecode
from continuum_payload.errors import PayloadInitError


class DialectError(PayloadInitError, RuntimeError):
    """The dialect's XML that mavgen cannot generate code from."""


XML_PATH = Path(__file__).with_name("xml") / "continuum.xml"
# MAVExplorer graphs of our telemetry (copy into ~/.mavproxy/; README "After the flight")
MAVEXPLORER_GRAPHS = Path(__file__).with_name("xml") / "mavexplorer-graphs.xml"
GENERATED_DIR = Path(__file__).with_name("generated")
MODULE_NAME = "continuum"

_loaded: ModuleType | None = None


def _pymavlink_definitions_dir() -> Path:
    return Path(pymavlink.__file__).parent / "dialects" / "v20"


def generate(output_py: Path) -> Path:
    """Run mavgen (MAVLink 2, Python 3) on our XML, writing ``output_py``; return its path.

    The included XML files (common.xml → standard.xml → minimal.xml) are taken from the
    installed pymavlink, so the dialect always matches the library that parses it.
    """
    from pymavlink.generator import mavgen

    output_py.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="continuum-dialect-") as tmp:
        tmp_dir = Path(tmp)
        for name in ("common.xml", "standard.xml", "minimal.xml"):
            shutil.copy(_pymavlink_definitions_dir() / name, tmp_dir / name)
        xml = tmp_dir / "continuum.xml"
        shutil.copy(XML_PATH, xml)
        opts = mavgen.Opts(
            str(tmp_dir / MODULE_NAME), wire_protocol="2.0", language="Python3", validate=True
        )
        if not mavgen.mavgen(opts, [str(xml)]):
            raise DialectError(f"mavgen failed on {XML_PATH}")
        generated = tmp_dir / f"{MODULE_NAME}.py"
        text = generated.read_text(encoding="utf-8")
        digest = xml_digest()
        partial = output_py.with_name(f".{output_py.name}.{os.getpid()}.tmp")
        partial.write_text(f"# generated from continuum.xml sha256={digest}\n{text}", "utf-8")
        os.replace(partial, output_py)  # atomic: a concurrent importer never sees half a file
    return output_py


def xml_digest() -> str:
    return hashlib.sha256(XML_PATH.read_bytes()).hexdigest()


def _cache_dir() -> Path:
    return bytecode.cache_dir() / f"dialect-{xml_digest()[:16]}"


def _import_file(path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location("mavlink_bridge_continuum_cached", path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot import generated dialect {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _import_committed() -> ModuleType:
    """The committed module, from bytecode: Python's own ``__pycache__`` if it is there and
    fresh, else a copy compiled into the cache directory (named by the source's digest, so an
    edited or regenerated module gets new bytecode); compiled in memory if neither works."""
    name = f"mavlink_bridge.generated.{MODULE_NAME}"
    spec = importlib.util.find_spec(name)
    if spec is None or spec.origin is None:
        raise ImportError(f"no module {name}")
    source = Path(spec.origin)
    if spec.cached is not None and bytecode.fresh_bytecode(source, Path(spec.cached)):
        return importlib.import_module(name)
    digest = hashlib.sha256(source.read_bytes()).hexdigest()[:16]
    # named by the source's path too: the bytecode carries it (tracebacks, profiles), and a
    # checkout beside this one must not show this one's path
    where = hashlib.sha256(str(source.resolve()).encode()).hexdigest()[:8]
    pyc = _cache_dir() / f"{MODULE_NAME}-{digest}-{where}.{sys.implementation.cache_tag}.pyc"
    if not pyc.exists():
        try:
            pyc.parent.mkdir(parents=True, exist_ok=True)
            # written atomically: a concurrent process never reads half a file
            py_compile.compile(str(source), cfile=str(pyc), doraise=True)
        except (OSError, py_compile.PyCompileError):
            return importlib.import_module(name)  # no writable cache: compile in memory
    loader = importlib.machinery.SourcelessFileLoader(name, str(pyc))
    cached_spec = importlib.util.spec_from_loader(name, loader, origin=str(source))
    if cached_spec is None:
        return importlib.import_module(name)
    module = importlib.util.module_from_spec(cached_spec)
    sys.modules[name] = module
    try:
        loader.exec_module(module)
    except Exception:
        del sys.modules[name]
        raise
    return module


def load() -> ModuleType:
    """The dialect module (a pymavlink MAVLink 2 module: ``MAVLink``, message classes, enums)."""
    global _loaded
    if _loaded is not None:
        return _loaded
    try:
        _loaded = _import_committed()
    except ImportError:
        cached = _cache_dir() / f"{MODULE_NAME}.py"
        if not cached.exists():
            chatter = io.StringIO()  # mavgen prints progress; show it only if it fails
            try:
                with contextlib.redirect_stdout(chatter):
                    generate(cached)
            except Exception:
                sys.stderr.write(chatter.getvalue())
                raise
        _loaded = _import_file(cached)
    return _loaded


def main() -> None:
    path = generate(GENERATED_DIR / f"{MODULE_NAME}.py")
    (GENERATED_DIR / "__init__.py").write_text(
        '"""mavgen output for xml/continuum.xml; regenerate: python -m mavlink_bridge.dialect"""\n',
        "utf-8",
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
