"""Bytecode for the project's own modules where Python keeps none beside the sources.

Python compiles a module's source at every import when it cannot keep the bytecode in the
``__pycache__`` beside it: ``PYTHONDONTWRITEBYTECODE`` is set, or the install is read-only
(the systemd unit's ``ProtectSystem=strict``) and nobody compiled it. For the service that
was about a third of the CPU time of its imports, which come before its first heartbeat
(issue 13). :func:`install` then keeps that bytecode under the user's cache directory, for
the project's packages only (the others' bytecode is theirs to keep). The generated MAVLink
dialect keeps its own the same way (:mod:`mavlink_bridge.dialect`).

A cached file is used only while its source has the mtime and size its header records (as
Python checks its own), so an edited module is compiled again.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import marshal
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from types import CodeType, ModuleType

#: the project's top-level packages (the wheel's, pyproject.toml)
PACKAGES = ("continuum_payload", "arm", "estimation", "mavlink_bridge", "payload_app")


def cache_dir() -> Path:
    """``$XDG_CACHE_HOME/continuum-payload`` (default ``~/.cache/continuum-payload``)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "continuum-payload"


def header_matches(header: bytes, source: Path) -> bool:
    """Whether a bytecode file's 16-byte header (PEP 552 timestamp form: this Python's magic
    number, flags 0, the source's mtime and size) matches ``source`` as it is now."""
    try:
        st = source.stat()
    except OSError:
        return False
    return (len(header) == 16 and header[:4] == importlib.util.MAGIC_NUMBER
            and int.from_bytes(header[4:8], "little") == 0
            and int.from_bytes(header[8:12], "little") == int(st.st_mtime) & 0xFFFFFFFF
            and int.from_bytes(header[12:16], "little") == st.st_size & 0xFFFFFFFF)


def fresh_bytecode(source: Path, pyc: Path) -> bool:
    """Whether the bytecode file ``pyc`` exists and matches ``source``."""
    try:
        with pyc.open("rb") as f:
            return header_matches(f.read(16), source)
    except OSError:
        return False


class _CachingLoader(importlib.machinery.SourceFileLoader):
    """A source loader that reads and writes the bytecode under :func:`cache_dir`."""

    def __init__(self, fullname: str, path: str, root: Path) -> None:
        super().__init__(fullname, path)
        # named by the source's path too: checkouts side by side keep apart
        where = hashlib.sha256(os.path.abspath(path).encode()).hexdigest()[:16]
        self._pyc = root / f"{fullname}-{where}.{sys.implementation.cache_tag}.pyc"

    def get_code(self, fullname: str) -> CodeType | None:
        source = Path(self.get_filename(fullname))
        with contextlib.suppress(OSError, ValueError, EOFError, TypeError):
            data = self._pyc.read_bytes()
            if header_matches(data[:16], source):
                return marshal.loads(data[16:])  # type: ignore[no-any-return]
        code = super().get_code(fullname)  # Python's own: its bytecode if fresh, else compiled
        if code is not None:
            self._store(source, code)
        return code

    def _store(self, source: Path, code: CodeType) -> None:
        try:
            st = source.stat()
            header = (importlib.util.MAGIC_NUMBER + (0).to_bytes(4, "little")
                      + (int(st.st_mtime) & 0xFFFFFFFF).to_bytes(4, "little")
                      + (st.st_size & 0xFFFFFFFF).to_bytes(4, "little"))
            self._pyc.parent.mkdir(parents=True, exist_ok=True)
            partial = self._pyc.with_name(f".{self._pyc.name}.{os.getpid()}.tmp")
            partial.write_bytes(header + marshal.dumps(code))
            os.replace(partial, self._pyc)  # atomic: a concurrent importer never reads half
        except OSError:
            pass  # no writable cache: compiled in memory, as Python would


class _Finder(importlib.abc.MetaPathFinder):
    """Finds the project's modules as Python does, loading them with :class:`_CachingLoader`
    where Python would not keep their bytecode."""

    def __init__(self, packages: Sequence[str], root: Path) -> None:
        self.packages = frozenset(packages)
        self.root = root

    def find_spec(self, fullname: str, path: Sequence[str] | None,
                  target: ModuleType | None = None) -> importlib.machinery.ModuleSpec | None:
        if fullname.partition(".")[0] not in self.packages:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path, target)
        if (spec is None or spec.origin is None
                or type(spec.loader) is not importlib.machinery.SourceFileLoader
                or not _bytecode_lost(Path(spec.origin))):
            return spec
        spec.loader = _CachingLoader(fullname, spec.origin, self.root)
        return spec


def _bytecode_lost(source: Path) -> bool:
    """Whether Python keeps no bytecode for ``source``: it writes none, or cannot write
    beside it and finds none fresh there."""
    if sys.dont_write_bytecode:
        return True
    if os.access(source.parent, os.W_OK):
        return False
    try:
        cached = Path(importlib.util.cache_from_source(str(source)))
    except NotImplementedError:
        return True
    return not fresh_bytecode(source, cached)


def install(packages: Sequence[str] = PACKAGES) -> bool:
    """Keep the bytecode of ``packages`` under :func:`cache_dir` where Python keeps none
    (see the module docstring); modules imported before this call are not affected. Once per
    process (True when this call installed it)."""
    if any(isinstance(f, _Finder) for f in sys.meta_path):
        return False
    sys.meta_path.insert(0, _Finder(packages, cache_dir() / "bytecode"))
    return True
