"""What a report takes from the telemetry log: one pass over its MAVLink records
(:class:`TlogScan`), with the traffic of every (system, component), STATUSTEXT chunks put back
together, and where a cut file stopped (:func:`scan_tlog`). Times stay Unix time as recorded;
:func:`payload_app.flight_log.load_flight` puts them on the report clock. A new message the
report reads from the tlog goes to :meth:`TlogScan.add`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from estimation.force_errors import LogFormatError
from estimation.replay import TlogReader
from mavlink_bridge.link import seq_gap
from payload_app.flight_log_model import MAV_COMP_ID_AUTOPILOT1, FileNote, SourceStats


@dataclass(slots=True)
class TlogScan:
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


def scan_tlog(path: Path, scan: TlogScan, on_bytes: Callable[[int], None]) -> FileNote:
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
