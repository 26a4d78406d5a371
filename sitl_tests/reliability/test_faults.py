"""Faults injected at the real service's hardware edges and links (the emulated servos and IMU
behind its drivers, the mocked autopilot, the GCS): each reaches the service's safe action,
recovers without a restart, and leaves its raise and clear in the service's log and on the
link."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import pytest

from arm.controller import ArmController
from arm.dynamixel import control_table as ct
from arm.servo_bus import BusConfig, DynamixelBus
from arm.servo_emulator import ServoEmulator
from arm.tendon_mapping import TendonMapping
from sitl_tests.reliability import faults
from sitl_tests.reliability.rig import FaultRecord, RigOptions

STALL = "clock jump: process frozen 1.5 s (monotonic jumps)"


@pytest.fixture(scope="module")
def records() -> Iterator[dict[str, FaultRecord]]:
    yield {r.name: r for r in faults.run_fault_campaign(RigOptions.for_tests())}


FAULTS = [
    "IMU port vanishes and returns",
    "servo 2 no reply (unplugged)",
    "servo 3 CRC errors",
    "servo 1 overload (shutdown), power-cycled",
    "servo 4 overheating (shutdown), cooled, power-cycled",
    "autopilot link: UDP silence",
    "autopilot link: TCP reset, then silence",
    "GCS heartbeat loss while in control",
]
@pytest.mark.parametrize("name", FAULTS)
def test_fault_reaches_its_safe_state(records: dict[str, FaultRecord], name: str) -> None:
    r = records[name]
    assert r.raised, r.notes
    assert r.to_safe_s is not None, r.notes


@pytest.mark.parametrize("name", [*FAULTS, STALL])
def test_fault_recovers_without_restart(records: dict[str, FaultRecord], name: str) -> None:
    r = records[name]
    assert r.recovered, r.notes


@pytest.mark.parametrize("name", [*FAULTS, STALL])
def test_fault_is_in_the_event_log_and_on_the_link(records: dict[str, FaultRecord],
                                                    name: str) -> None:
    assert records[name].logged, records[name].notes


def test_after_a_stall_hold_keeps_the_goals_where_they_were() -> None:
    """Deterministic form of the stall: the controller on its own clock, a 1.5 s jump during a
    motion, the failsafe's hold() before the next tick; then the goals must stay put."""
    ids = (1, 2, 3, 4)
    emu = ServoEmulator(ids, 1_000_000)
    bus = DynamixelBus(BusConfig(port=emu.start(), ids=ids, latency_timer_ms=8.0))
    t = [0.0]
    ctrl = ArmController(bus, TendonMapping(ids=ids), rate_hz=100.0, clock=lambda: t[0])
    try:
        ctrl.open()
        ctrl.set_configuration(math.radians(40.0), 0.0, 3.0)
        for _ in range(20):
            t[0] += 0.01
            ctrl.tick(t[0])
        t[0] += 1.5  # the process was frozen
        ctrl.hold()  # the failsafe acts before the controller's next tick
        time.sleep(0.02)
        at_hold = {i: emu.register(i, ct.GOAL_POSITION) for i in ids}
        for _ in range(30):
            t[0] += 0.01
            ctrl.tick(t[0])
        time.sleep(0.02)
        after = {i: emu.register(i, ct.GOAL_POSITION) for i in ids}
        drift = max(abs(after[i] - at_hold[i]) for i in ids)
        assert drift <= 1, f"goals moved {drift} ticks after hold()"
    finally:
        bus.close()
        emu.stop()


def test_a_single_tcp_reset_reconnects_without_a_failsafe(
        records: dict[str, FaultRecord]) -> None:
    r = records["autopilot link: one TCP reset"]
    assert r.recovered and not r.raised, r.notes


def test_a_wall_clock_jump_changes_nothing(records: dict[str, FaultRecord]) -> None:
    r = records["clock jump: wall clock ±1 h"]
    assert not r.raised and r.recovered, r.notes


def test_imu_corruption_yields_no_bad_sample_and_no_failsafe() -> None:
    for rec in faults.run_imu_corruption((0.01, 0.10), seconds=1.5,
                                         options=RigOptions.for_tests()):
        assert rec.bytes_corrupted > 0
        assert rec.bad_samples == 0
        # frames between the corrupted ones still reach the service (a count, not a rate: a
        # starved emulator writes few frames; the rate is a figure of the report)
        assert rec.samples > 0, rec
        assert rec.failsafes == [], rec
        assert rec.controller_ok
