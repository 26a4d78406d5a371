"""Vehicle attitude from autopilots that send ATTITUDE (Euler) but no ATTITUDE_QUATERNION."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as m

from mavlink_bridge.bridge import MavlinkBridge
from testsupport.fakes import FakeHandler
from testsupport.peer import Peer


def as_autopilot(gcs: Peer) -> None:
    gcs.mav.srcSystem, gcs.mav.srcComponent = 1, 1
    gcs.heartbeat(mav_type=2, autopilot=3)


def test_euler_attitude_is_used_when_no_quaternion_comes(bridge: MavlinkBridge, gcs: Peer,
                                                         handler: FakeHandler) -> None:
    as_autopilot(gcs)
    gcs.send(m.MAVLink_attitude_message(10, 0.0, 0.0, math.pi / 2, 0.1, 0.2, 0.3))
    sample = handler.wait_event("attitude")
    expected = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))  # yaw 90°, wxyz (float32)
    assert all(abs(a - b) < 1e-6 for a, b in zip(sample.q_wxyz, expected, strict=True))
    assert sample.rates_body_rad_s == pytest.approx((0.1, 0.2, 0.3))


def test_euler_roll_pitch_give_the_zyx_quaternion(bridge: MavlinkBridge, gcs: Peer,
                                                  handler: FakeHandler) -> None:
    as_autopilot(gcs)
    roll, pitch = 0.3, -0.2
    gcs.send(m.MAVLink_attitude_message(10, roll, pitch, 0.0, 0.0, 0.0, 0.0))
    w, x, y, z = handler.wait_event("attitude").q_wxyz
    # body z axis (FRD down) in NED from the quaternion equals that of R = Ry(pitch)·Rx(roll)
    zb = (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))
    expected = (math.sin(pitch) * math.cos(roll), -math.sin(roll),
                math.cos(pitch) * math.cos(roll))
    assert all(abs(a - b) < 1e-6 for a, b in zip(zb, expected, strict=True))


def test_euler_attitude_is_ignored_while_quaternions_come(bridge: MavlinkBridge, gcs: Peer,
                                                          handler: FakeHandler) -> None:
    as_autopilot(gcs)
    gcs.send(m.MAVLink_attitude_quaternion_message(10, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    handler.wait_event("attitude")
    gcs.send(m.MAVLink_attitude_message(20, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    time.sleep(0.3)
    samples = [v for e, v in handler.events if e == "attitude"]
    assert [s.q_wxyz for s in samples] == [(1.0, 0.0, 0.0, 0.0)]
