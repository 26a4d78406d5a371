"""The emulator answers the real dynamixel_sdk like XL430-W250 servos would."""

from __future__ import annotations

import random
import time

import dynamixel_sdk as sdk
import pytest
from servo_rig import IDS, TEST_LATENCY_MS

from arm.dynamixel import control_table as ct
from arm.dynamixel import protocol as proto
from arm.servo_bus import SelectPortHandler
from arm.servo_emulator import EmulatedServo, LoadFeedback, ServoEmulator, start_emulated_bus
from testsupport.wait import wait_until


@pytest.fixture
def port(emulator: ServoEmulator):  # type: ignore[no-untyped-def]
    handler = SelectPortHandler(emulator.port_path, latency_timer_ms=TEST_LATENCY_MS)
    handler.baudrate = 1_000_000
    assert handler.openPort()
    yield handler
    handler.closePort()


@pytest.fixture
def ph():  # type: ignore[no-untyped-def]
    return sdk.PacketHandler(2.0)


def test_every_servo_answers_ping_with_the_xl430_model_number(port, ph) -> None:  # type: ignore[no-untyped-def]
    for servo_id in IDS:
        assert ph.ping(port, servo_id) == (ct.XL430_W250_MODEL_NUMBER, sdk.COMM_SUCCESS, 0)


def test_an_absent_id_times_out(port, ph) -> None:  # type: ignore[no-untyped-def]
    assert ph.ping(port, 9)[1] == sdk.COMM_RX_TIMEOUT


def test_broadcast_ping_finds_all_servos(port, ph) -> None:  # type: ignore[no-untyped-def]
    found, result = ph.broadcastPing(port)
    assert result == sdk.COMM_SUCCESS
    assert sorted(found) == list(IDS)


def test_eeprom_is_writable_only_with_torque_off(port, ph) -> None:  # type: ignore[no-untyped-def]
    assert ph.write1ByteTxRx(port, 1, ct.OPERATING_MODE.address, 4) == (sdk.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, ct.TORQUE_ENABLE.address, 1) == (sdk.COMM_SUCCESS, 0)
    result, error = ph.write1ByteTxRx(port, 1, ct.OPERATING_MODE.address, 3)
    assert result == sdk.COMM_SUCCESS and error == proto.ERROR_ACCESS


def test_read_only_items_reject_writes(port, ph) -> None:  # type: ignore[no-untyped-def]
    _, error = ph.write4ByteTxRx(port, 1, ct.PRESENT_POSITION.address, 5)
    assert error == proto.ERROR_ACCESS


def test_out_of_range_values_are_rejected(port, ph) -> None:  # type: ignore[no-untyped-def]
    _, error = ph.write1ByteTxRx(port, 1, ct.OPERATING_MODE.address, 7)
    assert error == proto.ERROR_DATA_RANGE


def test_changing_the_operating_mode_resets_the_profile(port, ph, emulator) -> None:  # type: ignore[no-untyped-def]
    ph.write4ByteTxRx(port, 2, ct.PROFILE_VELOCITY.address, 100)
    ph.write1ByteTxRx(port, 2, ct.OPERATING_MODE.address, 4)
    assert emulator.register(2, ct.PROFILE_VELOCITY) == 0


def test_goal_outside_position_mode_limits_is_a_data_limit_error(port, ph) -> None:  # type: ignore[no-untyped-def]
    _, error = ph.write4ByteTxRx(port, 1, ct.GOAL_POSITION.address, 5000)
    assert error == proto.ERROR_DATA_LIMIT


def test_stuffed_instruction_parameters_are_understood(port, ph) -> None:  # type: ignore[no-untyped-def]
    # 0x00FDFFFF encodes as FF FF FD 00: the SDK stuffs it, the emulator must unstuff it
    ph.write1ByteTxRx(port, 1, ct.OPERATING_MODE.address, 4)
    _, error = ph.write4ByteTxRx(port, 1, ct.GOAL_POSITION.address, 0x00FDFFFF)
    assert error == proto.ERROR_DATA_LIMIT  # parsed (value beyond ±1048575), not a CRC error


def test_stuffed_status_parameters_reach_the_sdk_intact() -> None:
    # Present Position -131073 = FF FF FD FF little-endian: the status packet must be stuffed
    emu = ServoEmulator([1], 1_000_000, initial_positions_ticks={1: -131073})
    emu.start()
    port = SelectPortHandler(emu.port_path, latency_timer_ms=TEST_LATENCY_MS)
    try:
        assert port.openPort()
        ph = sdk.PacketHandler(2.0)
        value, result, error = ph.read4ByteTxRx(port, 1, ct.PRESENT_POSITION.address)
        assert (result, error) == (sdk.COMM_SUCCESS, 0)
        assert value == (-131073) & 0xFFFFFFFF
    finally:
        port.closePort()
        emu.stop()


