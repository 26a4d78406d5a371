"""The IMU sample every source produces, and its CSV form (recording and replay)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from estimation.imu.errors import ImuReplayError


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One orientation reading of the tip IMU.

    - ``t_host_s``: the host's monotonic clock (``time.monotonic()``) when the bytes arrived
      (RVC frames that arrived together: the newest one; older ones back-dated by the frame
      period per index, see :meth:`estimation.imu.rvc_parser.RvcParser.feed`).
    - ``q_imuworld_imu_wxyz``: unit quaternion (w, x, y, z) of ``R_imuworld_imu``, the IMU axes
      in the sensor's own world frame (maps IMU-frame vectors to that world frame).
    - ``source``: the driver name (``"bno08x-rvc"``, ``"bno08x-shtp"``, ``"emulated"``,
      ``"replay"``).
    - ``sequence``: the sensor's frame index (RVC, 0-255) or report sequence number (SH-2).
    - ``dropped_before``: frames the sequence number says were lost just before this one.
    - ``accel_imu_mps2``: the accelerometer's specific force ``a − g`` in IMU axes, m/s² (RVC
      frames carry it; SH-2 when an accelerometer report pairs with the rotation one), else
      None.
    - ``accuracy_status``: SH-2 status bits 0 (unreliable) … 3 (high), else None.
    - ``accuracy_rad``: SH-2 rotation-vector heading accuracy estimate, rad, else None.
    - ``latency_s``: SH-2 base-timestamp delta + report delay (sensor time before the
      interrupt at which the sample was taken), s, else None.
    - ``report_id``: SH-2 report id (0x05 rotation vector, 0x08 game rotation vector) or None.
    - ``t_read_s``: the host's monotonic clock when the sample's bytes were read from the port
      (``t_host_s`` may be earlier: the frame clock); None for a sample not read from a port
      (the direct emulator, a replay). The service's latency figure counts from it.
    """

    t_host_s: float
    q_imuworld_imu_wxyz: tuple[float, float, float, float]
    source: str
    sequence: int = 0
    dropped_before: int = 0
    accel_imu_mps2: tuple[float, float, float] | None = None
    accuracy_status: int | None = None
    accuracy_rad: float | None = None
    latency_s: float | None = None
    report_id: int | None = None
    t_read_s: float | None = None


#: Column order of the IMU CSV (a header line with these names starts the file).
CSV_COLUMNS: tuple[str, ...] = (
    "t_host_s",
    "qw",
    "qx",
    "qy",
    "qz",
    "source",
    "sequence",
    "dropped_before",
    "ax_mps2",
    "ay_mps2",
    "az_mps2",
    "accuracy_status",
    "accuracy_rad",
    "latency_s",
    "report_id",
)


def _fmt(value: float | int | None) -> str:
    if value is None:
        return ""
    if isinstance(value, int):
        return str(value)
    return repr(float(value))


def sample_to_row(sample: ImuSample) -> list[str]:
    """The CSV row (strings, in :data:`CSV_COLUMNS` order) of a sample; empty = not present."""
    accel = sample.accel_imu_mps2 or (None, None, None)
    return [
        repr(float(sample.t_host_s)),
        *(repr(float(c)) for c in sample.q_imuworld_imu_wxyz),
        sample.source,
        str(sample.sequence),
        str(sample.dropped_before),
        *(_fmt(a) for a in accel),
        _fmt(sample.accuracy_status),
        _fmt(sample.accuracy_rad),
        _fmt(sample.latency_s),
        _fmt(sample.report_id),
    ]


def _float(row: Mapping[str, str], key: str, line: int, optional: bool = False) -> float | None:
    text = (row.get(key) or "").strip()
    if text == "":
        if optional:
            return None
        raise ImuReplayError(f"IMU CSV line {line}: column '{key}' is empty")
    try:
        value = float(text)
    except ValueError:
        raise ImuReplayError(
            f"IMU CSV line {line}: column '{key}' is not a number: {text!r}"
        ) from None
    if not math.isfinite(value):
        raise ImuReplayError(f"IMU CSV line {line}: column '{key}' is not finite: {text!r}")
    return value


def _int(row: Mapping[str, str], key: str, line: int, optional: bool = False) -> int | None:
    value = _float(row, key, line, optional)
    return None if value is None else int(value)


def sample_from_row(row: Mapping[str, str], line: int = 0) -> ImuSample:
    """Parse one CSV row (a ``csv.DictReader`` dict); raises :class:`ImuReplayError`."""
    t = _float(row, "t_host_s", line)
    q = tuple(_float(row, k, line) for k in ("qw", "qx", "qy", "qz"))
    norm = math.sqrt(sum(c * c for c in q))  # type: ignore[misc]
    if norm < 1e-9:
        raise ImuReplayError(f"IMU CSV line {line}: quaternion (qw, qx, qy, qz) is zero")
    accel_parts = [_float(row, k, line, optional=True) for k in ("ax_mps2", "ay_mps2", "az_mps2")]
    accel = None if any(a is None for a in accel_parts) else tuple(accel_parts)
    return ImuSample(
        t_host_s=float(t),  # type: ignore[arg-type]
        q_imuworld_imu_wxyz=tuple(c / norm for c in q),  # type: ignore[arg-type, operator]
        source=(row.get("source") or "replay").strip() or "replay",
        sequence=_int(row, "sequence", line, optional=True) or 0,
        dropped_before=_int(row, "dropped_before", line, optional=True) or 0,
        accel_imu_mps2=accel,  # type: ignore[arg-type]
        accuracy_status=_int(row, "accuracy_status", line, optional=True),
        accuracy_rad=_float(row, "accuracy_rad", line, optional=True),
        latency_s=_float(row, "latency_s", line, optional=True),
        report_id=_int(row, "report_id", line, optional=True),
    )
