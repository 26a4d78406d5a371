"""A flight's logs read back for ``continuum-payload report``, on one clock.

Inputs (``LOG_DIR_OR_FILES``): the run record (``continuum-run-*.json``), the sample log
(``continuum-samples-*.csv``), the telemetry log (``continuum-mavlink-*.tlog``) and estimates
CSVs written by ``continuum-payload estimate``. Each format has one reader, in
:mod:`estimation.replay` (sample log, tlog, estimates) or here (the run record is plain JSON);
this module only picks the files, tolerates a cut tail and puts everything on one clock.

The clock is the payload's ``CLOCK_MONOTONIC`` (the sample log's ``t_s``, ARM_FORCE's
``time_usec``). Tlog records carry Unix time; the offset between the two is the smallest
(record time − ``time_usec``) over the ARM_FORCE messages we sent (the send follows the sample
by a few ms), else the run record's pair of start times.

A log cut by a crash or a power loss (a cut last line or record, a tail of NUL bytes, garbage)
is read up to its last good record; :attr:`FileNote.stopped` says where it stopped and why.
"""

from __future__ import annotations

import io
import json
import math
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from continuum_payload.errors import PayloadInitError
from estimation.force_errors import LogFormatError
from estimation.replay import (
    EstimateTable,
    LogArrays,
    TlogReader,
    is_tlog,
    read_estimates_csv,
    read_log_arrays,
)
from mavlink_bridge import dialect
from mavlink_bridge.link import seq_gap
from payload_app.log_files import LOG_PREFIX

# the app's own columns of the sample log (payload_app.telemetry.APP_COLUMNS) that the report uses
SAMPLE_EXTRA_COLUMNS = ("fx_n", "fy_n", "fz_n", "fmag_n", "sigma_x_n", "sigma_y_n", "sigma_z_n",
                        "valid", "contact", "perch_state", "theta_meas_rad", "delta_meas_rad")
DEFAULT_COMPONENT_ID = 191
MAV_COMP_ID_AUTOPILOT1: int = dialect.load().MAV_COMP_ID_AUTOPILOT1
MAV_STATE_EMERGENCY: int = dialect.load().MAV_STATE_EMERGENCY
_NAME_RE = re.compile(rf"^{LOG_PREFIX}-(?P<kind>[a-z]+)-(?P<stamp>\d{{8}}T\d{{6}}Z)-(?P<n>\d+)\.")


class FlightLogError(PayloadInitError, ValueError):
    """The inputs hold nothing a report can be made of; the message names the file."""


@dataclass(frozen=True, slots=True)
class Track:
    """A time series on the report clock: ``t_s`` (N,), ``v`` (N,) or (N, k)."""

    t_s: NDArray[np.float64]
    v: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True, slots=True)
class TextMark:
    t_s: float
    source: tuple[int, int]  # (system id, component id)
    severity: int
    text: str


@dataclass(frozen=True, slots=True)
class CommandMark:
    t_s: float
    source: tuple[int, int]
    command: int
    params: tuple[float, ...]


@dataclass(slots=True)
class FileNote:
    path: Path
    kind: str  # "run record" | "sample log" | "tlog" | "estimates"
    records: int = 0
    stopped: str = ""  # "" = read to its end; else where and why it stopped
    skipped: str = ""  # the file gave nothing usable (why)
    t_end_s: float | None = None  # its last record, on the report clock


@dataclass(slots=True)
class SourceStats:
    """MAVLink traffic of one (system, component) in the tlog."""

    messages: int = 0
    bytes: int = 0
    lost: int = 0  # sequence gaps
    heartbeats: int = 0
    first_t_s: float = math.nan
    last_t_s: float = math.nan
    max_heartbeat_gap_s: float = 0.0
    _last_seq: int | None = None
    _last_hb_s: float | None = None


