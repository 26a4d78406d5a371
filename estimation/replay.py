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
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from arm import ArmParams
from estimation.estimators import ForceEstimate, ForceEstimator, ForceSample
from estimation.force import estimate_force_paper, tip_rotation_uv
from estimation.force_errors import LogFormatError
from estimation.frames import matrix_to_quat_wxyz as quat_wxyz_from_R

__all__ = [
    "LOG_COLUMNS",
    "R_from_quat_wxyz",
    "SampleLogWriter",
    "TlogRecord",
    "quat_wxyz_from_R",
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
    return cols


_ACCEL_COLS = ("accel_world_x_mps2", "accel_world_y_mps2", "accel_world_z_mps2")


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
                      (sample.direction_base, 3), (sample.accel_world_mps2, 3)):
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


def read_log_arrays(source: str | os.PathLike[str] | IO[str]) -> LogArrays:
    """Parse a CSV sample log. Raises :class:`LogFormatError` naming the row and column."""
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
        return _read_log_text(text)
    except csv.Error as exc:
        raise LogFormatError(f"not a well-formed CSV: {exc}") from None


def _read_log_text(text: str) -> LogArrays:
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
    used = [i for i, h in enumerate(header) if _is_log_column(h)]
    idx = {header[i]: j for j, i in enumerate(used)}
    A = _fast_numeric(text, len(header), used)
    if A is None:
        A = _slow_numeric(reader, header, used)
    return _arrays_from_table(A, header, idx, has_R)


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
                                 f"{len(header)}")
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
                                     f"number") from None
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
            raise LogFormatError(f"line {int(np.argmax(bad)) + 2}: {req} is empty or not finite")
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
            raise LogFormatError(f"line {int(np.argmax(bad)) + 2}: the tip quaternion "
                                 f"q_world_imu_* is empty, not finite or zero")
        R_wt = R_from_quat_wxyz(qi)
        R_bt = np.swapaxes(R_wb, -1, -2) @ R_wt
    if not np.isfinite(R_bt).all():
        raise LogFormatError("the tip orientation r_base_tip_* has empty or non-finite cells")
    psi = np.stack([col("theta_ref_rad"), col("delta_ref_rad")], axis=-1)
    tc = _cols(header, "tension_", "_n")
    qc = _cols(header, "q_act_", "_m")
    dcols = ["dir_base_x", "dir_base_y", "dir_base_z"]
    return LogArrays(
        t_s=col("t_s"), R_base_tip=R_bt, R_world_base=R_wb, R_world_tip=R_wt, psi_ref=psi,
        tensions_n=np.stack([col(c) for c in tc], axis=-1) if tc else None,
        q_actuator_m=np.stack([col(c) for c in qc], axis=-1) if qc else None,
        direction_base=(np.stack([col(c) for c in dcols], axis=-1)
                        if all(c in header for c in dcols) else None),
        accel_world_mps2=(np.stack([col(c) for c in _ACCEL_COLS], axis=-1)
                          if all(c in header for c in _ACCEL_COLS) else None),
    )


def samples_from_arrays(arr: LogArrays) -> Iterator[ForceSample]:
    for i in range(len(arr.t_s)):
        tens = None
        if arr.tensions_n is not None and np.isfinite(arr.tensions_n[i]).all():
            tens = arr.tensions_n[i]
        qa = None
        if arr.q_actuator_m is not None and np.isfinite(arr.q_actuator_m[i]).all():
            qa = arr.q_actuator_m[i]
        d = None
        if arr.direction_base is not None and np.isfinite(arr.direction_base[i]).all():
            d = arr.direction_base[i]
        a = None
        if arr.accel_world_mps2 is not None and np.isfinite(arr.accel_world_mps2[i]).all():
            a = arr.accel_world_mps2[i]
        yield ForceSample.make(arr.t_s[i], arr.R_world_tip[i], arr.psi_ref[i],
                               R_world_base=arr.R_world_base[i], tensions_n=tens,
                               q_actuator_m=qa, direction_base=d, accel_world_mps2=a)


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
    from pymavlink import mavutil

    try:
        # a tlog whatever the file's name: mavlink_connection would read *.bin as DataFlash
        mavutil.set_dialect("common")
        conn = mavutil.mavlogfile(str(path), robust_parsing=True)
    except OSError as exc:
        raise LogFormatError(f"cannot open the tlog: {exc.strerror or exc}") from None
    try:
        return _read_tlog_records(conn)
    except LogFormatError:
        raise
    except Exception as exc:  # pymavlink fails in its own ways on bytes that are not a tlog
        raise LogFormatError(f"not a readable tlog ({type(exc).__name__} in pymavlink at byte "
                             f"{_tlog_offset(conn)}); is it a MAVLink telemetry log?") from None
    finally:
        conn.close()


def _tlog_offset(conn: Any) -> str:
    try:
        return str(conn.f.tell())
    except Exception:
        return "?"


def _read_tlog_records(conn: Any) -> list[TlogRecord]:
    cur: dict[str, Any] = {}
    out: list[TlogRecord] = []
    tens: dict[int, float] = {}
    theta = delta = None
    while True:
        msg = conn.recv_match(blocking=False)
        if msg is None:
            break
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


def write_estimates_csv(target: str | os.PathLike[str] | IO[str],
                        estimates: Iterable[ForceEstimate]) -> int:
    """Write estimates: t_s, force_x/y/z_n, sigma_x/y/z_n, valid, theta_deg, delta_deg,
    load_mass_kg, reason. Returns the number of rows."""
    own = not hasattr(target, "write")
    f: IO[str] = (open(target, "w", newline="", encoding="utf-8")
                  if own else target)  # type: ignore[assignment]
    try:
        w = csv.writer(f)
        w.writerow(["t_s", "force_x_n", "force_y_n", "force_z_n", "sigma_x_n", "sigma_y_n",
                    "sigma_z_n", "valid", "theta_deg", "delta_deg", "load_mass_kg", "reason"])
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
