"""Log files: size-rotated, with a bound on the disk they use.

- :class:`RotatingLog` writes bytes to ``<dir>/<prefix>-<UTC time>-<n>.<suffix>``, starting a
  new file when the current one would exceed ``max_file_bytes`` (each new file starts with the
  ``header``, e.g. the CSV column line), and after each rotation deletes the oldest files of
  the log directory's managed kinds until their total is within ``max_total_bytes``.
- the MAVLink tlog goes to a :class:`RotatingLog` through :class:`mavlink_bridge.link.TlogWriter`
  (the one writer of that format).
- :class:`RunRecord` is the run's own small JSON file (``<prefix>-run-...json``): written when
  the logs open (start time, clocks, effective config) and again on a clean stop (the run
  summary). It marks where a run's files start; a run without its summary did not stop cleanly.

:func:`files_to_delete` is the pure decision (which files go), kept apart from the I/O.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, ClassVar

from continuum_payload.errors import PayloadOperationError


class LogClosedError(PayloadOperationError, ValueError):
    """A write to a log file that was closed (the service is stopping)."""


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


def new_log_path(directory: Path, kind: str, suffix: str, t_unix_s: float,
                 index: int = 0) -> tuple[Path, int]:
    """The next free ``<prefix>-<kind>-<UTC stamp>-<NNN>.<suffix>`` after ``index``, and its
    index (the stamp is the time the file opens: rotated files of one run differ in it)."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(t_unix_s))
    while True:
        index += 1
        p = directory / f"{LOG_PREFIX}-{kind}-{stamp}-{index:03d}.{suffix}"
        if not p.exists():
            return p, index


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
        p, self._index = new_log_path(self.directory, self.kind, self.suffix, self._clock(),
                                      self._index)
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
            raise LogClosedError(f"log {self.kind} is closed")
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


class RunRecord:
    """The run's JSON record in the log directory, replaced whole (write to a temporary file,
    then rename) on every :meth:`write`, so a reader never sees half of one. Until
    :meth:`close` the disk bound never deletes it, as it never deletes a file being written:
    it is the run's oldest file, and a long run's rotation took it first (a run that then
    ended without a clean stop had no record of its config)."""

    def __init__(self, directory: str | Path, clock: Callable[[], float] = time.time) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.path, _ = new_log_path(self.directory, "run", "json", clock())
        RotatingLog._open_paths.add(self.path)

    def close(self) -> None:
        """The run is over: from now on its record is an old file like any other."""
        RotatingLog._open_paths.discard(self.path)

    def write(self, record: dict[str, Any]) -> None:
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(record, f, indent=1, default=str)
            f.write("\n")
            f.flush()
            with contextlib.suppress(OSError):
                os.fsync(f.fileno())
        os.replace(tmp, self.path)
