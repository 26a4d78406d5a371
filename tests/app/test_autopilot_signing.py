"""The mocked autopilot's signing clock (payload_app.sim.autopilot_signing) on its own: the GPS
time update moves it up to UTC and saves it, so a restart never starts it behind what was sent
(ArduPilot's update_signing_timestamp; sitl_tests/test_signing_compare_sitl.py compares the
whole behaviour with SITL)."""

from __future__ import annotations

import os
from pathlib import Path

from payload_app.sim.autopilot_signing import GPS_TIME_INTERVAL_S, RESTART_STEP, ArduPilotSigning

KEY = os.urandom(32)
MINUTE = 60 * 100_000  # 10 µs units


def test_a_gps_time_update_moves_a_clock_that_is_behind_up_to_utc_and_saves_it(
        tmp_path: Path) -> None:
    s = ArduPilotSigning(tmp_path / "key.bin")
    utc = 500 * MINUTE
    s.setup(KEY, utc - 10 * MINUTE)  # a key's timestamp 10 min old: the clock 9 min behind
    assert s.state.timestamp == utc - 10 * MINUTE + RESTART_STEP
    s.tick(now_s=100.0, utc_timestamp=utc)
    assert s.state.timestamp == utc
    assert ArduPilotSigning(tmp_path / "key.bin").state.timestamp == utc + RESTART_STEP


def test_a_clock_ahead_of_utc_is_kept_and_saved_so_a_restart_is_not_behind(
        tmp_path: Path) -> None:
    s = ArduPilotSigning(tmp_path / "key.bin")
    utc = 500 * MINUTE
    s.setup(KEY, utc)  # the clock a minute ahead of UTC
    s.state.timestamp += 7  # seven signed packets since
    sent = s.state.timestamp
    s.tick(now_s=100.0, utc_timestamp=utc + 100)
    assert s.state.timestamp == sent
    restarted = ArduPilotSigning(tmp_path / "key.bin")
    assert restarted.state.timestamp == sent + RESTART_STEP > sent


def test_the_gps_time_updates_come_at_their_interval(tmp_path: Path) -> None:
    s = ArduPilotSigning(tmp_path / "key.bin")
    s.setup(KEY, 0)
    s.tick(now_s=100.0, utc_timestamp=10 * MINUTE)
    s.tick(now_s=100.0 + GPS_TIME_INTERVAL_S / 2, utc_timestamp=20 * MINUTE)
    assert s.state.timestamp == 10 * MINUTE
    s.tick(now_s=100.0 + GPS_TIME_INTERVAL_S, utc_timestamp=20 * MINUTE)
    assert s.state.timestamp == 20 * MINUTE


def test_without_a_key_a_gps_time_update_writes_nothing(tmp_path: Path) -> None:
    s = ArduPilotSigning(tmp_path / "key.bin")
    s.tick(now_s=100.0, utc_timestamp=10 * MINUTE)
    assert not (tmp_path / "key.bin").exists() and not s.active
