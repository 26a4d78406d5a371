"""Fault campaign on the real service (:mod:`sitl_tests.reliability.rig`).

Each fault is injected at the service's hardware edge or on its link while the arm is moving;
we measure the time from injection to the service raising its failsafe (this includes the
configured timeout: ``mavlink.link_timeout_s``, ``failsafe.imu_stale_s``), from raising to the
safe state confirmed on the hardware side (torque off in the emulated servos for limp; the
service's controller holding, its goals still, for hold), the recovery without restart once the
fault is removed (the service clears the failsafe, then a GCS command moves the arm again), and
that the raise and the clear are in the service's log and reached the GCS as STATUSTEXT.

The service has no command to reboot a servo: a servo that shut itself down (overload,
overheating) is recovered as on the vehicle, by removing the cause and power-cycling it.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from arm.controller import DriveFaultError
from arm.dynamixel import control_table as ct
from estimation.imu.emulator import FaultModel
from mavlink_bridge.api import SetConfigurationRequest
from mavlink_bridge.commands import encode_request
from sitl_tests.reliability.rig import RUNS, FaultRecord, Rig, RigOptions, reset_companion_tcp
from testsupport.wait import for_duration

MOVE = (40.0, 3.0)  # θ (deg), move time (s): the motion a fault interrupts
BACK = (5.0, 90.0, 1.0)  # θ, δ (deg), move time (s): the command that proves recovery
SET_CONFIGURATION = encode_request(SetConfigurationRequest(*BACK))[0]
#: how long a STATUSTEXT may take to reach the GCS: the service sends 2 a second and queues up
#: to 24 (mavlink_bridge.telemetry.StatusTextQueue), and a fault says several at once
STATUSTEXT_WAIT_S = 15.0


def _moves_again(rig: Rig, notes: list[str] | None = None) -> bool:
    """A GCS command after the recovery runs: its ACK says so and the arm moves."""
    rig.wait(rig.failsafe_idle, 5.0)
    rig.wait(lambda: not rig.motion_active(), 3.0)
    for _ in range(3):
        t = rig.move(*BACK)
        ack = rig.ack_after(t, SET_CONFIGURATION, 3.0)
        if ack is not None and ack.result in RUNS:
            moved = rig.wait(lambda: rig.motion_active() or abs(
                (rig.measured_theta_deg() or 99.0) - BACK[0]) < 2.0, 3.0) is not None
            if moved:
                return True
        if notes is not None and ack is not None and ack.result not in RUNS:
            notes.append(f"recovery command refused: result {ack.result}, reason "
                         f"{ack.result_param2} (failsafe: {rig.service.failsafe.describe()})")
        time.sleep(0.5)
    if notes is not None:
        notes.append(f"a new command did not move the arm after recovery (failsafe: "
                     f"{rig.service.failsafe.describe()}; events: "
                     f"{[(e.kind, e.text) for e in rig.events_since(t - 10.0)][-8:]})")
    return False


def run_one(rig: Rig, name: str, cause: str, action: str, inject: Callable[[], None],
            remove: Callable[[], None], recover: Callable[[], None] | None = None,
            detect_timeout_s: float = 6.0, move_s: float = MOVE[1],
            link_cut: bool = False) -> FaultRecord:
    """``link_cut``: the fault cuts the link, so the raise the service says meanwhile may be
    lost on it; then the raise must be in the service's log, the clear at the GCS too."""
    rec = FaultRecord(name, cause, action)
    if not rig.wait_ready(10.0):
        rec.notes.append(f"rig not ready before the fault: {rig.service.failsafe.describe()}")
    rig.wait(lambda: not rig.motion_active(), 5.0)
    if why := rig.start_motion(MOVE[0], move_s):
        rec.notes.append(why)
    t_inject = time.monotonic()
    inject()
    if rig.wait(lambda: bool(rig.events_since(t_inject, "raised", cause)),
                detect_timeout_s) is None:
        rec.notes.append(f"no {cause} failsafe within {detect_timeout_s} s")
        remove()
        if recover is not None:
            recover()
        return rec
    rec.raised = True
    t_raised = rig.events_since(t_inject, "raised", cause)[0].t_s
    rec.detect_s = t_raised - t_inject
    if rig.wait(lambda: rig.in_safe_state(action), 2.0) is not None:
        rec.to_safe_s = max(0.0, time.monotonic() - t_raised)
    else:
        rec.notes.append(f"safe state {action} not reached")
    if action == "hold":
        _check_goals_still(rig, rec)
    time.sleep(0.05)
    t_remove = time.monotonic()
    remove()
    if recover is not None:
        recover()
    cleared = rig.wait(lambda: bool(rig.events_since(t_inject, "cleared", cause)), 10.0)
    if cleared is None:
        rec.notes.append(f"{cause} never cleared: {rig.service.failsafe.describe()}")
        return rec
    rec.recovery_s = time.monotonic() - t_remove
    rec.recovered = _moves_again(rig, rec.notes)
    rec.logged = rig.wait(
        lambda: (link_cut or rig.statustext_seen(t_inject, f"Failsafe {cause}:"))
        and rig.statustext_seen(t_inject, f"Failsafe {cause} cleared"),
        STATUSTEXT_WAIT_S) is not None
    if not rec.logged:
        rec.notes.append("raise/clear missing from the STATUSTEXT the GCS received")
    elif link_cut and not rig.statustext_seen(t_inject, f"Failsafe {cause}:"):
        rec.notes.append("the raise was said while the link was cut: in the service's log, "
                         "not at the GCS")
    rig.wait(lambda: not rig.motion_active(), 3.0)
    return rec


