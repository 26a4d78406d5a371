"""Tendon mapping, stretch compensation, pretension calibration and its persistence."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from servo_rig import IDS, make_config

from arm import ArmParams
from arm.errors import InvalidParameterError
from arm.kinematics import tendon_displacements
from arm.plant import ArmPlant
from arm.servo_bus import BusReading, DynamixelBus
from arm.servo_emulator import ServoEmulator
from arm.statics import tendon_tensions
from arm.tendon_mapping import (
    TendonCalibrationError,
    TendonCalibrationFileError,
    TendonMapping,
    actuator_displacements,
    calibrate_and_save,
    calibrate_pretension,
    load_calibration,
    save_calibration,
)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-0.05, 0.05), min_size=4, max_size=4))
def test_ticks_and_displacements_round_trip_within_half_a_tick(q: list[float]) -> None:
    mapping = TendonMapping(directions=(1, -1, 1, -1), zero_offsets_ticks=(100, -7, 2048, 0))
    back = mapping.displacements_m(mapping.ticks(q))
    assert np.max(np.abs(back - np.array(q))) <= 0.5 * mapping.metres_per_tick + 1e-15


def test_one_turn_of_the_pulley_is_its_circumference() -> None:
    mapping = TendonMapping(pulley_radius_m=0.01, zero_offsets_ticks=(0, 0, 0, 0))
    q = mapping.displacements_m({1: 4096, 2: 0, 3: 0, 4: 0})
    assert q[0] == pytest.approx(2 * math.pi * 0.01)


def test_a_negative_direction_winds_in_with_decreasing_ticks() -> None:
    mapping = TendonMapping(directions=(1, -1, 1, 1), zero_offsets_ticks=(0, 0, 0, 0))
    ticks = mapping.ticks([0.0, 0.001, 0.0, 0.0])
    assert ticks[2] < 0


def test_tension_and_load_are_inverse() -> None:
    mapping = TendonMapping(directions=(1, -1, 1, -1))
    tension = np.array([1.0, 2.0, 0.5, 3.0])
    assert mapping.tensions_n(mapping.load_fractions(tension)) == pytest.approx(tension)


def test_present_load_of_ten_percent_is_fourteen_newtons_on_a_10_mm_pulley() -> None:
    mapping = TendonMapping(pulley_radius_m=0.01)
    assert mapping.tensions_n([0.1, 0, 0, 0])[0] == pytest.approx(0.1 * 1.4 / 0.01)


@pytest.mark.parametrize("bad", [
    {"directions": (1, 0, 1, 1)},
    {"pulley_radius_m": -1.0},
    {"zero_offsets_ticks": (0.0, 0.0)},
])
def test_bad_mapping_values_are_rejected_with_the_key_name(bad: dict[str, object]) -> None:
    with pytest.raises(InvalidParameterError, match="servos"):
        TendonMapping(**bad)  # type: ignore[arg-type]


def test_stretch_compensation_yields_the_holding_tensions(params: ArmParams) -> None:
    psi = np.array([math.radians(40), math.radians(30)])
    q_act = actuator_displacements(psi, params, pretension_n=1.0)
    tensions = tendon_tensions(psi, q_act, params)
    assert np.min(tensions) == pytest.approx(1.0)
    assert q_act - tendon_displacements(psi, params) == pytest.approx(
        tensions / params.tendon_stiffness_n_per_m)


def test_without_compensation_only_the_pretension_stretch_is_added(params: ArmParams) -> None:
    psi = np.array([0.5, 0.0])
    q_act = actuator_displacements(psi, params, pretension_n=2.0, compensate_stretch=False)
    assert q_act - tendon_displacements(psi, params) == pytest.approx(
        np.full(4, 2.0 / params.tendon_stiffness_n_per_m))


#: the arm's true just-taut points, which a calibration must find
TRUE = TendonMapping(ids=IDS, directions=(1, -1, 1, -1),
                     zero_offsets_ticks=(2100.0, 1990.0, 2080.0, 2000.0))


@contextmanager
def slack_rig(params: ArmParams) -> Iterator[tuple[DynamixelBus, ArmPlant]]:
    """The real bus on an emulator whose plant is :data:`TRUE`, every tendon 40 ticks slack."""
    plant = ArmPlant(params, TRUE)
    slack = {i: z - d * 40 for i, z, d in zip(IDS, TRUE.zero_offsets_ticks, TRUE.directions,
                                              strict=True)}
    emu = ServoEmulator(IDS, 1_000_000, plant, initial_positions_ticks=slack)
    emu.start()
    try:
        with DynamixelBus(make_config(emu.port_path)) as bus:
            yield bus, plant
    finally:
        emu.stop()


def test_pretension_calibration_finds_the_just_taut_points_and_persists_them(
        params: ArmParams, tmp_path: os.PathLike[str]) -> None:
    with slack_rig(params) as (bus, plant):
        guess = TendonMapping(ids=IDS, directions=TRUE.directions)
        path = os.path.join(tmp_path, "tendons.json")
        calibrated = calibrate_and_save(bus, guess, params, path, pretension_n=1.0,
                                        timeout_s=10.0)
        assert np.max(np.abs(np.array(calibrated.zero_offsets_ticks)
                             - np.array(TRUE.zero_offsets_ticks))) < 6.0
        assert load_calibration(path, guess) == calibrated
        assert min(plant.tensions_n()) > 0.5
        assert np.degrees(plant.configuration()[0]) < 1.0


class _LosesOneReply:
    """The real bus, but one read (the ``nth``) comes back without ``servo_id``'s reply: a
    reply lost to line noise, or missed by a starved host."""

    def __init__(self, bus: DynamixelBus, servo_id: int, nth: int) -> None:
        self._bus, self._servo_id, self._nth, self.reads = bus, servo_id, nth, 0

    def read(self) -> BusReading:
        reading = self._bus.read()
        self.reads += 1
        if self.reads != self._nth:
            return reading
        return dataclasses.replace(reading, servos={
            i: r for i, r in reading.servos.items() if i != self._servo_id})

    def write_goal_positions(self, goals: dict[int, float]) -> None:
        self._bus.write_goal_positions(goals)


def test_a_lost_reply_during_calibration_is_read_again(params: ArmParams) -> None:
    with slack_rig(params) as (bus, _plant):
        lossy = _LosesOneReply(bus, IDS[1], nth=3)
        result = calibrate_pretension(lossy, TendonMapping(ids=IDS, directions=TRUE.directions),
                                      params, pretension_n=1.0, timeout_s=10.0)
        assert lossy.reads > 3  # the lost reply was read again, the calibration went on
        assert np.max(np.abs(np.array(result.zero_offsets_ticks)
                             - np.array(TRUE.zero_offsets_ticks))) < 6.0


class _LoadLags:
    """The real bus, but each Present Load is the one of ``lag_s`` earlier (positions are
    current): a servo whose load filter lags, or a load computed before the pulley stopped."""

    def __init__(self, bus: DynamixelBus, lag_s: float) -> None:
        self._bus, self._lag_s = bus, lag_s
        self._history: list[tuple[float, dict[int, float]]] = []

    def read(self) -> BusReading:
        reading = self._bus.read()
        now = time.monotonic()
        self._history.append((now, {i: r.load_fraction for i, r in reading.servos.items()}))
        old = [loads for t, loads in self._history if t <= now - self._lag_s]
        lagged = old[-1] if old else self._history[0][1]
        return dataclasses.replace(reading, servos={
            i: dataclasses.replace(r, load_fraction=lagged.get(i, r.load_fraction))
            for i, r in reading.servos.items()})

    def write_goal_positions(self, goals: dict[int, float]) -> None:
        self._bus.write_goal_positions(goals)


def test_a_lagging_load_reading_does_not_make_the_back_off_overshoot(params: ArmParams) -> None:
    with slack_rig(params) as (bus, _plant):
        lagging = _LoadLags(bus, lag_s=0.03)
        result = calibrate_pretension(lagging,
                                      TendonMapping(ids=IDS, directions=TRUE.directions),
                                      params, pretension_n=1.0, timeout_s=20.0)
        # one tick is the search's own step
        assert np.max(np.abs(np.array(result.zero_offsets_ticks)
                             - np.array(TRUE.zero_offsets_ticks))) <= 1.0


def test_a_servo_that_never_answers_fails_the_calibration_by_name(
        params: ArmParams, emulator: ServoEmulator, bus: DynamixelBus) -> None:
    emulator.inject_no_reply(IDS[2])
    with pytest.raises(TendonCalibrationError,
                       match=rf"servo {IDS[2]} did not answer during calibration \(3 reads"):
        calibrate_pretension(bus, TendonMapping(ids=IDS), params, settle_s=0.0)


def test_calibration_names_a_tendon_that_never_tightens(params: ArmParams,
                                                        emulator: ServoEmulator,
                                                        bus: DynamixelBus) -> None:
    guess = TendonMapping(ids=IDS)
    with pytest.raises(TendonCalibrationError, match="servo 1: tendon 0 never tightened"):
        calibrate_pretension(bus, guess, params, max_travel_ticks=20, settle_s=0.0)


def test_saved_calibration_loads_back(tmp_path: os.PathLike[str], mapping: TendonMapping) -> None:
    path = os.path.join(tmp_path, "cal", "tendons.json")
    calibrated = mapping.with_zero_offsets((1.5, 2.5, 3.5, 4.5))
    save_calibration(path, calibrated)
    assert load_calibration(path, mapping).zero_offsets_ticks == (1.5, 2.5, 3.5, 4.5)
    assert [n for n in os.listdir(os.path.dirname(path)) if n.endswith(".tmp")] == []


def test_saving_replaces_the_old_file_atomically(tmp_path: os.PathLike[str],
                                                 mapping: TendonMapping) -> None:
    path = os.path.join(tmp_path, "tendons.json")
    save_calibration(path, mapping.with_zero_offsets((1, 1, 1, 1)))
    inode_before = os.stat(path).st_ino
    save_calibration(path, mapping.with_zero_offsets((2, 2, 2, 2)))
    assert os.stat(path).st_ino != inode_before  # a new file renamed over the old one
    assert load_calibration(path, mapping).zero_offsets_ticks == (2, 2, 2, 2)


def test_a_calibration_for_other_servos_is_refused(tmp_path: os.PathLike[str],
                                                   mapping: TendonMapping) -> None:
    path = os.path.join(tmp_path, "tendons.json")
    save_calibration(path, mapping)
    other = TendonMapping(ids=(5, 6, 7, 8), directions=mapping.directions)
    with pytest.raises(TendonCalibrationFileError, match=r"servo ids \[1, 2, 3, 4\]"):
        load_calibration(path, other)


def test_a_missing_or_corrupt_calibration_says_what_to_do(tmp_path: os.PathLike[str],
                                                          mapping: TendonMapping) -> None:
    path = os.path.join(tmp_path, "tendons.json")
    with pytest.raises(TendonCalibrationFileError, match="run the pretension calibration"):
        load_calibration(path, mapping)
    with open(path, "w") as fh:
        json.dump({"format": "something else"}, fh)
    with pytest.raises(TendonCalibrationFileError, match="not a tendon calibration file"):
        load_calibration(path, mapping)
