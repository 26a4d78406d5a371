"""The mocked autopilot's accelerometer: HIGHRES_IMU / SCALED_IMU / RAW_IMU as ArduPilot sends
them when asked (body FRD specific force, gravity included; m/s² or mG), computed from the
scripted vehicle motion; and PX4's HIGHRES_IMU stream on the Onboard link, unasked."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from estimation.base_accel import specific_force_from_accel_ned
from estimation.frames import quat_wxyz_to_matrix
from estimation.selfload import GRAVITY_M_S2
from payload_app.sim.mock_autopilot import MockAutopilot
from payload_app.sim.mock_px4 import MockPx4Autopilot
from payload_app.sim.vehicle_motion import HoverMotion
from testsupport.peer import Peer

COMP = (1, 191)
#: a 3 m leg north in 2 s from t = 0.5 s: up to 3.7 m/s² forward, then braking
MOTION = HoverMotion(wobble_deg=1.5, approach=(0.5, 2.5, (3.0, 0.0, 0.0)))


@pytest.fixture
def ap() -> Iterator[MockAutopilot]:
    with MockAutopilot(gcs=(), motion=MOTION) as a:
        yield a


def companion(ap: MockAutopilot) -> Any:
    c = Peer.open(ap.companion_url, *COMP, dialect="ardupilotmega")
    c.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4)
    return c


def ask(c: Any, msgid: int, interval_us: float) -> int:
    c.mav.command_long_send(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msgid, interval_us,
                            0, 0, 0, 0, 0)
    ack = c.next("COMMAND_ACK", 3.0, lambda m: m.command == 511)
    assert ack is not None, "no COMMAND_ACK"
    return int(ack.result)


def truth_specific_force(t_s: float) -> np.ndarray:
    s = MOTION.state(t_s)
    return specific_force_from_accel_ned(quat_wxyz_to_matrix(s.q_ned_body_wxyz),
                                         s.accel_ned_mps2)


def test_no_accelerometer_is_streamed_until_requested(ap: MockAutopilot) -> None:
    c = companion(ap)
    assert c.next(["HIGHRES_IMU", "SCALED_IMU", "RAW_IMU"], 0.5) is None


def test_highres_imu_is_the_body_specific_force_of_the_motion_at_the_rate_asked(
        ap: MockAutopilot) -> None:
    c = companion(ap)
    assert ask(c, mav.MAVLINK_MSG_ID_HIGHRES_IMU, 40_000) == mav.MAV_RESULT_ACCEPTED
    msgs = c.collect(3.0, "HIGHRES_IMU")
    assert len(msgs) >= 10
    # the rate asked, on the autopilot's own clock (time_usec since boot)
    dt_ms = np.median(np.diff([m.time_usec for m in msgs])) / 1000.0
    assert 30.0 <= dt_ms <= 60.0
    for m in msgs:
        f = np.array([m.xacc, m.yacc, m.zacc])
        np.testing.assert_allclose(f, truth_specific_force(m.time_usec * 1e-6), atol=1e-5)
        assert m.fields_updated & 0x3F == 0x3F
    # it is the specific force: ≈ −g on z; the approach's acceleration shows in its size (the
    # vehicle pitches into it, as a multicopter does: the force stays along −z, |f| = |a − g|)
    assert all(-11.0 < m.zacc < -8.5 for m in msgs)
    assert max(np.linalg.norm([m.xacc, m.yacc, m.zacc]) for m in msgs) > GRAVITY_M_S2 + 0.4


def test_scaled_and_raw_imu_carry_the_same_reading_in_mg(ap: MockAutopilot) -> None:
    c = companion(ap)
    assert ask(c, mav.MAVLINK_MSG_ID_SCALED_IMU, 50_000) == mav.MAV_RESULT_ACCEPTED
    assert ask(c, mav.MAVLINK_MSG_ID_RAW_IMU, 50_000) == mav.MAV_RESULT_ACCEPTED
    msgs = c.collect(1.5, ["SCALED_IMU", "RAW_IMU"])
    kinds = {m.get_type() for m in msgs}
    assert kinds == {"SCALED_IMU", "RAW_IMU"}
    for m in msgs:
        t = m.time_boot_ms * 1e-3 if m.get_type() == "SCALED_IMU" else m.time_usec * 1e-6
        mg = truth_specific_force(t) * 1000.0 / GRAVITY_M_S2
        # truncated to whole mG, and time_boot_ms to whole ms (≤ 1 mG more in the approach)
        np.testing.assert_allclose([m.xacc, m.yacc, m.zacc], mg, atol=2.0)


def test_the_px4_personality_streams_highres_imu_unasked_on_the_onboard_link() -> None:
    with MockPx4Autopilot(gcs=(), motion=MOTION) as ap:
        c = companion(ap)
        msgs = c.collect(1.5, "HIGHRES_IMU")
        assert len(msgs) >= 10
        dt_ms = np.median(np.diff([m.time_usec for m in msgs])) / 1000.0
        assert 15.0 <= dt_ms <= 35.0  # PX4's Onboard default: 50 Hz


def test_an_ardupilot_without_highres_imu_denies_it_and_streams_scaled_imu() -> None:
    with MockAutopilot(gcs=(), motion=MOTION, highres_imu=False) as ap:
        c = companion(ap)
        assert ask(c, mav.MAVLINK_MSG_ID_HIGHRES_IMU, 40_000) == mav.MAV_RESULT_DENIED
        assert ask(c, mav.MAVLINK_MSG_ID_SCALED_IMU, 40_000) == mav.MAV_RESULT_ACCEPTED
        assert c.next("SCALED_IMU", 2.0) is not None
        assert not c.collect(0.5, "HIGHRES_IMU")
