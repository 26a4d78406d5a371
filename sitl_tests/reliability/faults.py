"""Fault campaign on the component-level rig (:mod:`sitl_tests.reliability.rig`).

Each fault is injected while the arm is moving; we measure the time from injection to the
failsafe being raised (this includes the configured timeout: link 1 s, IMU 0.5 s in the rig),
from raising to the safe state confirmed on the hardware side (torque off in the emulated
servos for limp; controller holding for hold), the recovery without restart once the fault is
removed (failsafe cleared, then a GCS command moves the arm again), and that the raise and the
clear are in the event log and reached the autopilot link as STATUSTEXT.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from arm.dynamixel import control_table as ct
from estimation.imu.emulator import FaultModel
from sitl_tests.reliability.rig import FaultRecord, Rig, RigOptions

MOVE = (31010, 40.0, 0.0, 3.0)  # ARM_SET_CONFIGURATION: the motion a fault interrupts
BACK = (31010, 5.0, 90.0, 1.0)  # the command that proves recovery


def _start_motion(rig: Rig) -> bool:
    executed = rig.commands_executed
    rig.gcs_command(*MOVE)
    return rig.wait(lambda: rig.commands_executed > executed
                    and rig.controller.snapshot().motion_active, 2.0) is not None


def _statustext_seen(rig: Rig, since_s: float, needle: str) -> bool:
    return any(needle in str(msg.text) for _t, msg in rig.autopilot.messages("STATUSTEXT",
                                                                              since_s))


def run_one(rig: Rig, name: str, cause: str, action: str, inject: Callable[[], None],
            remove: Callable[[], None], recover: Callable[[], None] | None = None,
            detect_timeout_s: float = 5.0) -> FaultRecord:
    rec = FaultRecord(name, cause, action)
    if not rig.wait_ready(8.0):
        rec.notes.append(f"rig not ready before the fault: {rig.failsafe.describe()}")
    if not _start_motion(rig):
        rec.notes.append("no motion running before the fault")
    t_inject = time.monotonic()
    inject()
    raised_at: list[float] = []

    def raised() -> bool:
        evs = [e for e in rig.events_since(t_inject, "raised") if e.text == cause]
        if evs:
            raised_at.append(evs[0].t_s)
        return bool(evs)

    if rig.wait(raised, detect_timeout_s) is None:
        rec.notes.append(f"no {cause} failsafe within {detect_timeout_s} s")
        remove()
        return rec
    rec.raised = True
    t_raised = raised_at[0]
    rec.detect_s = t_raised - t_inject
    if rig.wait(lambda: rig.in_safe_state(action), 2.0) is not None:
        rec.to_safe_s = max(0.0, time.monotonic() - t_raised)
    else:
        rec.notes.append(f"safe state {action} not reached")
    time.sleep(0.05)  # the tick in flight may still write its last step
    goals = {i: rig.emulator.register(i, ct.GOAL_POSITION) for i in rig.emulator.servos}
    time.sleep(0.1)
    if action == "hold" and goals != {i: rig.emulator.register(i, ct.GOAL_POSITION)
                                      for i in rig.emulator.servos}:
        drift = 0
        for _ in range(50):
            now_goals = {i: rig.emulator.register(i, ct.GOAL_POSITION) for i in goals}
            drift = max(drift, *(abs(now_goals[i] - goals[i]) for i in goals))
            time.sleep(0.01)
        mm = drift * rig.mapping.metres_per_tick * 1000.0
        rec.notes.append(f"goal positions still changing while holding: a tendon goal moved "
                         f"{drift} ticks ({mm:.1f} mm) more after the hold")
        rec.to_safe_s = None
    time.sleep(0.05)
    t_remove = time.monotonic()
    remove()
    if recover is not None:
        recover()
    cleared = rig.wait(lambda: any(e.text == cause
                                   for e in rig.events_since(t_inject, "cleared")), 8.0)
    if cleared is None:
        rec.notes.append(f"{cause} never cleared: {rig.failsafe.describe()}")
        return rec
    rec.recovery_s = time.monotonic() - t_remove
    rig.wait(lambda: rig.failsafe.action is None, 5.0)
    executed = rig.commands_executed
    rig.gcs_command(*BACK)
    moved = rig.wait(lambda: rig.commands_executed > executed
                     and rig.controller.snapshot().motion_active, 3.0)
    rec.recovered = moved is not None
    if not rec.recovered:
        acks = [(msg.command, msg.result) for _t, msg in rig.autopilot.messages("COMMAND_ACK",
                                                                              t_remove)]
        rec.notes.append(f"a new command did not move the arm after recovery (ACKs {acks}; "
                         f"failsafe: {rig.failsafe.describe()}; events: "
                         f"{[(e.kind, e.text) for e in rig.events_since(t_inject)][-8:]})")
    time.sleep(0.3)  # let the STATUSTEXT queue drain
    in_log = bool([e for e in rig.events_since(t_inject, "raised") if e.text == cause]) and \
        bool([e for e in rig.events_since(t_inject, "cleared") if e.text == cause])
    rec.logged = in_log and rig.wait(
        lambda: _statustext_seen(rig, t_inject, f"Failsafe {cause}")
        and _statustext_seen(rig, t_inject, f"Failsafe {cause} cleared"), 3.0) is not None
    if not rec.logged:
        rec.notes.append("raise/clear missing from the event log or the STATUSTEXT stream")
    rig.wait(lambda: not rig.controller.snapshot().motion_active, 3.0)
    return rec


def _servo_faults(rig: Rig) -> list[FaultRecord]:
    emu = rig.emulator
    out = [
        run_one(rig, "servo 2 no reply (unplugged)", "servo_fault", "limp",
                lambda: emu.inject_no_reply(2, True), lambda: emu.inject_no_reply(2, False)),
        run_one(rig, "servo 3 CRC errors", "servo_fault", "limp",
                lambda: emu.inject_corrupt_crc(3, True), lambda: emu.inject_corrupt_crc(3, False)),
        run_one(rig, "servo 1 overload (shutdown)", "servo_fault", "limp",
                lambda: emu.inject_hardware_error(1, ct.HW_ERROR_OVERLOAD), lambda: None,
                recover=lambda: rig.controller.reboot_servo(1)),
        run_one(rig, "servo 4 overheating (shutdown)", "servo_fault", "limp",
                lambda: emu.set_temperature(4, 80.0),
                lambda: emu.set_temperature(4, 40.0),
                recover=lambda: (time.sleep(0.05), rig.controller.reboot_servo(4))),
    ]
    return out


def _stall(seconds: float) -> None:
    """Freeze every thread of this process (the GIL is not handed over) for ``seconds``: what
    a SIGSTOP/SIGCONT or a VM pause looks like from inside — the monotonic clock jumps."""
    old = sys.getswitchinterval()
    sys.setswitchinterval(seconds + 1.0)
    try:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            pass
    finally:
        sys.setswitchinterval(old)


def run_fault_campaign(include_tcp: bool = True, imu_stale_s: float = RigOptions.imu_stale_s
                       ) -> list[FaultRecord]:
    records: list[FaultRecord] = []
    with Rig(RigOptions(transport="udp", imu_stale_s=imu_stale_s)) as rig:
        rig.wait_ready(8.0)
        imu = rig.imu_emulator
        assert imu is not None
        records.append(run_one(rig, "IMU port vanishes and returns", "imu_stale", "hold",
                               imu.vanish, imu.restore))
        records.extend(_servo_faults(rig))
        ap = rig.autopilot

        def silence() -> None:
            ap.silent = True

        def speak() -> None:
            ap.silent = False

        records.append(run_one(rig, "autopilot link: UDP silence", "heartbeat_lost", "hold",
                               silence, speak))
        records.append(_gcs_loss(rig))
        records.append(_stall_fault(rig))
        records.append(_wall_clock_jump(rig))
    if include_tcp:
        with Rig(RigOptions(transport="tcp", imu_stale_s=imu_stale_s)) as rig:
            rig.wait_ready(8.0)
            records.append(_tcp_reset_once(rig))
            ap = rig.autopilot

            def cut() -> None:
                ap.accepting = False
                ap.reset_tcp()

            def restore() -> None:
                ap.accepting = True

            records.append(run_one(rig, "autopilot link: TCP reset, down 2 s", "heartbeat_lost",
                                   "hold", cut, restore))
    return records


def _gcs_loss(rig: Rig) -> FaultRecord:
    rec = FaultRecord("GCS heartbeat loss while in control", "gcs_lost", "hold")
    rig.wait_ready(5.0)
    _start_motion(rig)
    ap = rig.autopilot
    t0 = time.monotonic()
    ap.gcs_heartbeats = False
    got = rig.wait(lambda: bool([e for e in rig.events_since(t0, "link_lost") if e.text == "GCS"]),
                   5.0)
    if got is None:
        rec.notes.append("GCS loss not detected")
        ap.gcs_heartbeats = True
        return rec
    rec.raised = True
    t_lost = rig.events_since(t0, "link_lost")[0].t_s
    rec.detect_s = t_lost - t0
    if rig.wait(lambda: rig.in_safe_state("hold"), 2.0) is not None:
        rec.to_safe_s = max(0.0, time.monotonic() - t_lost)
    t1 = time.monotonic()
    ap.gcs_heartbeats = True
    back = rig.wait(lambda: bool([e for e in rig.events_since(t1, "link_restored")
                                  if e.text == "GCS"]), 5.0)
    rec.recovery_s = back
    executed = rig.commands_executed
    rig.gcs_command(*BACK)
    rec.recovered = rig.wait(lambda: rig.commands_executed > executed, 3.0) is not None
    time.sleep(0.3)
    rec.logged = _statustext_seen(rig, t0, "link lost: gcs")
    if not rec.logged:
        rec.notes.append("no 'link lost: gcs' STATUSTEXT")
    rig.wait(lambda: not rig.controller.snapshot().motion_active, 3.0)
    return rec


def _stall_fault(rig: Rig) -> FaultRecord:
    """After the freeze either the IMU failsafe is raised (the supervisor looked first) or the
    IMU thread delivered fresh samples first and nothing is raised — both are races of the
    threads waking up; what must hold is that the parts recover without a restart."""
    rec = run_one(rig, "clock jump: process frozen 1.5 s (monotonic jumps)", "imu_stale",
                  "hold", lambda: _stall(1.5), lambda: None, detect_timeout_s=2.0)
    if not rec.raised:
        rec.notes = ["no failsafe: the IMU thread woke first after the freeze"]
        executed = rig.commands_executed
        rig.gcs_command(*BACK)
        rec.recovered = rig.wait(lambda: rig.commands_executed > executed, 3.0) is not None
        rec.logged = True  # nothing was raised, nothing to log
        rec.detect_s = rec.to_safe_s = None
    return rec


def _wall_clock_jump(rig: Rig) -> FaultRecord:
    """time.time() jumps by ±1 h (NTP/GPS time set): nothing may react (timeouts use the
    monotonic clock)."""
    rec = FaultRecord("clock jump: wall clock ±1 h", "none", "none")
    rig.wait_ready(5.0)
    real = time.time
    t0 = time.monotonic()
    try:
        for offset in (3600.0, -3600.0):
            time.time = lambda offset=offset: real() + offset  # type: ignore[misc]
            executed = rig.commands_executed
            rig.gcs_command(*BACK)
            ok = rig.wait(lambda n=executed: rig.commands_executed > n, 2.0) is not None
            time.sleep(1.0)
            if not ok:
                rec.notes.append(f"command not executed with the wall clock {offset:+.0f} s")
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
    """One RST on the autopilot's TCP link: the bridge reconnects at once; the heartbeat gap
    stays under the timeout, so no failsafe (and none is wanted)."""
    rec = FaultRecord("autopilot link: one TCP reset", "none", "reconnect")
    ap = rig.autopilot
    accepts = ap.tcp_accepts
    t0 = time.monotonic()
    ap.reset_tcp()
    back = rig.wait(lambda: ap.tcp_accepts > accepts, 3.0)
    hb = rig.wait(lambda: bool(ap.messages("HEARTBEAT", t0 + (back or 0.0))), 3.0)
    rec.recovery_s = None if back is None else back
    rec.recovered = back is not None and hb is not None
    time.sleep(1.5)
    raised = rig.events_since(t0, "raised")
    rec.raised = bool(raised)
    if raised:
        rec.notes.append(f"failsafe raised by one reset: {[e.text for e in raised]}")
    rec.detect_s = rec.to_safe_s = 0.0
    rec.logged = rig.bridge.status().counters.get("reconnects", 0) >= 1
    if not rec.logged:
        rec.notes.append("the bridge did not count the reconnect")
    return rec


@dataclass
class CorruptionRecord:
    fraction: float
    seconds: float
    bytes_corrupted: int
    samples_per_s: float
    bad_samples: int  # non-unit or non-finite: must be 0
    wrong_samples: int  # passed the RVC 8-bit checksum but are not the true orientation
    failsafes: list[str] = field(default_factory=list)
    controller_ok: bool = True


def run_imu_corruption(fractions: tuple[float, ...] = (0.01, 0.05, 0.10),
                       seconds: float = 3.0, imu_stale_s: float = RigOptions.imu_stale_s
                       ) -> list[CorruptionRecord]:
    out: list[CorruptionRecord] = []
    with Rig(RigOptions(transport="udp", imu_stale_s=imu_stale_s)) as rig:
        rig.wait_ready(8.0)
        imu = rig.imu_emulator
        assert imu is not None
        for p in fractions:
            rig.wait(lambda: rig.failsafe.action is None, 5.0)
            t0 = time.monotonic()
            n0, bad0, wrong0 = rig.imu_samples, rig.imu_bad_samples, rig.imu_wrong_samples
            c0 = imu.bytes_corrupted
            imu.faults = FaultModel(corrupt_byte_fraction=p)
            time.sleep(seconds)
            imu.faults = FaultModel()
            dt = time.monotonic() - t0
            out.append(CorruptionRecord(
                p, dt, imu.bytes_corrupted - c0, (rig.imu_samples - n0) / dt,
                rig.imu_bad_samples - bad0, rig.imu_wrong_samples - wrong0,
                [e.text for e in rig.events_since(t0, "raised")],
                rig.controller.snapshot().mode.value in ("hold", "moving")))
            time.sleep(0.8)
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
