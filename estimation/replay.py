"""Offline replay: THE sample-log format, its writer, readers (CSV log and pymavlink tlog) and
the replay of a log through an estimator.

Sample log (CSV, one header line, one row per sample; UTF-8, ``,`` separated):

Columns (unit; required?):
- ``t_s`` (s; yes): sample time (monotonic).
- ``q_world_imu_w``, ``q_world_imu_x``, ``q_world_imu_y``, ``q_world_imu_z`` (yes*): tip (IMU
  after its mounting rotation) orientation in the world (NED) frame, quaternion **w, x, y, z**
  (scalar first).
- ``q_world_base_w`` … ``q_world_base_z`` (no): arm-base attitude in the world frame (autopilot
  ATTITUDE_QUATERNION × airframe-to-base rotation), wxyz; empty or missing = identity.
- ``r_base_tip_11`` … ``r_base_tip_33`` (yes*): alternatively ``R_base_tip`` row by row (then
  the quaternion columns are not needed and the base attitude only rebuilds R_world_tip).
- ``theta_ref_rad``, ``delta_ref_rad`` (rad; yes): reference (commanded, unloaded) configuration.
- ``tension_0_n`` … ``tension_{n-1}_n`` (N; no): measured tendon tensions (servo Present
  Load); empty or ``nan`` = not measured (the writer writes ``nan``: it parses faster).
- ``q_act_0_m`` … ``q_act_{n-1}_m`` (m; no): commanded tendon displacements (+ = pulled in).
- ``dir_base_x``, ``dir_base_y``, ``dir_base_z`` (no): direction prior of the tip force in the
  base frame; empty or ``nan`` = none.
- ``accel_world_x_mps2``, ``accel_world_y_mps2``, ``accel_world_z_mps2`` (m/s²; no): the
  base's linear acceleration in NED without gravity (``ForceSample.accel_world_mps2``, from
  the autopilot's accelerometer); empty or ``nan`` = unknown or stale.
- ``specific_force_tip_x_mps2``, ``specific_force_tip_y_mps2``, ``specific_force_tip_z_mps2``
  (m/s²; no): what the tip IMU's accelerometer measured, ``a_tip − g`` in the tip frame
  (``ForceSample.specific_force_tip_mps2``); empty or ``nan`` = none (an SH-2 sensor without
  the accelerometer report, an arm without a tip mass, a log older than the column: the
  estimators then take the base's load for the tip, as in flight without the reading).
- ``q_act_sigma_0_m`` … ``q_act_sigma_{n-1}_m`` (m; no): how uncertain the held displacements
  were (``ForceSample.q_actuator_sigma_m``, 1σ per tendon: the reading brought to the
  sample's time in a move); empty or ``nan`` = exact (at rest, a log older than the column).

(*) one of the two orientation forms. The app's logger writes exactly this with
:class:`SampleLogWriter` (which always writes the quaternion form).

pymavlink telemetry log (``.tlog``): what the app sends on MAVLink is replayable, to this extent:
- ``NAMED_VALUE_FLOAT`` ``ARM_THETA``/``ARM_DELTA`` (deg, the *measured* configuration) →
  ``R_base_tip`` as the CC tip rotation of that configuration (the projection sees exactly
  that; precision of float32 degrees);
- the reference configuration from ``ARM_TREF``/``ARM_DREF`` (deg) if present, else the tare:
  the mean measured configuration of the first ``tare_s`` seconds (arm assumed unloaded);
- tensions from ``ARM_TEN0``…``ARM_TEN3`` (N) if present;
- ``ATTITUDE_QUATERNION`` (autopilot, w x y z) becomes the base attitude, but since the app
  sends the configuration already in the base frame it is informational only (kept to align
  and to report base motion);
- ``DEBUG_VECT`` ``ARM_FORCE`` (the on-line estimate) is read back for comparison.
Not reconstructable from a tlog: the raw IMU quaternion (so no re-tare of the IMU mounting
bias), commanded tendon displacements, the IMU's own timing.
"""

from __future__ import annotations

import csv
import io
import math
import os
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from arm import ArmParams
from estimation.estimators import ForceEstimate, ForceEstimator, ForceSample
from estimation.force import estimate_force_paper, tip_rotation_uv
from estimation.force_errors import LogFormatError
from estimation.frames import matrix_to_quat_wxyz as quat_wxyz_from_R