@dataclass(slots=True)
class FlightLog:
    files: list[FileNote] = field(default_factory=list)
    run: dict[str, Any] | None = None
    component: tuple[int, int] | None = None  # ours, as seen in the tlog
    unix_minus_mono_s: float | None = None  # report clock → Unix time
    clock_note: str = ""
    force: Track | None = None  # (N, 3) N, base frame, the on-line estimate
    fmag: Track | None = None
    sigma: Track | None = None  # (N, 3) N, 1σ of the on-line estimate
    replayed: EstimateTable | None = None  # an `estimate` CSV, on the report clock
    contact: Track | None = None
    perch_state: Track | None = None
    theta_ref_deg: Track | None = None
    delta_ref_deg: Track | None = None
    theta_deg: Track | None = None
    delta_deg: Track | None = None
    true_force: Track | None = None  # SIM_FTRU (the demo's plant)
    attitude_deg: Track | None = None  # (N, 3) roll, pitch, yaw
    attitude_source: str = ""
    health: Track | None = None  # our HEARTBEAT system_status
    mission_current: Track | None = None
    mission_items: dict[int, int] = field(default_factory=dict)  # seq → MAV_CMD
    texts: list[TextMark] = field(default_factory=list)
    commands: list[CommandMark] = field(default_factory=list)
    acks: list[tuple[float, int, int]] = field(default_factory=list)  # t, command, result
    params: dict[str, float] = field(default_factory=dict)
    sources: dict[tuple[int, int], SourceStats] = field(default_factory=dict)
    bad_data: int = 0

    def run_value(self, *keys: str) -> Any:
        """A value of the run record (``run_value("config", "mavlink", "component_id")``), or
        None where the record lacks it or has something else than an object on the way."""
        value: Any = self.run
        for key in keys:
            if not isinstance(value, dict):
                return None
            value = value.get(key)
        return value

    def span_s(self) -> tuple[float, float]:
        """(first, last) time of anything on the report clock."""
        ts: list[float] = []
        for tr in (self.force, self.fmag, self.theta_deg, self.attitude_deg, self.health,
                   self.perch_state, self.mission_current):
            if tr is not None and len(tr):
                ts += [float(tr.t_s[0]), float(tr.t_s[-1])]
        ts += [m.t_s for m in self.texts]
        if self.replayed is not None and len(self.replayed.t_s):
            ts += [float(self.replayed.t_s[0]), float(self.replayed.t_s[-1])]
        if not ts:
            return (0.0, 0.0)
        return (min(ts), max(ts))


# ------------------------------------------------------------------------------------------
# Which files
# ------------------------------------------------------------------------------------------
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


