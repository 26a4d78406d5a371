"""A short synthetic flight written with the product's own writers and codec: the run record
(RunRecord), the sample log (the runtime's columns and rows on a RotatingLog) and the tlog
(TlogWriter; our telemetry from mavlink_bridge.telemetry's encoders, the autopilot's from the
dialect). 10 s: deploy at 1 s, contact 4–7 s (peak 0.8 N), perched, release, stow; a failsafe
raised at 8 s and cleared at 8.5 s; the mission's item 3 is a NAV_SCRIPT_TIME."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from estimation import ForceSample
from estimation.force import tip_rotation_uv
from mavlink_bridge import dialect
from mavlink_bridge.api import CommandResult, Health, TelemetryState
from mavlink_bridge.commands import CMD_ARM_PERCH
from mavlink_bridge.link import TlogWriter
from mavlink_bridge.telemetry import Stream, encode_heartbeat, encode_stream
from payload_app.config import effective_mapping, parse_config
from payload_app.log_files import RotatingLog, RunRecord
from payload_app.perch import PerchState
from payload_app.telemetry import EstimateState, sample_log_columns, sample_log_row

T_MONO0_S = 5000.0  # the payload's CLOCK_MONOTONIC at the first sample
T_UNIX0_S = 1_790_000_000.0
RATE_HZ = 50.0
DURATION_S = 10.0
PEAK_N = 0.8
CONTACT_S = (4.0, 7.0)
MB = 1024 * 1024


def perch_state_at(t: float) -> PerchState:
    for start, state in ((9.0, PerchState.IDLE), (8.5, PerchState.STOW),
                         (7.0, PerchState.RELEASE), (5.0, PerchState.PERCHED),
                         (4.0, PerchState.CONTACT), (2.0, PerchState.APPROACH),
                         (1.0, PerchState.DEPLOY)):
        if t >= start:
            return state
    return PerchState.IDLE


def force_at(t: float) -> float:
    a, b = CONTACT_S
    if not a <= t < b:
        return 0.0
    return PEAK_N * min(1.0, (t - a) / 0.5, (b - t) / 0.5 + 0.3)


def write_flight(directory: Path, *, summary: bool = True, max_file_bytes: int = 50 * MB,
                 duration_s: float = DURATION_S) -> dict[str, Path]:
    """Write the flight into ``directory``; returns its (last) files by kind. A small
    ``max_file_bytes`` rotates the logs into parts; a longer ``duration_s`` idles on after
    the flight's 10 s (for benchmarks)."""
    cfg = parse_config({})
    record = RunRecord(directory, clock=lambda: T_UNIX0_S)
    started = {"started_unix_s": T_UNIX0_S, "started_monotonic_s": T_MONO0_S,
               "config": effective_mapping(cfg)}
    record.write(started)
    samples = RotatingLog(directory, "samples", "csv", max_file_bytes=max_file_bytes,
                          max_total_bytes=500 * MB, clock=lambda: T_UNIX0_S,
                          header=(",".join(sample_log_columns(4)) + "\n").encode())
    tlog_log = RotatingLog(directory, "mavlink", "tlog", max_file_bytes=max_file_bytes,
                           max_total_bytes=500 * MB, clock=lambda: T_UNIX0_S)
    tlog = TlogWriter(tlog_log)
    m = dialect.load()
    ours = m.MAVLink(None, 1, 191)
    autopilot = m.MAVLink(None, 1, 1)

    def send(mav: object, msg: object, t: float) -> None:
        tlog.write(msg.pack(mav), t_unix_s=T_UNIX0_S + t)  # type: ignore[attr-defined]

    for seq, cmd in enumerate((16, 22, 16, 42702, 16, 21)):
        send(autopilot, m.MAVLink_mission_item_int_message(
            1, 191, seq, 0, cmd, 0, 1, 0, 0, 0, 0, 0, 0, 0), 0.2 + 0.01 * seq)
    texts = {1.0: "Perch: IDLE -> DEPLOY: perch start (command)",
             4.0: "Perch: APPROACH -> CONTACT: contact 0.40 N",
             8.0: "Failsafe imu_stale: hold; no IMU sample for 0.5 s",
             8.5: "Failsafe imu_stale cleared"}
    n = int(duration_s * RATE_HZ)
    for i in range(n):
        t = i / RATE_HZ
        state = perch_state_at(t)
        theta = math.radians(30.0 if PerchState.DEPLOY <= state <= PerchState.RELEASE else 0.0)
        f = force_at(t)
        psi = np.array([theta, 0.0])
        fs = ForceSample.make(T_MONO0_S + t, tip_rotation_uv([theta, 0.0]), psi)
        est = EstimateState(T_MONO0_S + t, (-f, 0.0, 0.2 * f), math.hypot(f, 0.2 * f), True, "",
                            (theta, 0.0), f >= 0.3, (0.02, 0.02, 2.0))
        samples.write((",".join(sample_log_row(fs, est, state, 4)) + "\n").encode())
        if i % 5 == 0:  # 10 Hz telemetry
            tel = TelemetryState(est.force_base_n, math.degrees(theta), 0.0, est.fmag_n,
                                 est.contact, int(state), Health.ACTIVE, T_MONO0_S + t)
            for stream in (Stream.FORCE, Stream.ANGLES, Stream.STATE):
                for msg in encode_stream(m, stream, tel, int(t * 1e3), 0):
                    send(ours, msg, t + 0.003)
            q = (math.cos(0.01 * t), math.sin(0.01 * t), 0.0, 0.0)
            send(autopilot, m.MAVLink_attitude_quaternion_message(
                int(t * 1e3), *q, 0.0, 0.0, 0.0), t)
        if i % int(RATE_HZ) == 0:
            status = m.MAV_STATE_EMERGENCY if 8.0 <= t < 8.5 else m.MAV_STATE_ACTIVE
            send(ours, encode_heartbeat(m, status), t)
            send(autopilot, m.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3), t)
            send(autopilot, m.MAVLink_mission_current_message(1 if t < 1 else 3), t)
        if i == int(RATE_HZ):  # a GCS starts the perch at 1 s: IN_PROGRESS, then ACCEPTED
            gcs = m.MAVLink(None, 255, 190)
            send(gcs, m.MAVLink_command_long_message(1, 191, CMD_ARM_PERCH, 0, 1, 0.4, 30, 0, 0,
                                                     0, 0), t)
            send(ours, m.MAVLink_command_ack_message(CMD_ARM_PERCH, CommandResult.IN_PROGRESS,
                                                      10), t + 0.01)
        if i == int(5 * RATE_HZ):
            send(ours, m.MAVLink_command_ack_message(CMD_ARM_PERCH, CommandResult.ACCEPTED, 100), t)
        for t_text, text in texts.items():
            if abs(t - t_text) < 0.5 / RATE_HZ:
                send(ours, m.MAVLink_statustext_message(6, text.encode()), t)
    samples.close()
    tlog.close()
    if summary:
        record.write({**started, "stopped_unix_s": T_UNIX0_S + duration_s, "summary": {
            "loops": {"imu": {"iterations": n, "deadline_misses": 2,
                              "deadline_misses_since_ready": 1}},
            "link": {"messages_in": 100, "messages_out": 600, "drops": 0}}})
    return {"run": record.path, "samples": samples.path,  # type: ignore[dict-item]
            "tlog": tlog_log.path}  # type: ignore[dict-item]