def test_motion_follows_the_profile_velocity(port, ph, emulator) -> None:  # type: ignore[no-untyped-def]
    ph.write1ByteTxRx(port, 1, ct.OPERATING_MODE.address, 4)
    ph.write4ByteTxRx(port, 1, ct.PROFILE_VELOCITY.address, 131)  # 30 rpm = 2048 ticks/s
    ph.write1ByteTxRx(port, 1, ct.TORQUE_ENABLE.address, 1)
    ph.write4ByteTxRx(port, 1, ct.GOAL_POSITION.address, 2048 + 4096)
    time.sleep(0.5)
    moved = emulator.present_positions_ticks()[1] - 2048
    assert 700 < moved < 1400  # ≈1024 ticks in 0.5 s
    assert ph.read1ByteTxRx(port, 1, ct.MOVING.address)[0] == 1


def test_sync_write_and_sync_read_reach_every_servo(port, ph, emulator) -> None:  # type: ignore[no-untyped-def]
    writer = sdk.GroupSyncWrite(port, ph, ct.LED.address, 1)
    for servo_id in IDS:
        writer.addParam(servo_id, [1])
    assert writer.txPacket() == sdk.COMM_SUCCESS
    wait_until(lambda: all(emulator.register(i, ct.LED) == 1 for i in IDS), 3.0,
               "every LED on")
    reader = sdk.GroupSyncRead(port, ph, ct.PRESENT_POSITION.address, 4)
    for servo_id in IDS:
        reader.addParam(servo_id)
    assert reader.txRxPacket() == sdk.COMM_SUCCESS
    assert [reader.getData(i, ct.PRESENT_POSITION.address, 4) for i in IDS] == [2048] * 4


def test_bulk_write_and_bulk_read_reach_every_servo(port, ph, emulator) -> None:  # type: ignore[no-untyped-def]
    writer = sdk.GroupBulkWrite(port, ph)
    writer.addParam(1, ct.LED.address, 1, [1])
    writer.addParam(2, ct.PROFILE_VELOCITY.address, 4, [50, 0, 0, 0])
    assert writer.txPacket() == sdk.COMM_SUCCESS
    wait_until(lambda: emulator.register(2, ct.PROFILE_VELOCITY) == 50, 3.0,
               "servo 2's profile velocity written")
    reader = sdk.GroupBulkRead(port, ph)
    reader.addParam(1, ct.LED.address, 1)
    reader.addParam(2, ct.PROFILE_VELOCITY.address, 4)
    assert reader.txRxPacket() == sdk.COMM_SUCCESS
    assert reader.getData(1, ct.LED.address, 1) == 1
    assert reader.getData(2, ct.PROFILE_VELOCITY.address, 4) == 50


def test_indirect_data_reads_the_mapped_addresses(port, ph) -> None:  # type: ignore[no-untyped-def]
    for slot, address in enumerate(ct.fast_block_indirect_addresses()):
        ph.write2ByteTxRx(port, 1, 168 + 2 * slot, address)
    data, result, _ = ph.readTxRx(port, 1, 224, ct.FAST_BLOCK_SIZE)
    assert result == sdk.COMM_SUCCESS
    assert ct.decode_fast_block(bytes(data)) == (ct.FAST_BLOCK_SENTINEL, 0, 0, 0, 2048)


def test_a_restarted_servo_has_lost_its_indirect_addresses(port, ph, emulator) -> None:  # type: ignore[no-untyped-def]
    """What the driver's brown-out check relies on: the Indirect Addresses are RAM, so after a
    restart the block reads its own Indirect Data bytes, and the sentinel is 0."""
    for slot, address in enumerate(ct.fast_block_indirect_addresses()):
        ph.write2ByteTxRx(port, 1, 168 + 2 * slot, address)
    emulator.power_cycle(1)
    def block() -> bytes | None:  # deaf while it boots
        data, result, _ = ph.readTxRx(port, 1, 224, ct.FAST_BLOCK_SIZE)
        return bytes(data) if result == sdk.COMM_SUCCESS else None

    data = wait_until(block, 5.0, "servo 1's block read after its restart", poll_s=0.0)
    assert data is not None
    assert ct.decode_fast_block(data)[0] != ct.FAST_BLOCK_SENTINEL