# ------------------------------------------------------------------------------------------
# The tlog
# ------------------------------------------------------------------------------------------
@dataclass(slots=True)
class _TlogScan:
    """What the report takes from tlog messages (times: Unix s, as recorded)."""

    comp_id: int
    force: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    named: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    quat: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    euler: list[tuple[float, float, float, float]] = field(default_factory=list)
    health: list[tuple[float, float]] = field(default_factory=list)
    mission_current: list[tuple[float, float]] = field(default_factory=list)
    mission_items: dict[int, int] = field(default_factory=dict)
    texts: list[tuple[float, tuple[int, int], int, str]] = field(default_factory=list)
    chunks: dict[tuple[int, int, int], list[Any]] = field(default_factory=dict)
    commands: list[tuple[float, tuple[int, int], int, tuple[float, ...]]] = field(
        default_factory=list)
    acks: list[tuple[float, int, int]] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)
    sources: dict[tuple[int, int], SourceStats] = field(default_factory=dict)
    ours: tuple[int, int] | None = None
    last_t: float | None = None

    def add(self, msg: Any) -> None:
        t = float(getattr(msg, "_timestamp", 0.0))
        self.last_t = t
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        self._count(src, t, msg)
        kind = msg.get_type()
        mine = src[1] == self.comp_id
        if mine:
            self.ours = src
        if kind == "NAMED_VALUE_FLOAT" and mine:
            self.named.setdefault(str(msg.name).rstrip("\x00"), []).append((t, msg.value))
        elif kind == "DEBUG_VECT" and mine and str(msg.name).rstrip("\x00") == "ARM_FORCE":
            self.force.append((t, msg.time_usec * 1e-6, msg.x, msg.y, msg.z))
        elif kind == "HEARTBEAT" and mine:
            self.health.append((t, msg.system_status))
        elif kind == "STATUSTEXT":
            self._text(t, src, msg)
        elif mine:
            if kind == "COMMAND_ACK":
                self.acks.append((t, msg.command, msg.result))
            elif kind == "PARAM_VALUE":
                self.params[str(msg.param_id).rstrip("\x00")] = float(msg.param_value)
        elif src[1] == MAV_COMP_ID_AUTOPILOT1:
            if kind == "ATTITUDE_QUATERNION":
                self.quat.append((t, msg.q1, msg.q2, msg.q3, msg.q4))
            elif kind == "ATTITUDE":
                self.euler.append((t, msg.roll, msg.pitch, msg.yaw))
            elif kind == "MISSION_CURRENT":
                self.mission_current.append((t, msg.seq))
            elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
                self.mission_items[int(msg.seq)] = int(msg.command)
        if kind == "COMMAND_LONG" and not mine and msg.target_component == self.comp_id:
            self.commands.append((t, src, int(msg.command),
                                  (msg.param1, msg.param2, msg.param3, msg.param4)))

    def _count(self, src: tuple[int, int], t: float, msg: Any) -> None:
        if msg.get_type().startswith("UNKNOWN_"):
            return  # not in the common dialect (our ARM_STATUS): pymavlink gives no header
        s = self.sources.get(src)
        if s is None:
            s = self.sources[src] = SourceStats(first_t_s=t)
        s.messages += 1
        s.bytes += len(msg.get_msgbuf())
        s.last_t_s = t
        seq = msg.get_seq()
        if s._last_seq is not None:
            s.lost += seq_gap(s._last_seq, seq)
        s._last_seq = seq
        if msg.get_type() == "HEARTBEAT":
            s.heartbeats += 1
            if s._last_hb_s is not None:
                s.max_heartbeat_gap_s = max(s.max_heartbeat_gap_s, t - s._last_hb_s)
            s._last_hb_s = t

    def _text(self, t: float, src: tuple[int, int], msg: Any) -> None:
        text = str(msg.text).rstrip("\x00")
        chunk_id = int(getattr(msg, "id", 0) or 0)
        if chunk_id == 0:
            self.texts.append((t, src, int(msg.severity), text))
            return
        key = (*src, chunk_id)
        parts = self.chunks.setdefault(key, [t, int(msg.severity), ""])
        parts[2] += text
        if len(text) < 50:  # the last chunk is the short one
            self.texts.append((parts[0], src, parts[1], parts[2]))
            del self.chunks[key]

    def finish(self) -> None:
        for (sysid, compid, _), (t, sev, text) in self.chunks.items():
            self.texts.append((t, (sysid, compid), sev, text))
        self.chunks.clear()
        self.texts.sort(key=lambda x: x[0])


def _scan_tlog(path: Path, scan: _TlogScan, on_bytes: Callable[[int], None]) -> FileNote:
    note = FileNote(path, "tlog")
    reader = TlogReader(path, on_progress=on_bytes)
    known_before = sum(s.messages for s in scan.sources.values())
    scan.last_t = None
    try:
        for msg in reader:
            scan.add(msg)
    except LogFormatError as exc:
        note.stopped = f"stopped at byte {exc.offset or 0} of {reader.size}: {exc}"
    note.t_end_s = scan.last_t  # Unix time here: _on_one_clock moves it to the report clock
    note.records = reader.messages
    if not note.stopped and reader.bytes_read < reader.size and reader.messages:
        note.stopped = (f"stopped at byte {reader.bytes_read} of {reader.size}: the last "
                        f"{reader.size - reader.bytes_read} bytes are not a whole MAVLink "
                        "record (cut by a crash or a power loss?)")
    if reader.bad_data:
        note.stopped = (note.stopped + "; " if note.stopped else "") + (
            f"{reader.bad_data} unreadable stretch{'es' if reader.bad_data > 1 else ''} "
            "skipped")
    if sum(s.messages for s in scan.sources.values()) == known_before:
        note.skipped = "no MAVLink messages in it (is it a MAVLink telemetry log?)"
    on_bytes(reader.size)
    return note


