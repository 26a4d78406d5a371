"""Fixtures: an emulated XL430 bus on a pty, the real dynamixel_sdk driving it."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from servo_rig import IDS, make_config

from arm import ArmParams
from arm.plant import ArmPlant
from arm.servo_bus import DynamixelBus
from arm.servo_emulator import ServoEmulator
from arm.tendon_mapping import TendonMapping


@pytest.fixture
def emulator() -> Iterator[ServoEmulator]:
    emu = ServoEmulator(IDS, 1_000_000)
    emu.start()
    yield emu
    emu.stop()


@pytest.fixture
def bus(emulator: ServoEmulator) -> Iterator[DynamixelBus]:
    b = DynamixelBus(make_config(emulator.port_path))
    b.start()
    yield b
    b.close()


@pytest.fixture
def params() -> ArmParams:
    return ArmParams()


@pytest.fixture
def mapping() -> TendonMapping:
    return TendonMapping(ids=IDS, pulley_radius_m=0.01, directions=(1, -1, 1, -1),
                         zero_offsets_ticks=(2048.0, 2048.0, 2048.0, 2048.0))


@pytest.fixture
def plant_rig(params: ArmParams, mapping: TendonMapping) -> Iterator[
        tuple[ServoEmulator, DynamixelBus, ArmPlant]]:
    plant = ArmPlant(params, mapping)
    emu = ServoEmulator(IDS, 1_000_000, plant)
    emu.start()
    b = DynamixelBus(make_config(emu.port_path))
    b.start()
    yield emu, b, plant
    b.close()
    emu.stop()
