"""Which files a report reads, and text logs with a cut tail.

:func:`resolve_inputs` turns the user's ``LOG_DIR_OR_FILES`` into (file, kind) pairs: a folder
gives the newest run's files (by the product's log names, :mod:`payload_app.log_files`), a
file is classified by its name and first bytes. :func:`read_text_log` reads a CSV log up to
its last good line (a cut line, a tail of NUL bytes, bytes that are not UTF-8, a row the reader
refuses) and says where it stopped.
"""

from __future__ import annotations

import io
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from estimation.force_errors import LogFormatError
from estimation.replay import is_tlog
from payload_app.flight_log_model import FlightLogError
from payload_app.log_files import LOG_PREFIX

_NAME_RE = re.compile(rf"^{LOG_PREFIX}-(?P<kind>[a-z]+)-(?P<stamp>\d{{8}}T\d{{6}}Z)-(?P<n>\d+)\.")


def _name_key(p: Path) -> tuple[str, int, str]:
    m = _NAME_RE.match(p.name)
    return (m["stamp"], int(m["n"]), p.name) if m else ("", 0, p.name)


def _kind_of_name(p: Path) -> str | None:
    m = _NAME_RE.match(p.name)
    return m["kind"] if m else None


def run_record_of(log: Path) -> Path | None:
    """The run record of the run that wrote ``log`` (a sample log or tlog of the product's
    naming): the newest ``continuum-run-*.json`` in its folder opened no later than it."""
    if _kind_of_name(log) not in ("samples", "mavlink"):
        return None
    stamp = _name_key(log)[0]
    try:
        records = [p for p in log.parent.iterdir()
                   if _kind_of_name(p) == "run" and _name_key(p)[0] <= stamp]
    except OSError:
        return None
    return max(records, key=_name_key, default=None)


def files_of_newest_run(directory: Path) -> tuple[list[Path], str]:
    """The files of the newest run in a log directory (its run record, then every tlog and
    sample log opened since, rotated parts included), and a note on how they were chosen."""
    logs = sorted((p for p in directory.iterdir()
                   if p.is_file() and _kind_of_name(p) in ("run", "mavlink", "samples")),
                  key=_name_key)
    records = [p for p in logs if _kind_of_name(p) == "run"]
    if records:
        start = _name_key(records[-1])[0]
        chosen = [p for p in logs if _name_key(p)[0] >= start
                  and (_kind_of_name(p) != "run" or p == records[-1])]
        return chosen, ""
    newest = [max((p for p in logs if _kind_of_name(p) == k), key=_name_key, default=None)
              for k in ("mavlink", "samples")]
    chosen = [p for p in newest if p is not None]
    note = ("no run record in the folder (logs written before run records): read its newest "
            "tlog and sample log only; name the files to read others") if chosen else ""
    return chosen, note


def classify(path: Path) -> str:
    """"run record", "tlog", "estimates" or "sample log" (by name and first bytes)."""
    if path.suffix.lower() == ".json":
        return "run record"
    if is_tlog(path):
        return "tlog"
    with open(path, "rb") as f:
        head = f.readline(4096).decode("utf-8", errors="replace")
    cols = {c.strip() for c in head.split(",")}
    if {"force_x_n", "sigma_x_n", "reason"} <= cols:
        return "estimates"
    return "sample log"


def resolve_inputs(paths: Sequence[str | Path]) -> tuple[list[tuple[Path, str, bool]], list[str]]:
    """[(file, kind, named)] to read (``named``: given by the user, not found in a folder),
    and notes. Raises :class:`FlightLogError` for a path that is not there or not readable."""
    out: list[tuple[Path, str, bool]] = []
    notes: list[str] = []
    for raw in paths:
        p = Path(raw)
        if not p.exists():
            raise FlightLogError(f"{p}: no such file or folder")
        if p.is_dir():
            try:
                files, note = files_of_newest_run(p)
            except OSError as exc:
                raise FlightLogError(f"{p}: cannot list the folder: {exc.strerror}") from None
            if not files:
                raise FlightLogError(
                    f"{p}: no continuum-payload logs in this folder ({LOG_PREFIX}-run-*.json, "
                    f"{LOG_PREFIX}-mavlink-*.tlog, {LOG_PREFIX}-samples-*.csv)")
            if note:
                notes.append(f"{p}: {note}")
            for f in files:
                try:
                    out.append((f, classify(f), False))
                except OSError:
                    continue  # deleted meanwhile (the size bound): it is not part of the report
        else:
            try:
                out.append((p, classify(p), True))
            except OSError as exc:
                raise FlightLogError(f"{p}: cannot be read: {exc.strerror}") from None
    return out, notes


# ------------------------------------------------------------------------------------------
# Text logs with a cut tail
# ------------------------------------------------------------------------------------------
def _good_text(raw: bytes) -> tuple[str, str]:
    """The text of a CSV log up to its last whole line, and where it stopped ("" = the end)."""
    note = ""
    nul = raw.find(b"\x00")
    if nul >= 0:
        cut = raw.rfind(b"\n", 0, nul) + 1
        note = (f"stopped at line {_line_at(raw, cut)} (byte {cut} of {len(raw)}): NUL bytes "
                "from there on (a power loss while writing?)")
        raw = raw[:cut]
    if raw and not raw.endswith(b"\n"):
        cut = raw.rfind(b"\n") + 1
        note = (f"stopped at line {_line_at(raw, cut)}: the last line is cut (the log was not "
                "closed: a crash or a power loss?)")
        raw = raw[:cut]
    try:
        return raw.decode("utf-8"), note
    except UnicodeDecodeError as exc:
        cut = raw.rfind(b"\n", 0, exc.start) + 1
        return (raw[:cut].decode("utf-8"),
                f"stopped at line {_line_at(raw, cut)}: byte {exc.start} is not UTF-8 text")


def _line_at(raw: bytes, offset: int) -> int:
    return raw.count(b"\n", 0, offset) + 1


def read_text_log(raw: bytes, reader: Callable[[io.StringIO], Any]) -> tuple[Any, str]:
    """Run ``reader`` on the good part of a text log: a row it refuses (a :class:`
    LogFormatError` with a line) ends the log before that row. Raises the reader's error when
    not even the first row is good."""
    text, note = _good_text(raw)
    for _ in range(4):
        try:
            return reader(io.StringIO(text)), note
        except LogFormatError as exc:
            if exc.line is None or exc.line <= 2:
                raise
            lines = text.splitlines(keepends=True)
            text = "".join(lines[:exc.line - 1])
            why = str(exc)
            note = f"stopped at {why}" if why.startswith("line ") else (
                f"stopped at line {exc.line}: {why}")
    return reader(io.StringIO(text)), note