# ------------------------------------------------------------------------------------------
# Everything together
# ------------------------------------------------------------------------------------------
def load_flight(paths: Sequence[str | Path],
                progress: Callable[[int, int], None] | None = None) -> FlightLog:
    """Read the logs of one flight. ``progress(bytes_done, bytes_total)`` as files are read.
    Raises :class:`FlightLogError` (message names the file) when nothing can be reported."""
    inputs, notes = resolve_inputs(paths)
    total = sum(_size(p) for p, _k, _n in inputs)
    done = 0

    def tick(n: int) -> None:
        if progress is not None:
            progress(min(done + n, total), total)

    flight = FlightLog()
    samples: list[LogArrays] = []
    estimates: list[EstimateTable] = []
    for p, kind, named in inputs:
        if kind == "run record":
            flight.files.append(_read_run_record(p, flight, named))
    comp = flight.run_value("config", "mavlink", "component_id")
    if not isinstance(comp, int) or not 1 <= comp <= 255:
        comp = DEFAULT_COMPONENT_ID
    scan = _TlogScan(comp)
    for p, kind, named in inputs:
        if kind == "run record":
            done += _size(p)
            continue
        if kind == "tlog":
            try:
                note = _scan_tlog(p, scan, tick)
            except LogFormatError as exc:
                note = FileNote(p, kind, skipped=str(exc))
        else:
            note = _read_text_file(p, kind, samples, estimates)
        if note.skipped and named:
            raise FlightLogError(f"{p}: {note.skipped}")
        flight.files.append(note)
        done += _size(p)
        tick(0)
    scan.finish()
    if not samples and not scan.sources and not estimates:
        why = "; ".join(f"{n.path}: {n.skipped}" for n in flight.files if n.skipped)
        raise FlightLogError(why or ", ".join(str(p) for p in paths) + ": nothing to report "
                             "in it (no sample log, tlog or estimates)")
    flight.files.sort(key=lambda n: str(n.path))
    _on_one_clock(flight, samples, scan, estimates)
    flight.clock_note = "; ".join([*notes, flight.clock_note] if flight.clock_note else notes)
    return flight


def _size(p: Path) -> int:
    try:
        return p.stat().st_size
    except OSError:
        return 0


def _read_run_record(p: Path, flight: FlightLog, named: bool) -> FileNote:
    note = FileNote(p, "run record")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
        if not isinstance(data, dict):
            raise ValueError("not a JSON object")
    except (OSError, ValueError) as exc:
        note.skipped = f"not a run record ({exc})"
        if named:
            raise FlightLogError(f"{p}: {note.skipped}") from None
        return note
    note.records = 1
    if "summary" not in data:
        note.stopped = ("no run summary in it: the run did not stop cleanly (a crash or a power "
                        "loss?)")
    flight.run = data
    return note


def _read_text_file(p: Path, kind: str, samples: list[LogArrays],
                    estimates: list[EstimateTable]) -> FileNote:
    note = FileNote(p, kind)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        note.skipped = f"cannot be read: {exc.strerror}"
        return note
    try:
        if kind == "estimates":
            table, note.stopped = read_text_log(raw, read_estimates_csv)
            estimates.append(table)
            note.records = len(table.t_s)
            note.t_end_s = float(table.t_s[-1])
        else:
            arrays, note.stopped = read_text_log(
                raw, lambda f: read_log_arrays(f, SAMPLE_EXTRA_COLUMNS))
            samples.append(arrays)
            note.records = len(arrays.t_s)
            note.t_end_s = float(arrays.t_s[-1])
    except LogFormatError as exc:
        note.skipped = str(exc)
    return note