__all__ = [
    "ESTIMATE_COLUMNS",
    "LOG_COLUMNS",
    "EstimateTable",
    "R_from_quat_wxyz",
    "SampleLogWriter",
    "TlogReader",
    "TlogRecord",
    "quat_wxyz_from_R",
    "read_estimates_csv",
    "read_sample_log",
    "read_tlog",
    "replay",
    "replay_paper_batch",
    "write_estimates_csv",
]


def log_columns(n_tendons: int = 4) -> list[str]:
    cols = ["t_s", "q_world_imu_w", "q_world_imu_x", "q_world_imu_y", "q_world_imu_z",
            "q_world_base_w", "q_world_base_x", "q_world_base_y", "q_world_base_z",
            "theta_ref_rad", "delta_ref_rad"]
    cols += [f"tension_{i}_n" for i in range(n_tendons)]
    cols += [f"q_act_{i}_m" for i in range(n_tendons)]
    cols += ["dir_base_x", "dir_base_y", "dir_base_z"]
    cols += list(_ACCEL_COLS)
    cols += list(_TIP_FORCE_COLS)
    cols += [f"q_act_sigma_{i}_m" for i in range(n_tendons)]
    return cols


_ACCEL_COLS = ("accel_world_x_mps2", "accel_world_y_mps2", "accel_world_z_mps2")
_TIP_FORCE_COLS = ("specific_force_tip_x_mps2", "specific_force_tip_y_mps2",
                   "specific_force_tip_z_mps2")