def test_hardware_error_sets_the_alert_bit_and_shuts_down(port, ph, emulator) -> None:  # type: ignore[no-untyped-def]
    ph.write1ByteTxRx(port, 3, ct.TORQUE_ENABLE.address, 1)
    emulator.inject_hardware_error(3, ct.HW_ERROR_OVERLOAD)
    _, _, error = ph.ping(port, 3)
    assert error & proto.ERROR_ALERT
    assert emulator.torque_enabled()[3] is False
    assert ph.read1ByteTxRx(port, 3, ct.HARDWARE_ERROR_STATUS.address)[0] == ct.HW_ERROR_OVERLOAD


def test_reboot_clears_the_error_and_the_multi_turn_count(port, ph, emulator) -> None:  # type: ignore[no-untyped-def]
    emulator.servos[2].position_ticks = 3 * 4096 + 100
    emulator.inject_hardware_error(2, ct.HW_ERROR_OVERHEATING)
    assert ph.reboot(port, 2) == (sdk.COMM_SUCCESS, proto.ERROR_ALERT)
    assert ph.ping(port, 2)[1] == sdk.COMM_RX_TIMEOUT  # still booting
    wait_until(lambda: ph.ping(port, 2)[1] == sdk.COMM_SUCCESS, 1.0, "servo 2 answering a ping")
    assert ph.read1ByteTxRx(port, 2, ct.HARDWARE_ERROR_STATUS.address)[0] == 0
    assert ph.read4ByteTxRx(port, 2, ct.PRESENT_POSITION.address)[0] == 100


def test_factory_reset_restores_defaults_keeping_id_and_baud(port, ph, emulator) -> None:  # type: ignore[no-untyped-def]
    ph.write1ByteTxRx(port, 4, ct.RETURN_DELAY_TIME.address, 0)
    assert ph.factoryReset(port, 4, 0x02)[0] == sdk.COMM_SUCCESS
    wait_until(lambda: ph.ping(port, 4)[1] == sdk.COMM_SUCCESS, 1.0, "servo 4 answering a ping")
    assert emulator.register(4, ct.RETURN_DELAY_TIME) == 250
    assert emulator.register(4, ct.ID) == 4


def test_full_factory_reset_returns_to_57600_baud(port, ph, emulator) -> None:  # type: ignore[no-untyped-def]
    assert ph.factoryReset(port, 4, 0x01)[0] == sdk.COMM_SUCCESS
    time.sleep(0.1)
    assert ph.ping(port, 4)[1] == sdk.COMM_RX_TIMEOUT  # now at 57600 bit/s
    assert emulator.register(4, ct.BAUD_RATE) == 1


def test_no_reply_injection_silences_one_servo(port, ph, emulator) -> None:  # type: ignore[no-untyped-def]
    emulator.inject_no_reply(2)
    assert ph.ping(port, 2)[1] == sdk.COMM_RX_TIMEOUT
    assert ph.ping(port, 1)[1] == sdk.COMM_SUCCESS


def test_crc_corruption_injection_is_seen_as_corrupt_by_the_sdk(port, ph, emulator) -> None:  # type: ignore[no-untyped-def]
    emulator.inject_corrupt_crc(1)
    assert ph.ping(port, 1)[1] == sdk.COMM_RX_CORRUPT


def test_a_servo_at_another_baud_rate_does_not_hear(emulator) -> None:  # type: ignore[no-untyped-def]
    handler = SelectPortHandler(emulator.port_path, latency_timer_ms=TEST_LATENCY_MS)
    handler.baudrate = 57600
    assert handler.openPort()
    try:
        assert sdk.PacketHandler(2.0).ping(handler, 1)[1] == sdk.COMM_RX_TIMEOUT
    finally:
        handler.closePort()


def test_read_port_returns_what_came_and_nothing_for_a_non_positive_length(
        port, ph, emulator) -> None:  # type: ignore[no-untyped-def]
    # the SDK asks for wait_length - rx_length, which a hostile length field makes <= 0
    assert port.readPort(0) == b"" and port.readPort(-7) == b""
    port.setPacketTimeout(50)
    assert port.readPort(11) == b""  # nothing sent: the packet deadline passes
    model, result, _err = ph.ping(port, 1)
    assert result == sdk.COMM_SUCCESS and model == ct.XL430_W250_MODEL_NUMBER