def _check_goals_still(rig: Rig, rec: FaultRecord) -> None:
    """Holding: the goal positions the servos were given stay where they are. Counted in
    control ticks, not seconds (a starved controller ticks late): the tick in flight at the
    hold may still write its last step; after it, 10 more ticks must leave every goal put."""
    emu = rig.servos

    def after_ticks(n: int) -> None:
        start = rig.controller.snapshot().ticks
        rig.wait(lambda: rig.controller.snapshot().ticks >= start + n, 5.0, 0.005)

    after_ticks(2)
    goals = {i: emu.register(i, ct.GOAL_POSITION) for i in emu.servos}
    after_ticks(10)
    now_goals = {i: emu.register(i, ct.GOAL_POSITION) for i in goals}
    drift = max(abs(now_goals[i] - goals[i]) for i in goals)
    if drift > 1:
        mm = drift * rig.service.mapping.metres_per_tick * 1000.0
        rec.notes.append(f"goal positions still changing while holding: a tendon goal moved "
                         f"{drift} ticks ({mm:.1f} mm) over 10 control ticks after the hold")
        rec.to_safe_s = None


def _servo_faults(rig: Rig) -> list[FaultRecord]:
    emu = rig.servos
    return [
        run_one(rig, "servo 2 no reply (unplugged)", "servo_fault", "limp",
                lambda: emu.inject_no_reply(2, True), lambda: emu.inject_no_reply(2, False)),
        run_one(rig, "servo 3 CRC errors", "servo_fault", "limp",
                lambda: emu.inject_corrupt_crc(3, True), lambda: emu.inject_corrupt_crc(3, False)),
        run_one(rig, "servo 1 overload (shutdown), power-cycled", "servo_fault", "limp",
                lambda: emu.inject_hardware_error(1, ct.HW_ERROR_OVERLOAD), lambda: None,
                recover=lambda: emu.power_cycle(1)),
        run_one(rig, "servo 4 overheating (shutdown), cooled, power-cycled", "servo_fault",
                "limp", lambda: emu.set_temperature(4, 80.0),
                lambda: emu.set_temperature(4, 40.0), recover=lambda: emu.power_cycle(4)),
    ]