LOG_COLUMNS: tuple[str, ...] = tuple(log_columns(4))
_R_COLS = [f"r_base_tip_{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)]


def R_from_quat_wxyz(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrices (..., 3, 3) from quaternions (..., 4) in **w, x, y, z** order
    (normalised here)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty((*q.shape[:-1], 3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def _fmt(x: float) -> str:
    return repr(float(x))


def sample_log_fields(sample: ForceSample, n_tendons: int = 4) -> list[str]:
    """One sample as the text fields of a log row, in :func:`log_columns` order ("nan" for a
    missing value). Writers that add their own columns append them after these."""
    row = [_fmt(sample.t_s)]
    row += [_fmt(v) for v in quat_wxyz_from_R(sample.R_world_tip)]
    row += [_fmt(v) for v in quat_wxyz_from_R(sample.R_world_base)]
    row += [_fmt(sample.psi_ref[0]), _fmt(sample.psi_ref[1])]
    for values, n in ((sample.tensions_n, n_tendons), (sample.q_actuator_m, n_tendons),
                      (sample.direction_base, 3), (sample.accel_world_mps2, 3),
                      (sample.specific_force_tip_mps2, 3),
                      (sample.q_actuator_sigma_m, n_tendons)):
        row += [_fmt(v) for v in values] if values is not None else ["nan"] * n
    return row


class SampleLogWriter:
    """Writes :class:`ForceSample` rows in THE log format (quaternion form, wxyz).

    Use as a context manager or call :meth:`close`. ``target`` is a path or a text file."""

    def __init__(self, target: str | os.PathLike[str] | IO[str], n_tendons: int = 4) -> None:
        self._own = not hasattr(target, "write")
        self._f: IO[str] = (open(target, "w", newline="", encoding="utf-8")
                            if self._own else target)  # type: ignore[assignment]
        self.n_tendons = n_tendons
        self._w = csv.writer(self._f)
        self._w.writerow(log_columns(n_tendons))

    def write(self, sample: ForceSample) -> None:
        self._w.writerow(sample_log_fields(sample, self.n_tendons))

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        if self._own:
            self._f.close()
        else:
            self._f.flush()

    def __enter__(self) -> SampleLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _cols(header: Sequence[str], prefix: str, suffix: str) -> list[str]:
    out = []
    i = 0
    while f"{prefix}{i}{suffix}" in header:
        out.append(f"{prefix}{i}{suffix}")
        i += 1
    return out


@dataclass(frozen=True, slots=True)
class LogArrays:
    """A sample log as arrays (for batch replay)."""

    t_s: NDArray[np.float64]
    R_base_tip: NDArray[np.float64]  # (N, 3, 3)
    R_world_base: NDArray[np.float64]  # (N, 3, 3)
    R_world_tip: NDArray[np.float64]  # (N, 3, 3)
    psi_ref: NDArray[np.float64]  # (N, 2)
    tensions_n: NDArray[np.float64] | None  # (N, n), NaN = missing
    q_actuator_m: NDArray[np.float64] | None
    direction_base: NDArray[np.float64] | None  # (N, 3), NaN = none
    accel_world_mps2: NDArray[np.float64] | None = None  # (N, 3), NaN = unknown
    specific_force_tip_mps2: NDArray[np.float64] | None = None  # (N, 3), NaN = none
    q_actuator_sigma_m: NDArray[np.float64] | None = None  # (N, n), NaN = exact
    # the numeric columns asked for by name (e.g. the app's fx_n, contact), those the log has
    extra: dict[str, NDArray[np.float64]] = field(default_factory=dict)


def read_log_arrays(source: str | os.PathLike[str] | IO[str],
                    extra_columns: Sequence[str] = ()) -> LogArrays:
    """Parse a CSV sample log. Raises :class:`LogFormatError` naming the row and column.

    ``extra_columns``: more numeric columns to parse (empty cells = NaN), returned in
    :attr:`LogArrays.extra` when the log has them; the estimator's columns are always read."""
    try:
        if hasattr(source, "read"):
            text = source.read()  # type: ignore[union-attr]
        else:
            with open(source, encoding="utf-8", newline="") as f:
                text = f.read()
    except UnicodeDecodeError as exc:
        raise LogFormatError(f"not a CSV sample log: byte {exc.start} is not UTF-8 text (a "
                             "binary file? a tlog must end in .tlog)") from None
    if "\x00" in text:
        raise LogFormatError("not a CSV sample log: it holds NUL bytes (a binary file? a tlog "
                             "must end in .tlog)")
    try:
        return _read_log_text(text, extra_columns)
    except csv.Error as exc:
        raise LogFormatError(f"not a well-formed CSV: {exc}") from None


def _read_log_text(text: str, extra_columns: Sequence[str] = ()) -> LogArrays:
    reader = csv.reader(io.StringIO(text))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise LogFormatError("the log is empty (no header line)") from None
    for req in ("t_s", "theta_ref_rad", "delta_ref_rad"):
        if req not in header:
            raise LogFormatError(f"the log has no {req!r} column; expected the columns "
                                 f"{', '.join(LOG_COLUMNS)}")
    quat_cols = ["q_world_imu_w", "q_world_imu_x", "q_world_imu_y", "q_world_imu_z"]
    has_R = all(c in header for c in _R_COLS)
    if not has_R and not all(c in header for c in quat_cols):
        raise LogFormatError("the log needs the tip orientation: q_world_imu_w/x/y/z or "
                             "r_base_tip_11..r_base_tip_33")
    # Only our columns are parsed; others (the app appends its own, e.g. fx_n, valid) are
    # ignored, whatever they hold.
    wanted = frozenset(extra_columns)
    used = [i for i, h in enumerate(header) if _is_log_column(h) or h in wanted]
    idx = {header[i]: j for j, i in enumerate(used)}
    A = _fast_numeric(text, len(header), used)
    if A is None:
        A = _slow_numeric(reader, header, used)
    arrays = _arrays_from_table(A, header, idx, has_R)
    arrays.extra.update({name: A[:, idx[name]] for name in extra_columns if name in idx})
    return arrays


_FIXED_COLUMNS = frozenset(LOG_COLUMNS) | frozenset(_R_COLS)


def _is_log_column(name: str) -> bool:
    if name in _FIXED_COLUMNS:
        return True
    for prefix, suffix in (("tension_", "_n"), ("q_act_", "_m")):
        if name.startswith(prefix) and name.endswith(suffix):
            return name[len(prefix):-len(suffix)].isdigit()
    return False


def _fast_numeric(text: str, n_cols: int, used: list[int]) -> NDArray[np.float64] | None:
    """C-speed parse (numpy.loadtxt) of a well-formed log; None to fall back to the slow,
    precise parser (which names the bad line and column)."""
    body = text.split("\n", 1)[1] if "\n" in text else ""
    body = body.replace("\r", "")
    if not body.strip():
        return None  # header only: the precise parser says so (loadtxt would only warn)
    if ",," in body or ",\n" in body or "\n," in body or body.startswith(","):
        # Empty cells = missing values; str.replace is C-speed (twice: ",,," overlaps).
        body = "\n" + body
        body = body.replace(",,", ",nan,").replace(",,", ",nan,")
        body = body.replace(",\n", ",nan\n").replace("\n,", "\nnan,")
        if body.endswith(","):
            body += "nan"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # e.g. "input contained no data": not for users
            A = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2, dtype=float,
                           usecols=used)
    except (ValueError, IndexError, UserWarning):
        return None
    if A.shape[0] == 0 or A.shape[1] != len(used):
        return None
    # loadtxt with usecols tolerates ragged rows; the precise parser does not.
    if body.count("\n") and (body.count(",") != (n_cols - 1) * A.shape[0]):
        return None
    return A


def _slow_numeric(reader: Iterator[list[str]], header: list[str],
                  used: list[int]) -> NDArray[np.float64]:
    data = []
    for lineno, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise LogFormatError(f"line {lineno}: {len(row)} fields, the header has "
                                 f"{len(header)}", line=lineno)
        vals = []
        for i in used:
            name = header[i]
            c = row[i].strip()
            if c == "":
                vals.append(math.nan)
                continue
            try:
                vals.append(float(c))
            except ValueError:
                raise LogFormatError(f"line {lineno}, column {name}: {c!r} is not a "
                                     f"number", line=lineno) from None
        data.append(vals)
    if not data:
        raise LogFormatError("the log has a header but no samples")
    return np.array(data)


def _arrays_from_table(A: NDArray[np.float64], header: list[str], idx: dict[str, int],
                       has_R: bool) -> LogArrays:
    quat_cols = ["q_world_imu_w", "q_world_imu_x", "q_world_imu_y", "q_world_imu_z"]

    def col(name: str) -> NDArray[np.float64]:
        return A[:, idx[name]]

    for req in ("t_s", "theta_ref_rad", "delta_ref_rad"):
        bad = ~np.isfinite(col(req))
        if bad.any():
            line = int(np.argmax(bad)) + 2
            raise LogFormatError(f"line {line}: {req} is empty or not finite", line=line)
    n = len(A)
    base_cols = ["q_world_base_w", "q_world_base_x", "q_world_base_y", "q_world_base_z"]
    if all(c in header for c in base_cols):
        qb = np.stack([col(c) for c in base_cols], axis=-1)
        missing = ~np.isfinite(qb).all(axis=1)
        qb[missing] = (1.0, 0.0, 0.0, 0.0)
        R_wb = R_from_quat_wxyz(qb)
    else:
        R_wb = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    if has_R:
        R_bt = np.stack([col(c) for c in _R_COLS], axis=-1).reshape(n, 3, 3)
        R_wt = R_wb @ R_bt
    else:
        qi = np.stack([col(c) for c in quat_cols], axis=-1)
        norms = np.linalg.norm(qi, axis=1)
        bad = ~np.isfinite(norms) | (norms < 1e-6)
        if bad.any():
            line = int(np.argmax(bad)) + 2
            raise LogFormatError(f"line {line}: the tip quaternion q_world_imu_* is empty, not "
                                 "finite or zero", line=line)
        R_wt = R_from_quat_wxyz(qi)
        R_bt = np.swapaxes(R_wb, -1, -2) @ R_wt
    if not np.isfinite(R_bt).all():
        raise LogFormatError("the tip orientation r_base_tip_* has empty or non-finite cells")
    psi = np.stack([col("theta_ref_rad"), col("delta_ref_rad")], axis=-1)
    tc = _cols(header, "tension_", "_n")
    qc = _cols(header, "q_act_", "_m")
    qsc = _cols(header, "q_act_sigma_", "_m")
    dcols = ["dir_base_x", "dir_base_y", "dir_base_z"]
    return LogArrays(
        t_s=col("t_s"), R_base_tip=R_bt, R_world_base=R_wb, R_world_tip=R_wt, psi_ref=psi,
        tensions_n=np.stack([col(c) for c in tc], axis=-1) if tc else None,
        q_actuator_m=np.stack([col(c) for c in qc], axis=-1) if qc else None,
        direction_base=(np.stack([col(c) for c in dcols], axis=-1)
                        if all(c in header for c in dcols) else None),
        accel_world_mps2=(np.stack([col(c) for c in _ACCEL_COLS], axis=-1)
                          if all(c in header for c in _ACCEL_COLS) else None),
        specific_force_tip_mps2=(np.stack([col(c) for c in _TIP_FORCE_COLS], axis=-1)
                                 if all(c in header for c in _TIP_FORCE_COLS) else None),
        q_actuator_sigma_m=(np.stack([col(c) for c in qsc], axis=-1)
                            if qc and len(qsc) == len(qc) else None),
    )


def _row(values: NDArray[np.float64] | None, i: int) -> NDArray[np.float64] | None:
    """Row ``i`` of an optional column group; None if the log has no such columns or the row
    holds an empty or non-finite cell (= not measured)."""
    if values is None or not np.isfinite(values[i]).all():
        return None
    return values[i]


def samples_from_arrays(arr: LogArrays) -> Iterator[ForceSample]:
    for i in range(len(arr.t_s)):
        yield ForceSample.make(arr.t_s[i], arr.R_world_tip[i], arr.psi_ref[i],
                               R_world_base=arr.R_world_base[i],
                               tensions_n=_row(arr.tensions_n, i),
                               q_actuator_m=_row(arr.q_actuator_m, i),
                               direction_base=_row(arr.direction_base, i),
                               accel_world_mps2=_row(arr.accel_world_mps2, i),
                               specific_force_tip_mps2=_row(arr.specific_force_tip_mps2, i),
                               q_actuator_sigma_m=(_row(arr.q_actuator_sigma_m, i)
                                                   if _row(arr.q_actuator_m, i) is not None
                                                   else None))


def read_sample_log(source: str | os.PathLike[str] | IO[str]) -> list[ForceSample]:
    """Parse a CSV sample log into validated :class:`ForceSample` objects."""
    return list(samples_from_arrays(read_log_arrays(source)))


# -- tlog ----------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class TlogRecord:
    t_s: float
    theta_deg: float
    delta_deg: float
    theta_ref_deg: float | None
    delta_ref_deg: float | None
    tensions_n: tuple[float, ...] | None
    q_world_base_wxyz: tuple[float, float, float, float] | None
    online_force_n: tuple[float, float, float] | None


def read_tlog(path: str | os.PathLike[str]) -> list[TlogRecord]:
    """Read a pymavlink telemetry log; one record per ARM_THETA/ARM_DELTA pair."""
    try:
        return _read_tlog_records(TlogReader(path))
    except LogFormatError:
        raise
    except Exception as exc:  # a message pymavlink decoded into something unexpected
        raise LogFormatError(f"not a readable tlog ({type(exc).__name__} reading its "
                             "messages); is it a MAVLink telemetry log?") from None


class TlogReader:
    """THE tlog reader: the pymavlink messages of a telemetry log, in file order, by iterating
    (``msg._timestamp`` = the record's time, s since the Unix epoch). :func:`read_tlog` and
    the flight report both read through it.

    ``on_progress(bytes_read)`` is called every few hundred messages. Bytes that pymavlink
    cannot read end the iteration with :class:`LogFormatError` (its ``offset`` = the byte
    after the last good message); pymavlink skips garbled bytes (``BAD_DATA`` messages,
    counted in :attr:`bad_data`) and a cut last record. :attr:`bytes_read` is the byte after
    the last good message, :attr:`size` the file's size: less than it means a cut tail."""

    def __init__(self, path: str | os.PathLike[str],
                 on_progress: Callable[[int], None] | None = None) -> None:
        self.path = path
        self.on_progress = on_progress
        self.bytes_read = 0
        self.bad_data = 0
        self.messages = 0
        try:
            self.size = os.path.getsize(path)
        except OSError as exc:
            raise LogFormatError(f"cannot open the tlog: {exc.strerror or exc}") from None

    def __iter__(self) -> Iterator[Any]:
        from pymavlink import mavutil

        try:
            # a tlog whatever the file's name: mavlink_connection would read *.bin as DataFlash
            mavutil.set_dialect("common")
            conn = mavutil.mavlogfile(str(self.path), robust_parsing=True)
        except OSError as exc:
            raise LogFormatError(f"cannot open the tlog: {exc.strerror or exc}") from None
        try:
            while True:
                try:
                    msg = conn.recv_match(blocking=False)
                except Exception as exc:  # pymavlink fails in its own ways on bytes not a tlog
                    raise LogFormatError(
                        f"not a readable tlog ({type(exc).__name__} in pymavlink at byte "
                        f"{_tlog_offset(conn)}); is it a MAVLink telemetry log?",
                        offset=self.bytes_read) from None
                if msg is None:
                    return
                if msg.get_type() == "BAD_DATA":
                    self.bad_data += 1
                    continue
                self.bytes_read = conn.f.tell()
                self.messages += 1
                if self.on_progress is not None and self.messages % 500 == 0:
                    self.on_progress(self.bytes_read)
                yield msg
        finally:
            conn.close()


def _tlog_offset(conn: Any) -> str:
    try:
        return str(conn.f.tell())
    except Exception:
        return "?"


def _read_tlog_records(messages: Iterable[Any]) -> list[TlogRecord]:
    cur: dict[str, Any] = {}
    out: list[TlogRecord] = []
    tens: dict[int, float] = {}
    theta = delta = None
    for msg in messages:
        kind = msg.get_type()
        if kind == "ATTITUDE_QUATERNION":
            cur["q"] = (msg.q1, msg.q2, msg.q3, msg.q4)
        elif kind == "DEBUG_VECT" and msg.name.rstrip("\x00") == "ARM_FORCE":
            cur["force"] = (msg.x, msg.y, msg.z)
        elif kind == "NAMED_VALUE_FLOAT":
            name = msg.name.rstrip("\x00")
            if name == "ARM_THETA":
                theta = msg.value
            elif name == "ARM_DELTA":
                delta = msg.value
            elif name == "ARM_TREF":
                cur["tref"] = msg.value
            elif name == "ARM_DREF":
                cur["dref"] = msg.value
            elif name.startswith("ARM_TEN") and name[7:].isdigit():
                tens[int(name[7:])] = msg.value
            if theta is not None and delta is not None:
                ts = getattr(msg, "_timestamp", 0.0)
                tn = tuple(tens[i] for i in sorted(tens)) if tens else None
                out.append(TlogRecord(float(ts), float(theta), float(delta),
                                      cur.get("tref"), cur.get("dref"), tn, cur.get("q"),
                                      cur.get("force")))
                theta = delta = None
    if not out:
        raise LogFormatError("no NAMED_VALUE_FLOAT ARM_THETA/ARM_DELTA pairs found; is this a "
                             "tlog of continuum-payload telemetry?")
    return out


def samples_from_tlog(records: Sequence[TlogRecord], tare_s: float) -> list[ForceSample]:
    t0 = records[0].t_s
    tare = [r for r in records if r.t_s - t0 <= tare_s]
    w_tare = np.mean([[math.radians(r.theta_deg) * math.cos(math.radians(r.delta_deg)),
                       math.radians(r.theta_deg) * math.sin(math.radians(r.delta_deg))]
                      for r in tare], axis=0)
    psi_tare = np.array([math.hypot(*w_tare), math.atan2(w_tare[1], w_tare[0])])
    out = []
    for r in records:
        th, de = math.radians(r.theta_deg), math.radians(r.delta_deg)
        R_bt = tip_rotation_uv([th * math.cos(de), th * math.sin(de)])
        if r.theta_ref_deg is not None and r.delta_ref_deg is not None:
            psi = np.radians([r.theta_ref_deg, r.delta_ref_deg])
        else:
            psi = psi_tare
        out.append(ForceSample.make(r.t_s - t0, R_bt, psi,
                                    tensions_n=r.tensions_n if r.tensions_n and
                                    len(r.tensions_n) == 4 else None))
    return out


def is_tlog(path: str | os.PathLike[str]) -> bool:
    if str(path).lower().endswith((".tlog", ".bin.tlog")):
        return True
    with open(path, "rb") as f:
        head = f.read(64)
    return b"\x00" in head or any(b > 0x7F for b in head[:16])


# -- replay --------------------------------------------------------------------------------------
def replay(samples: Sequence[ForceSample], estimator: ForceEstimator, *,
           tare_s: float = 0.0) -> list[ForceEstimate]:
    """Run samples through an estimator; the first ``tare_s`` seconds (if > 0) tare it."""
    if tare_s > 0.0 and samples:
        t0 = samples[0].t_s
        estimator.tare([s for s in samples if s.t_s - t0 <= tare_s])
    return estimator.run(samples)


def replay_paper_batch(arr: LogArrays, params: ArmParams) -> NDArray[np.float64]:
    """Vectorised ``paper`` replay (no averaging, no tare): forces (N, 3) in N."""
    return estimate_force_paper(arr.R_base_tip, arr.psi_ref, params)


ESTIMATE_COLUMNS: tuple[str, ...] = (
    "t_s", "force_x_n", "force_y_n", "force_z_n", "sigma_x_n", "sigma_y_n", "sigma_z_n",
    "valid", "theta_deg", "delta_deg", "load_mass_kg", "reason")


def write_estimates_csv(target: str | os.PathLike[str] | IO[str],
                        estimates: Iterable[ForceEstimate]) -> int:
    """Write estimates: t_s, force_x/y/z_n, sigma_x/y/z_n, valid, theta_deg, delta_deg,
    load_mass_kg, reason. Returns the number of rows."""
    own = not hasattr(target, "write")
    f: IO[str] = (open(target, "w", newline="", encoding="utf-8")
                  if own else target)  # type: ignore[assignment]
    try:
        w = csv.writer(f)
        w.writerow(ESTIMATE_COLUMNS)
        n = 0
        for e in estimates:
            s = e.sigma_n()
            w.writerow([f"{e.t_s:.6f}", *(f"{v:.6f}" for v in e.force_base_n),
                        *(f"{v:.6f}" for v in s), int(e.valid),
                        f"{math.degrees(e.psi_measured[0]):.4f}",
                        f"{math.degrees(e.psi_measured[1]):.4f}",
                        "" if e.load_mass_kg is None else f"{e.load_mass_kg:.6f}", e.reason])
            n += 1
        return n
    finally:
        if own:
            f.close()


@dataclass(frozen=True, slots=True)
class EstimateTable:
    """An estimates CSV (what :func:`write_estimates_csv` writes) as arrays."""

    t_s: NDArray[np.float64]
    force_base_n: NDArray[np.float64]  # (N, 3)
    sigma_n: NDArray[np.float64]  # (N, 3)
    valid: NDArray[np.bool_]
    theta_deg: NDArray[np.float64]
    delta_deg: NDArray[np.float64]


def read_estimates_csv(source: str | os.PathLike[str] | IO[str]) -> EstimateTable:
    """Parse an estimates CSV of :func:`write_estimates_csv`. Raises :class:`LogFormatError`
    naming the line and column (``line`` set)."""
    own = not hasattr(source, "read")
    f: IO[str] = (open(source, encoding="utf-8", newline="")
                  if own else source)  # type: ignore[assignment]
    try:
        rows = csv.reader(f)
        header = [h.strip() for h in next(rows, [])]
        missing = [c for c in ESTIMATE_COLUMNS[:10] if c not in header]
        if missing:
            raise LogFormatError(f"not an estimates CSV: no {missing[0]!r} column; expected "
                                 f"{', '.join(ESTIMATE_COLUMNS)}", line=1)
        idx = [header.index(c) for c in ESTIMATE_COLUMNS[:10]]
        data = []
        for lineno, row in enumerate(rows, start=2):
            if not row:
                continue
            if len(row) != len(header):
                raise LogFormatError(f"line {lineno}: {len(row)} fields, the header has "
                                     f"{len(header)}", line=lineno)
            vals = []
            for i, name in zip(idx, ESTIMATE_COLUMNS, strict=False):
                try:
                    vals.append(float(row[i]))
                except ValueError:
                    raise LogFormatError(f"line {lineno}, column {name}: {row[i]!r} is not a "
                                         "number", line=lineno) from None
            data.append(vals)
    except UnicodeDecodeError as exc:
        raise LogFormatError(f"not an estimates CSV: byte {exc.start} is not UTF-8 "
                             "text") from None
    except csv.Error as exc:
        raise LogFormatError(f"not a well-formed CSV: {exc}") from None
    finally:
        if own:
            f.close()
    if not data:
        raise LogFormatError("the estimates CSV has a header but no rows")
    A = np.array(data)
    return EstimateTable(t_s=A[:, 0], force_base_n=A[:, 1:4], sigma_n=A[:, 4:7],
                         valid=A[:, 7] != 0, theta_deg=A[:, 8], delta_deg=A[:, 9])
