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

This module is what ``report`` imports; where a change goes:

- :mod:`payload_app.flight_log_model` — what the logs become (:class:`FlightLog`, :class:`Track`);
- :mod:`payload_app.flight_log_files` — which files are read, text logs with a cut tail;
- :mod:`payload_app.flight_log_tlog` — what is taken from the tlog;
- here — reading them all (:func:`load_flight`) and putting them on one clock.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from estimation.force_errors import LogFormatError
from estimation.replay import (
    EstimateTable,
    LogArrays,
    read_estimates_csv,
    read_log_arrays,
)
from payload_app.flight_log_files import (
    classify,
    files_of_newest_run,
    read_text_log,
    resolve_inputs,
    run_record_of,
)
from payload_app.flight_log_model import (
    DEFAULT_COMPONENT_ID,
    MAV_COMP_ID_AUTOPILOT1,
    MAV_STATE_EMERGENCY,
    CommandMark,
    FileNote,
    FlightLog,
    FlightLogError,
    SourceStats,
    TextMark,
    Track,
)
from payload_app.flight_log_tlog import TlogScan, scan_tlog

__all__ = [
    "MAV_COMP_ID_AUTOPILOT1", "MAV_STATE_EMERGENCY", "CommandMark", "FileNote", "FlightLog",
    "FlightLogError", "SourceStats", "TextMark", "Track", "classify", "files_of_newest_run",
    "load_flight", "read_text_log", "resolve_inputs", "run_record_of",
]

# the app's own columns of the sample log (payload_app.telemetry.APP_COLUMNS) that the report uses
SAMPLE_EXTRA_COLUMNS = ("fx_n", "fy_n", "fz_n", "fmag_n", "sigma_x_n", "sigma_y_n", "sigma_z_n",
                        "valid", "contact", "perch_state", "theta_meas_rad", "delta_meas_rad")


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
    scan = TlogScan(comp)
    for p, kind, named in inputs:
        if kind == "run record":
            done += _size(p)
            continue
        if kind == "tlog":
            try:
                note = scan_tlog(p, scan, tick)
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
        why = None if isinstance(data, dict) else "not a JSON object"
    except (OSError, ValueError) as exc:
        why = str(exc)
    if why is not None:
        note.skipped = f"not a run record ({why})"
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


def _on_one_clock(flight: FlightLog, samples: list[LogArrays], scan: TlogScan,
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


def _estimates_on_clock(tables: list[EstimateTable], flight: FlightLog, scan: TlogScan,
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