def _stall(seconds: float) -> None:
    """Freeze every thread of this process (the GIL is not handed over) for ``seconds``: what
    a SIGSTOP/SIGCONT or a VM pause looks like from inside — the monotonic clock jumps."""
    old = sys.getswitchinterval()
    sys.setswitchinterval(seconds + 1.0)
    try:
        for _ in for_duration(seconds):
            pass
    finally:
        sys.setswitchinterval(old)


def run_fault_campaign(options: RigOptions | None = None, include_tcp: bool = True
                       ) -> list[FaultRecord]:
    o = options or RigOptions()
    link_move_s = o.link_timeout_s + 3.0  # still moving when the link loss is detected
    records: list[FaultRecord] = []
    with Rig(RigOptions(**{**o.__dict__, "transport": "udp"})) as rig:
        imu = rig.imu_emulator
        records.append(run_one(rig, "IMU port vanishes and returns", "imu_stale", "hold",
                               imu.vanish, imu.restore))
        records.extend(_servo_faults(rig))
        ap = rig.autopilot
        records.append(run_one(rig, "autopilot link: UDP silence", "heartbeat_lost", "hold",
                               lambda: ap.cut_link("companion"),
                               lambda: ap.restore_link("companion"),
                               detect_timeout_s=o.link_timeout_s + 4.0, move_s=link_move_s,
                               link_cut=True))
        records.append(_gcs_loss(rig, link_move_s + 3.0))  # GCS loss: up to 1 s more
        records.append(_stall_fault(rig))
        records.append(_wall_clock_jump(rig))
    if include_tcp:
        with Rig(RigOptions(**{**o.__dict__, "transport": "tcp"})) as rig:
            records.append(_tcp_reset_once(rig))
            ap = rig.autopilot

            def cut() -> None:
                ap.cut_link("companion")
                reset_companion_tcp(ap)

            records.append(run_one(rig, "autopilot link: TCP reset, then silence",
                                   "heartbeat_lost", "hold", cut,
                                   lambda: ap.restore_link("companion"),
                                   detect_timeout_s=o.link_timeout_s + 4.0,
                                   move_s=link_move_s, link_cut=True))
    return records


def _gcs_loss(rig: Rig, move_s: float) -> FaultRecord:
    """The commanding GCS falls silent during its motion: the service holds the arm."""
    rec = FaultRecord("GCS heartbeat loss while in control", "gcs_lost", "hold")
    rig.wait_ready(10.0)
    rig.wait(lambda: not rig.motion_active(), 5.0)
    if why := rig.start_motion(60.0, move_s):
        rec.notes.append(why)
    t0 = time.monotonic()
    rig.gcs.heartbeats = False
    timeout = rig.options.link_timeout_s + 4.0
    if rig.wait(lambda: bool(rig.events_since(t0, "gcs_hold")), timeout) is None:
        rec.notes.append(f"no 'GCS link lost: holding the arm' within {timeout} s")
        rig.gcs.heartbeats = True
        return rec
    rec.raised = True
    t_lost = rig.events_since(t0, "gcs_hold")[0].t_s
    rec.detect_s = t_lost - t0
    if rig.wait(lambda: rig.in_safe_state("hold"), 2.0) is not None:
        rec.to_safe_s = max(0.0, time.monotonic() - t_lost)
        _check_goals_still(rig, rec)
    else:
        rec.notes.append("safe state hold not reached")
    t1 = time.monotonic()
    rig.gcs.heartbeats = True
    bridge = rig.service.bridge
    assert bridge is not None
    back = rig.wait(lambda: bridge.status().gcs_up, 5.0)
    rec.recovery_s = None if back is None else time.monotonic() - t1
    rec.recovered = _moves_again(rig, rec.notes)
    rec.logged = rig.wait(lambda: rig.statustext_seen(t0, "GCS link lost: holding"),
                          STATUSTEXT_WAIT_S) is not None
    if not rec.logged:
        rec.notes.append("no 'GCS link lost: holding the arm' STATUSTEXT at the GCS")
    rig.wait(lambda: not rig.motion_active(), 3.0)
    return rec


