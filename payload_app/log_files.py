"""Log files: size-rotated, with a bound on the disk they use.

- :class:`RotatingLog` writes bytes to ``<dir>/<prefix>-<UTC time>-<n>.<suffix>``, starting a
  new file when the current one would exceed ``max_file_bytes`` (each new file starts with the
  ``header``, e.g. the CSV column line), and after each rotation deletes the oldest files of
  the log directory's managed kinds until their total is within ``max_total_bytes``.
- the MAVLink tlog goes to a :class:`RotatingLog` through :class:`mavlink_bridge.link.TlogWriter`
  (the one writer of that format).

:func:`files_to_delete` is the pure decision (which files go), kept apart from the I/O.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, ClassVar

LOG_PREFIX = "continuum"


@dataclass(frozen=True, slots=True)
class LogFileInfo:
    path: Path
    size_bytes: int
    mtime_s: float


def files_to_delete(
    files: Sequence[LogFileInfo], max_total_bytes: int, keep: frozenset[Path] = frozenset()
) -> list[Path]:
    """Oldest-first files to remove so the total is ≤ ``max_total_bytes``; ``keep`` (the files
    being written) are never chosen."""
    total = sum(f.size_bytes for f in files)
    out: list[Path] = []
    for f in sorted(files, key=lambda f: (f.mtime_s, f.path.name)):
        if total <= max_total_bytes:
            break
        if f.path in keep:
            continue
        out.append(f.path)
        total -= f.size_bytes
    return out


def managed_files(directory: Path) -> list[LogFileInfo]:
    out = []
    for p in directory.glob(f"{LOG_PREFIX}-*"):
        with contextlib.suppress(OSError):
            st = p.stat()
            if p.is_file():
                out.append(LogFileInfo(p, st.st_size, st.st_mtime))
    return out


class RotatingLog:
    """A size-rotated log file of one kind (``kind`` is e.g. ``"mavlink"``, ``"samples"``)."""

    _open_paths: ClassVar[set[Path]] = set()  # files being written, process-wide

    def __init__(
        self,
        directory: str | Path,
        kind: str,
        suffix: str,
        *,
        max_file_bytes: int,
        max_total_bytes: int,
        header: bytes = b"",
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.kind = kind
        self.suffix = suffix
        self.max_file_bytes = max(1, int(max_file_bytes))
        self.max_total_bytes = max(1, int(max_total_bytes))
        self.header = header
        self._clock = clock
        self._file: BinaryIO | None = None
        self._size = 0
        self._index = 0
        self.path: Path | None = None
        self.files_written: list[Path] = []
        self._open_new()

    def _open_new(self) -> None:
        self.close()
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(self._clock()))
        while True:
            self._index += 1
            p = self.directory / f"{LOG_PREFIX}-{self.kind}-{stamp}-{self._index:03d}.{self.suffix}"
            if not p.exists():
                break
        self._file = open(p, "wb")  # owned; closed in close()
        self.path = p
        RotatingLog._open_paths.add(p)
        self.files_written.append(p)
        self._size = 0
        if self.header:
            self._file.write(self.header)
            self._size = len(self.header)
        self.enforce_bound()

    def write(self, data: bytes) -> None:
        if self._file is None:
            raise ValueError(f"log {self.kind} is closed")
        if self._size + len(data) > self.max_file_bytes and self._size > len(self.header):
            self._open_new()
        assert self._file is not None
        self._file.write(data)
        self._size += len(data)

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()

    def enforce_bound(self) -> list[Path]:
        """Delete the oldest managed files so that the directory, with the current file grown
        to its full size, stays within the total bound; returns what was deleted."""
        target = max(0, self.max_total_bytes - self.max_file_bytes)
        doomed = files_to_delete(managed_files(self.directory), target,
                                 frozenset(RotatingLog._open_paths))
        for p in doomed:
            with contextlib.suppress(OSError):
                p.unlink()
        return doomed

    def close(self) -> None:
        if self._file is not None:
            self._file.flush()
            with contextlib.suppress(OSError):
                os.fsync(self._file.fileno())
            self._file.close()
            self._file = None
            if self.path is not None:
                RotatingLog._open_paths.discard(self.path)