def _concat(parts: Iterable[NDArray[np.float64]]) -> NDArray[np.float64]:
    return np.concatenate(list(parts), axis=0)


def _track(rows: list[Any], offset: float, cols: slice | int = 1) -> Track | None:
    if not rows:
        return None
    A = np.asarray(rows, dtype=float)
    return Track(A[:, 0] - offset, A[:, cols])


def _on_one_clock(flight: FlightLog, samples: list[LogArrays], scan: _TlogScan,
                  estimates: list[EstimateTable]) -> None:
    # the offset Unix − monotonic
    offset: float | None = None
    if scan.force:
        F = np.asarray(scan.force)
        ok = F[:, 1] > 0
        if ok.any():
            offset = float(np.min(F[ok, 0] - F[ok, 1]))
    clocks = flight.run_value("started_unix_s"), flight.run_value("started_monotonic_s")
    if offset is None and all(isinstance(v, (int, float)) and math.isfinite(v) for v in clocks):
        offset = float(clocks[0]) - float(clocks[1])
    if offset is None:
        first_tlog = min((s.first_t_s for s in scan.sources.values()), default=None)
        if samples and first_tlog is not None:
            offset = first_tlog - float(samples[0].t_s[0])
            flight.clock_note = ("the tlog has no ARM_FORCE and there is no run record: its "
                                 "start was lined up with the sample log's")
        elif first_tlog is not None:
            offset = first_tlog  # tlog alone: its own start is t = 0
        else:
            offset = 0.0
    flight.unix_minus_mono_s = offset
    for note in flight.files:
        if note.kind == "tlog" and note.t_end_s is not None:
            note.t_end_s -= offset
    flight.component = scan.ours
    # sample log (the app's on-line view, 100 Hz)
    if samples:
        t = _concat(a.t_s for a in samples)
        ex = {k: _concat(a.extra[k] for a in samples) for k in SAMPLE_EXTRA_COLUMNS
              if all(k in a.extra for a in samples)}
        psi = _concat(a.psi_ref for a in samples)
        flight.theta_ref_deg = Track(t, np.degrees(psi[:, 0]))
        flight.delta_ref_deg = Track(t, np.degrees(psi[:, 1]))
        if {"fx_n", "fy_n", "fz_n"} <= ex.keys():
            flight.force = Track(t, np.stack([ex["fx_n"], ex["fy_n"], ex["fz_n"]], axis=1))
            flight.fmag = Track(t, ex.get("fmag_n", np.linalg.norm(flight.force.v, axis=1)))
        if {"sigma_x_n", "sigma_y_n", "sigma_z_n"} <= ex.keys():
            flight.sigma = Track(t, np.stack([ex["sigma_x_n"], ex["sigma_y_n"],
                                              ex["sigma_z_n"]], axis=1))
        if "contact" in ex:
            flight.contact = Track(t, ex["contact"])
        if "perch_state" in ex:
            flight.perch_state = Track(t, ex["perch_state"])
        if "theta_meas_rad" in ex:
            flight.theta_deg = Track(t, np.degrees(ex["theta_meas_rad"]))
        if "delta_meas_rad" in ex:
            flight.delta_deg = Track(t, np.degrees(ex["delta_meas_rad"]))
        Rwb = _concat(a.R_world_base for a in samples)
        flight.attitude_deg = Track(t, _euler_deg_from_R(Rwb))
        flight.attitude_source = "arm base attitude (sample log)"
    # tlog: what the sample log does not have
    named = {k: _track(v, offset) for k, v in scan.named.items()}
    if flight.force is None and scan.force:
        F = np.asarray(scan.force)
        flight.force = Track(F[:, 1], F[:, 2:5])  # time_usec is already the payload's clock
    if flight.fmag is None:
        flight.fmag = named.get("ARM_FMAG") or (
            Track(flight.force.t_s, np.linalg.norm(flight.force.v, axis=1))
            if flight.force is not None else None)
    flight.contact = flight.contact or named.get("ARM_CONT")
    flight.perch_state = flight.perch_state or named.get("ARM_STATE")
    flight.theta_deg = flight.theta_deg or named.get("ARM_THETA")
    flight.delta_deg = flight.delta_deg or named.get("ARM_DELTA")
    flight.theta_ref_deg = flight.theta_ref_deg or named.get("ARM_TREF")
    flight.delta_ref_deg = flight.delta_ref_deg or named.get("ARM_DREF")
    flight.true_force = named.get("SIM_FTRU")
    if scan.quat:
        Q = np.asarray(scan.quat)
        flight.attitude_deg = Track(Q[:, 0] - offset, _euler_deg_from_wxyz(Q[:, 1:5]))
        flight.attitude_source = "vehicle (ATTITUDE_QUATERNION)"
    elif scan.euler:
        E = np.asarray(scan.euler)
        flight.attitude_deg = Track(E[:, 0] - offset, np.degrees(E[:, 1:4]))
        flight.attitude_source = "vehicle (ATTITUDE)"
    flight.health = _track(scan.health, offset)
    flight.mission_current = _track(scan.mission_current, offset)
    flight.mission_items = dict(scan.mission_items)
    flight.texts = [TextMark(t - offset, src, sev, text) for t, src, sev, text in scan.texts]
    flight.commands = [CommandMark(t - offset, src, cmd, p) for t, src, cmd, p in scan.commands]
    flight.acks = [(t - offset, cmd, res) for t, cmd, res in scan.acks]
    flight.params = dict(scan.params)
    flight.sources = dict(scan.sources)
    if estimates:
        flight.replayed = _estimates_on_clock(estimates, flight, scan, offset)