def _stall_fault(rig: Rig) -> FaultRecord:
    """After the freeze either the IMU failsafe is raised (the supervisor looked first) or the
    IMU loop read fresh samples first and nothing is raised — both are races of the threads
    waking up; what must hold is that the service recovers without a restart."""
    rec = run_one(rig, "clock jump: process frozen 1.5 s (monotonic jumps)", "imu_stale",
                  "hold", lambda: _stall(1.5), lambda: None, detect_timeout_s=2.0)
    if not rec.raised:
        rec.notes = ["no failsafe: the IMU loop read fresh samples first after the freeze"]
        rec.recovered = _moves_again(rig, rec.notes)
        rec.logged = True  # nothing was raised, nothing to log
        rec.detect_s = rec.to_safe_s = None
    return rec


def _wall_clock_jump(rig: Rig) -> FaultRecord:
    """time.time() jumps by ±1 h (NTP/GPS time set): nothing may react (timeouts use the
    monotonic clock)."""
    rec = FaultRecord("clock jump: wall clock ±1 h", "none", "none")
    rig.wait_ready(10.0)
    real = time.time
    t0 = time.monotonic()
    try:
        for offset in (3600.0, -3600.0):
            time.time = lambda offset=offset: real() + offset  # type: ignore[misc]
            rig.wait(lambda: not rig.motion_active(), 3.0)
            t = rig.move(*BACK)
            ack = rig.ack_after(t, SET_CONFIGURATION, 3.0)
            time.sleep(1.0)
            if ack is None or ack.result not in RUNS:
                rec.notes.append(f"command not run with the wall clock {offset:+.0f} s: "
                                 f"{None if ack is None else ack.result}")
    finally:
        time.time = real  # type: ignore[misc]
    raised = rig.events_since(t0, "raised")
    rec.raised = bool(raised)
    if raised:
        rec.notes.append(f"failsafe raised by a wall-clock jump: {[e.text for e in raised]}")
    rec.recovered = not rec.notes
    rec.logged = True
    rec.detect_s = rec.to_safe_s = 0.0
    return rec


def _tcp_reset_once(rig: Rig) -> FaultRecord:
    """One RST on the autopilot's TCP link: the service's bridge reconnects at once; the
    heartbeat gap stays under the timeout, so no failsafe (and none is wanted)."""
    rec = FaultRecord("autopilot link: one TCP reset", "none", "reconnect")
    rig.wait_ready(10.0)
    bridge = rig.service.bridge
    assert bridge is not None
    reconnects = bridge.status().counters.get("reconnects", 0)
    t0 = time.monotonic()
    reset_companion_tcp(rig.autopilot)
    back = rig.wait(lambda: bridge.status().counters.get("reconnects", 0) > reconnects, 5.0)
    hb = rig.wait(lambda: any((msg.get_srcSystem(), msg.get_srcComponent()) == (1, 191)
                              for _t, msg in rig.gcs.messages("HEARTBEAT", t0 + (back or 0.0))),
                  5.0)
    rec.recovery_s = back
    rec.recovered = back is not None and hb is not None
    if not rec.recovered:
        rec.notes.append(f"no reconnect ({back}) or no heartbeat after it ({hb})")
    time.sleep(rig.options.link_timeout_s)
    raised = rig.events_since(t0, "raised")
    rec.raised = any(e.text == "heartbeat_lost" for e in raised)  # what a reset could cause
    if raised:
        rec.notes.append(f"failsafe raised after one reset: {[e.text for e in raised]}")
    rec.detect_s = rec.to_safe_s = 0.0
    rec.logged = bridge.status().counters.get("reconnects", 0) > reconnects
    if not rec.logged:
        rec.notes.append("the bridge did not count the reconnect")
    return rec


@dataclass
class CorruptionRecord:
    fraction: float
    seconds: float
    bytes_corrupted: int
    samples: int  # IMU samples the service logged meanwhile
    samples_per_s: float
    bad_samples: int  # non-unit or non-finite in the service's sample log: must be 0
    wrong_samples: int  # passed the RVC 8-bit checksum but are not the true orientation
    failsafes: list[str] = field(default_factory=list)
    controller_ok: bool = True


