"""XL430-W250 control table (ROBOTIS e-Manual, XL430-W250-T), the addresses this project uses.

Each entry is an :class:`Item` (address, size in bytes, signed, EEPROM or RAM, writable).
Units are the device's own; conversions to SI live in :mod:`arm.tendon_mapping`.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from arm.dynamixel.protocol import ProtocolError

XL430_W250_MODEL_NUMBER = 1060
TICKS_PER_REV = 4096
RAD_PER_TICK = 2.0 * math.pi / TICKS_PER_REV
PROFILE_VELOCITY_RPM_PER_UNIT = 0.229  # Profile Velocity / Present Velocity / Velocity Limit
PROFILE_ACCELERATION_RPM2_PER_UNIT = 214.577  # Profile Acceleration (rev/min²)
LOAD_PERCENT_PER_UNIT = 0.1  # Present Load, % of stall torque
VOLTAGE_V_PER_UNIT = 0.1  # Present Input Voltage
RETURN_DELAY_S_PER_UNIT = 2e-6  # Return Delay Time
STALL_TORQUE_NM = 1.4  # at 11.1 V (datasheet: 1.4 N·m @ 11.1 V, 1.5 N·m @ 12 V)
NO_LOAD_SPEED_RPM = 57.0  # at 11.1 V (datasheet: 47 rpm @ 9 V, 57 @ 11.1 V, 61 @ 12 V)
RATED_VOLTAGE_V = 11.1  # the voltage the stall torque and no-load speed above are given at
EXTENDED_POSITION_LIMIT_TICKS = 1_048_575  # ±256 rev in extended position mode

# Operating Mode (address 11) values on the XL430.
OPERATING_MODE_VELOCITY = 1
OPERATING_MODE_POSITION = 3
OPERATING_MODE_EXTENDED_POSITION = 4
OPERATING_MODE_PWM = 16
OPERATING_MODES = (OPERATING_MODE_VELOCITY, OPERATING_MODE_POSITION,
                   OPERATING_MODE_EXTENDED_POSITION, OPERATING_MODE_PWM)

# Baud Rate (address 8) register value -> bit/s.
BAUD_RATE_BY_VALUE = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000,
                      5: 3_000_000, 6: 4_000_000, 7: 4_500_000}
BAUD_VALUE_BY_RATE = {rate: value for value, rate in BAUD_RATE_BY_VALUE.items()}

# Hardware Error Status (address 70) and Shutdown (address 63) bits.
HW_ERROR_INPUT_VOLTAGE = 0x01
HW_ERROR_OVERHEATING = 0x04
HW_ERROR_MOTOR_ENCODER = 0x08
HW_ERROR_ELECTRICAL_SHOCK = 0x10
HW_ERROR_OVERLOAD = 0x20
HW_ERROR_NAMES = {
    HW_ERROR_INPUT_VOLTAGE: "input voltage error",
    HW_ERROR_OVERHEATING: "overheating",
    HW_ERROR_MOTOR_ENCODER: "motor encoder error",
    HW_ERROR_ELECTRICAL_SHOCK: "electrical shock",
    HW_ERROR_OVERLOAD: "overload",
}
SHUTDOWN_DEFAULT = HW_ERROR_OVERHEATING | HW_ERROR_ELECTRICAL_SHOCK | HW_ERROR_OVERLOAD  # 0x34


def hardware_error_names(bits: int) -> list[str]:
    """The names of the bits set in a Hardware Error Status byte."""
    names = [name for bit, name in HW_ERROR_NAMES.items() if bits & bit]
    unknown = bits & ~sum(HW_ERROR_NAMES)
    if unknown:
        names.append(f"unknown bits 0x{unknown:02X}")
    return names


@dataclass(frozen=True, slots=True)
class Item:
    name: str
    address: int
    size: int
    signed: bool = False
    eeprom: bool = False
    writable: bool = True
    default: int = 0

    def encode(self, value: int) -> bytes:
        return int(value).to_bytes(self.size, "little", signed=self.signed)

    def decode(self, data: bytes | bytearray) -> int:
        return int.from_bytes(bytes(data[: self.size]), "little", signed=self.signed)


MODEL_NUMBER = Item("model_number", 0, 2, eeprom=True, writable=False,
                    default=XL430_W250_MODEL_NUMBER)
MODEL_INFORMATION = Item("model_information", 2, 4, eeprom=True, writable=False)
FIRMWARE_VERSION = Item("firmware_version", 6, 1, eeprom=True, writable=False, default=46)
ID = Item("id", 7, 1, eeprom=True, default=1)
BAUD_RATE = Item("baud_rate", 8, 1, eeprom=True, default=1)
RETURN_DELAY_TIME = Item("return_delay_time", 9, 1, eeprom=True, default=250)
DRIVE_MODE = Item("drive_mode", 10, 1, eeprom=True)
OPERATING_MODE = Item("operating_mode", 11, 1, eeprom=True, default=OPERATING_MODE_POSITION)
SECONDARY_ID = Item("secondary_id", 12, 1, eeprom=True, default=255)
PROTOCOL_TYPE = Item("protocol_type", 13, 1, eeprom=True, default=2)
HOMING_OFFSET = Item("homing_offset", 20, 4, signed=True, eeprom=True)
MOVING_THRESHOLD = Item("moving_threshold", 24, 4, eeprom=True, default=10)
TEMPERATURE_LIMIT = Item("temperature_limit", 31, 1, eeprom=True, default=72)
MAX_VOLTAGE_LIMIT = Item("max_voltage_limit", 32, 2, eeprom=True, default=140)
MIN_VOLTAGE_LIMIT = Item("min_voltage_limit", 34, 2, eeprom=True, default=60)
PWM_LIMIT = Item("pwm_limit", 36, 2, eeprom=True, default=885)
VELOCITY_LIMIT = Item("velocity_limit", 44, 4, eeprom=True, default=265)
MAX_POSITION_LIMIT = Item("max_position_limit", 48, 4, eeprom=True, default=4095)
MIN_POSITION_LIMIT = Item("min_position_limit", 52, 4, eeprom=True, default=0)
SHUTDOWN = Item("shutdown", 63, 1, eeprom=True, default=SHUTDOWN_DEFAULT)

TORQUE_ENABLE = Item("torque_enable", 64, 1)
LED = Item("led", 65, 1)
STATUS_RETURN_LEVEL = Item("status_return_level", 68, 1, default=2)
REGISTERED_INSTRUCTION = Item("registered_instruction", 69, 1, writable=False)
HARDWARE_ERROR_STATUS = Item("hardware_error_status", 70, 1, writable=False)
VELOCITY_I_GAIN = Item("velocity_i_gain", 76, 2, default=1000)
VELOCITY_P_GAIN = Item("velocity_p_gain", 78, 2, default=100)
POSITION_D_GAIN = Item("position_d_gain", 80, 2, default=4000)
POSITION_I_GAIN = Item("position_i_gain", 82, 2)
POSITION_P_GAIN = Item("position_p_gain", 84, 2, default=640)
BUS_WATCHDOG = Item("bus_watchdog", 98, 1)
GOAL_PWM = Item("goal_pwm", 100, 2, signed=True, default=885)
GOAL_VELOCITY = Item("goal_velocity", 104, 4, signed=True)
PROFILE_ACCELERATION = Item("profile_acceleration", 108, 4)
PROFILE_VELOCITY = Item("profile_velocity", 112, 4)
GOAL_POSITION = Item("goal_position", 116, 4, signed=True)
REALTIME_TICK = Item("realtime_tick", 120, 2, writable=False)
MOVING = Item("moving", 122, 1, writable=False)
MOVING_STATUS = Item("moving_status", 123, 1, writable=False)
PRESENT_PWM = Item("present_pwm", 124, 2, signed=True, writable=False)
PRESENT_LOAD = Item("present_load", 126, 2, signed=True, writable=False)
PRESENT_VELOCITY = Item("present_velocity", 128, 4, signed=True, writable=False)
PRESENT_POSITION = Item("present_position", 132, 4, signed=True, writable=False)
VELOCITY_TRAJECTORY = Item("velocity_trajectory", 136, 4, signed=True, writable=False)
POSITION_TRAJECTORY = Item("position_trajectory", 140, 4, signed=True, writable=False)
PRESENT_INPUT_VOLTAGE = Item("present_input_voltage", 144, 2, writable=False, default=111)
PRESENT_TEMPERATURE = Item("present_temperature", 146, 1, writable=False, default=30)
BACKUP_READY = Item("backup_ready", 147, 1, writable=False)
INDIRECT_ADDRESS_1 = Item("indirect_address_1", 168, 2, default=224)
INDIRECT_DATA_1 = Item("indirect_data_1", 224, 1)
INDIRECT_SLOTS = 28  # Indirect Address 1..28 at 168..223, Indirect Data 1..28 at 224..251

ITEMS: tuple[Item, ...] = (
    MODEL_NUMBER, MODEL_INFORMATION, FIRMWARE_VERSION, ID, BAUD_RATE, RETURN_DELAY_TIME,
    DRIVE_MODE, OPERATING_MODE, SECONDARY_ID, PROTOCOL_TYPE, HOMING_OFFSET, MOVING_THRESHOLD,
    TEMPERATURE_LIMIT, MAX_VOLTAGE_LIMIT, MIN_VOLTAGE_LIMIT, PWM_LIMIT, VELOCITY_LIMIT,
    MAX_POSITION_LIMIT, MIN_POSITION_LIMIT, SHUTDOWN, TORQUE_ENABLE, LED, STATUS_RETURN_LEVEL,
    REGISTERED_INSTRUCTION, HARDWARE_ERROR_STATUS, VELOCITY_I_GAIN, VELOCITY_P_GAIN,
    POSITION_D_GAIN, POSITION_I_GAIN, POSITION_P_GAIN, BUS_WATCHDOG, GOAL_PWM, GOAL_VELOCITY,
    PROFILE_ACCELERATION, PROFILE_VELOCITY, GOAL_POSITION, REALTIME_TICK, MOVING, MOVING_STATUS,
    PRESENT_PWM, PRESENT_LOAD, PRESENT_VELOCITY, PRESENT_POSITION, VELOCITY_TRAJECTORY,
    POSITION_TRAJECTORY, PRESENT_INPUT_VOLTAGE, PRESENT_TEMPERATURE, BACKUP_READY,
)
EEPROM_END = 64  # addresses below this are EEPROM: writable only with torque off
CONTROL_TABLE_SIZE = 252  # the emulator models addresses 0..251

# The block the driver reads every tick, mapped through Indirect Address 1.. so that one
# GroupSyncRead returns status return level, hardware error status, load, velocity and
# position (12 bytes per servo instead of 66 for a contiguous read of 68..135).
# Status Return Level comes first as a sentinel: it is 2 whenever reads are answered, and the
# Indirect Addresses are RAM (they may point at 64..251 only), so a servo that browned out and
# restarted between two reads answers with its own Indirect Data bytes (all 0).
FAST_BLOCK: tuple[Item, ...] = (STATUS_RETURN_LEVEL, HARDWARE_ERROR_STATUS, PRESENT_LOAD,
                                PRESENT_VELOCITY, PRESENT_POSITION)
#: The sentinel's value while the Indirect Addresses hold (Status Return Level: reply to all).
FAST_BLOCK_SENTINEL = 2
FAST_BLOCK_SIZE = sum(item.size for item in FAST_BLOCK)
# Read at a lower rate: Present Input Voltage (144, 2 bytes) and Present Temperature (146, 1).
SLOW_BLOCK_ADDRESS = PRESENT_INPUT_VOLTAGE.address
SLOW_BLOCK_SIZE = PRESENT_INPUT_VOLTAGE.size + PRESENT_TEMPERATURE.size


def fast_block_indirect_addresses() -> list[int]:
    """The control-table address each Indirect Data byte (1, 2, ...) must point at."""
    out: list[int] = []
    for item in FAST_BLOCK:
        out.extend(range(item.address, item.address + item.size))
    return out


def _struct_code(item: Item) -> str:
    return {1: "b", 2: "h", 4: "i"}[item.size] if item.signed else \
        {1: "B", 2: "H", 4: "I"}[item.size]


# One struct for the whole block (read every control tick for every servo).
_FAST_BLOCK_STRUCT = struct.Struct("<" + "".join(_struct_code(i) for i in FAST_BLOCK))


def decode_fast_block(data: bytes | bytearray) -> tuple[int, int, int, int, int]:
    """(sentinel, hardware_error_status, present_load, present_velocity, present_position)
    from the block; a sentinel other than :data:`FAST_BLOCK_SENTINEL` says the servo's
    Indirect Addresses were reset (it restarted: a brown-out)."""
    if len(data) != FAST_BLOCK_SIZE:
        raise ProtocolError(f"the fast block is {FAST_BLOCK_SIZE} bytes, got {len(data)}")
    sentinel, bits, load, velocity, position = _FAST_BLOCK_STRUCT.unpack(bytes(data))
    return sentinel, bits, load, velocity, position