def _estimates_on_clock(tables: list[EstimateTable], flight: FlightLog, scan: _TlogScan,
                        offset: float) -> EstimateTable:
    t = _concat(e.t_s for e in tables)
    table = EstimateTable(t, _concat(e.force_base_n for e in tables),
                          _concat(e.sigma_n for e in tables),
                          np.concatenate([e.valid for e in tables]),
                          _concat(e.theta_deg for e in tables),
                          _concat(e.delta_deg for e in tables))
    ref = flight.theta_ref_deg if flight.force is not None else None
    if ref is not None and len(ref) and t[0] <= ref.t_s[-1] and t[-1] >= ref.t_s[0]:
        return table  # replayed from the sample log: the same clock
    pairs = scan.named.get("ARM_THETA"), scan.named.get("ARM_DELTA")
    if pairs[0] and pairs[1]:
        # replayed from the tlog: `estimate` counts from its first ARM_THETA/ARM_DELTA pair
        t0 = max(pairs[0][0][0], pairs[1][0][0]) - offset
        flight.clock_note = ((flight.clock_note + "; ") if flight.clock_note else "") + (
            "the estimates CSV counts from the tlog's first ARM_THETA/ARM_DELTA pair")
        return EstimateTable(t + t0, table.force_base_n, table.sigma_n, table.valid,
                             table.theta_deg, table.delta_deg)
    return table


def _euler_deg_from_wxyz(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """(roll, pitch, yaw) in degrees (intrinsic Z-Y'-X'') of quaternions (w, x, y, z)."""
    from estimation.replay import R_from_quat_wxyz

    return _euler_deg_from_R(R_from_quat_wxyz(q))


def _euler_deg_from_R(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """(roll, pitch, yaw) in degrees, intrinsic Z-Y'-X'' (aerospace), of R (N, 3, 3)."""
    from scipy.spatial.transform import Rotation

    ypr = Rotation.from_matrix(R).as_euler("ZYX", degrees=True)
    return ypr[:, ::-1].copy()