def test_replies_take_at_least_the_wire_time_at_the_baud_rate() -> None:
    emu, path = start_emulated_bus([1], 57600, return_delay_us=0)
    handler = SelectPortHandler(path, latency_timer_ms=TEST_LATENCY_MS)
    handler.baudrate = 57600
    try:
        assert handler.openPort()
        ph = sdk.PacketHandler(2.0)
        t0 = time.perf_counter()
        ph.read4ByteTxRx(handler, 1, ct.PRESENT_POSITION.address)
        elapsed = time.perf_counter() - t0
        # 14-byte instruction + 15-byte status at 10 bits/byte
        assert elapsed >= (14 + 15) * 10 / 57600
    finally:
        handler.closePort()
        emu.stop()


class _LoadFollowsPosition:
    """A plant whose Present Load is the pulley's offset from 2048 ticks, in thousandths."""

    def update(self, now_s, positions_ticks, torque_on, velocities_ticks_s,  # type: ignore[no-untyped-def]
               accels_ticks_s2):
        return LoadFeedback({i: (p - 2048.0) / 1000.0 for i, p in positions_ticks.items()})


def test_present_load_keeps_up_with_the_position_while_requests_never_pause() -> None:
    """Back-to-back requests leave the emulator no idle wake-up: the plant still refreshes
    (after the replies), so the load read is the one of where the pulley now is."""
    emu = ServoEmulator([1], 1_000_000, _LoadFollowsPosition(), plant_period_s=0.005)
    path = emu.start()
    handler = SelectPortHandler(path, latency_timer_ms=TEST_LATENCY_MS)
    handler.baudrate = 1_000_000
    ph = sdk.PacketHandler(2.0)
    try:
        assert handler.openPort()
        ph.write1ByteTxRx(handler, 1, ct.TORQUE_ENABLE.address, 1)
        ph.write4ByteTxRx(handler, 1, ct.GOAL_POSITION.address, 2048 + 300)
        arrived_at = None
        load = None
        for _ in range(20_000):  # bounded: ~1 ms a request
            position = ph.read4ByteTxRx(handler, 1, ct.PRESENT_POSITION.address)[0]
            load = ph.read2ByteTxRx(handler, 1, ct.PRESENT_LOAD.address)[0]
            now = time.monotonic()
            if arrived_at is None and position == 2048 + 300:
                arrived_at = now
            if arrived_at is not None and now - arrived_at > 0.05:
                break
        assert arrived_at is not None, "the servo never reached its goal"
        assert load == 300
    finally:
        handler.closePort()
        emu.stop()


def test_stop_closes_the_pty_and_is_idempotent() -> None:
    emu, _path = start_emulated_bus([1])
    emu.stop()
    emu.stop()
    assert emu._thread is None


def test_advancing_a_motor_in_one_call_is_stepping_it_millisecond_by_millisecond() -> None:
    """EmulatedServo.advance (one step for a settled motor, Present registers once) against
    the plain 1 ms steps it replaces: the same motion, bit for bit, through moves, rests,
    profile limits, torque off and a load."""
    rng = random.Random(11)
    fast, slow = (EmulatedServo(1, 1_000_000, initial_position_ticks=2048.0) for _ in range(2))
    for servo in (fast, slow):
        servo.table[ct.OPERATING_MODE.address] = ct.OPERATING_MODE_EXTENDED_POSITION
        servo.table[ct.TORQUE_ENABLE.address] = 1
    h = 0.001
    for _k in range(300):
        event = rng.random()
        goal = ct.GOAL_POSITION.encode(2048 + rng.randrange(-600, 600))
        load = rng.uniform(-0.6, 0.6)
        for servo in (fast, slow):
            if event < 0.2:
                servo.table[ct.GOAL_POSITION.address:ct.GOAL_POSITION.address + 4] = goal
            elif event < 0.25:
                servo.table[ct.TORQUE_ENABLE.address] ^= 1
            elif event < 0.3:
                servo.load_fraction = load
        dt = rng.choice((0.0004, 0.001, 0.0037, 0.005, 0.02, 0.08))
        fast.advance(dt, h)
        left = dt
        while left > 1e-9:
            step = min(h, left)
            slow.step(step)
            left -= step
        assert (fast.position_ticks, fast.velocity_ticks_s, fast.accel_ticks_s2) == \
            (slow.position_ticks, slow.velocity_ticks_s, slow.accel_ticks_s2)
        for item in (ct.PRESENT_POSITION, ct.PRESENT_VELOCITY, ct.MOVING, ct.PRESENT_LOAD,
                     ct.HARDWARE_ERROR_STATUS):
            assert fast.get(item) == slow.get(item), item.name
    fast.advance(3.0, h)  # long enough for any move to end
    assert fast.settled() or not fast.table[ct.TORQUE_ENABLE.address]