def _angle_deg(q: tuple[float, ...], r: tuple[float, ...]) -> float:
    dot = abs(sum(a * b for a, b in zip(q, r, strict=True)))
    return math.degrees(2.0 * math.acos(min(1.0, dot)))


def _logged_quaternions(rig: Rig) -> list[tuple[float, tuple[float, ...]]]:
    """(t_s, q_world_imu) of every row of the service's sample log so far (``t_s``: the IMU
    sample's host time, ``time.monotonic()``)."""
    rows: list[tuple[float, tuple[float, ...]]] = []
    for path in sorted(rig.log_dir.glob("*samples*.csv")):
        with path.open(newline="") as f:
            for row in csv.DictReader(f):
                try:
                    q = tuple(float(row[f"q_world_imu_{c}"]) for c in "wxyz")
                    rows.append((float(row["t_s"]), q))
                except (KeyError, TypeError, ValueError):
                    continue
    return rows


def run_imu_corruption(fractions: tuple[float, ...] = (0.01, 0.05, 0.10),
                       seconds: float = 3.0, options: RigOptions | None = None
                       ) -> list[CorruptionRecord]:
    """Corrupt a fraction of the IMU emulator's bytes while the arm holds still; what the
    service read is what it logged (its sample log: one row per IMU sample it used)."""
    out: list[CorruptionRecord] = []
    windows: list[tuple[float, float]] = []  # monotonic start, end (the log's t_s)
    with Rig(options) as rig:
        imu = rig.imu_emulator
        rig.wait_ready(10.0)
        for p in fractions:
            rig.wait(rig.failsafe_idle, 5.0)
            t0 = time.monotonic()
            c0 = imu.bytes_corrupted
            imu.faults = FaultModel(corrupt_byte_fraction=p)
            time.sleep(seconds)
            imu.faults = FaultModel()
            dt = time.monotonic() - t0
            windows.append((t0, time.monotonic()))
            try:
                ok = rig.controller.snapshot().mode.value in ("hold", "moving")
            except DriveFaultError:  # a failed record, not a crash
                ok = False
            out.append(CorruptionRecord(p, dt, imu.bytes_corrupted - c0, 0, 0.0, 0, 0,
                                        [e.text for e in rig.events_since(t0, "raised")], ok))
            time.sleep(0.8)
        time.sleep(1.0)  # the log writer writes its last batch
        rig.stop()  # flushes the logs
        logged = _logged_quaternions(rig)
    ref = next((q for t, q in logged if t < windows[0][0]), None) if windows else None
    for rec, (s0, s1) in zip(out, windows, strict=True):
        qs = [q for t, q in logged if s0 <= t <= s1]
        rec.samples = len(qs)
        rec.samples_per_s = len(qs) / max(1e-9, s1 - s0)
        for q in qs:
            norm = math.sqrt(sum(c * c for c in q))
            if not all(math.isfinite(c) for c in q) or abs(norm - 1.0) > 1e-6:
                rec.bad_samples += 1
            elif ref is not None and _angle_deg(q, ref) > 1.0:
                rec.wrong_samples += 1
    return out


def summarize(records: list[FaultRecord]) -> list[dict[str, Any]]:
    def ms(x: float | None) -> str:
        return "—" if x is None else f"{x * 1000:.0f}"

    rows = []
    for r in records:
        rows.append({"fault": r.name, "cause": r.cause, "action": r.expected_action,
                     "raised": r.raised, "detect_ms": ms(r.detect_s),
                     "to_safe_ms": ms(r.to_safe_s), "recovery_ms": ms(r.recovery_s),
                     "recovered": r.recovered, "logged": r.logged, "notes": "; ".join(r.notes)})
    return rows


def worst_to_safe_s(records: list[FaultRecord]) -> float:
    vals = [r.to_safe_s for r in records if r.to_safe_s is not None]
    return max(vals) if vals else math.nan
