"""The app against a real ArduPilot SITL (ArduCopter) over TCP: GCS on SERIAL0 (5760 + 10·I),
the app (emulated servos and IMU) on SERIAL1 (5762 + 10·I).

Runs only when ``ARDUPILOT_SITL_BIN`` names an ``arducopter`` SITL binary; skips otherwise.
Nothing of ArduPilot is in this repository: the binary comes from the environment; the
parameter file below is ours. Written against AUTOPILOTS.md:

- SITL waits for a client on SERIAL0 before SERIAL1 even opens: the GCS connects first (and
  sends its heartbeat, or the companion's broadcasts are not routed to it);
- stream rates are 0 on every link: the app must request ATTITUDE_QUATERNION and
  MISSION_CURRENT itself (we check its tlog received them); the GCS requests what it watches;
- USER commands are rejected in missions; DO_SEND_SCRIPT_MESSAGE, NAV_SCRIPT_TIME and
  DO_GRIPPER are accepted, and DO items never reach the companion as COMMAND_LONG: the app
  follows the mission it downloaded and MISSION_CURRENT;
- a mission only becomes ACTIVE in flight: MISSION_SET_CURRENT (and AUTO) while disarmed
  leave it NOT_STARTED, so the mission test really flies: armed in AUTO (AUTO_OPTIONS 7, no
  RC), take-off, waypoint, the payload items, land;
- a command to (1, 191) is forwarded only to the companion, which ACKs it.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from sitl_tests import ardupilot as ap

SITL_BIN = ap.sitl_bin_or_skip()

from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

from mavlink_bridge.commands import CMD_ARM_PERCH, CMD_ARM_SET_CONFIGURATION  # noqa: E402
from payload_app.mission_follow import nav_script_time_code  # noqa: E402
from payload_app.mission_plans import MissionItem  # noqa: E402
from payload_app.perch import PerchState  # noqa: E402
from testsupport.peer import Peer  # noqa: E402
from testsupport.wait import for_duration, wait_until  # noqa: E402

APP = (1, 191)
AUTOPILOT = ap.AUTOPILOT
ARM_SET_CONFIGURATION = CMD_ARM_SET_CONFIGURATION
ARM_PERCH = CMD_ARM_PERCH
HOME = ap.HOME
COPTER_PARM = Path(SITL_BIN).resolve().parent / "copter.parm"  # ArduPilot's autotest defaults

#: Ours, on top of ArduPilot's copter.parm where it sits next to the binary: arm and take off
#: in AUTO without an RC transmitter.
SITL_PARAMS = ap.SITL_PARAMS + "AUTO_OPTIONS 7\n"


Setup = ap.SitlApp


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Setup]:
    defaults = [COPTER_PARM] if COPTER_PARM.is_file() else []
    with ap.sitl_with_app(SITL_BIN, tmp_path_factory.mktemp("sitl"), params=SITL_PARAMS,
                          defaults=defaults) as s:
        # the GCS watches the vehicle too (stream rates are 0 until asked)
        for msgid, interval_us in ((mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 100_000),
                                   (mav.MAVLINK_MSG_ID_MISSION_CURRENT, 500_000),
                                   (mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 500_000),
                                   (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 500_000)):
            s.gcs.conn.mav.command_long_send(*AUTOPILOT, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                             msgid, interval_us, 0, 0, 0, 0, 0)
        yield s


def _from(msg: Any, ids: tuple[int, int]) -> bool:
    return (msg.get_srcSystem(), msg.get_srcComponent()) == ids


def test_the_apps_heartbeat_and_telemetry_are_routed_to_the_gcs(setup: Setup) -> None:
    g = setup.gcs
    hb = g.wait(lambda msg: msg.get_type() == "HEARTBEAT" and _from(msg, APP), 10.0,
                "the app's HEARTBEAT at the GCS")
    assert hb.type == mav.MAV_TYPE_ONBOARD_CONTROLLER
    assert hb.autopilot == mav.MAV_AUTOPILOT_INVALID
    g.wait(lambda msg: msg.get_type() == "NAMED_VALUE_FLOAT" and _from(msg, APP)
           and msg.name == "ARM_THETA", 10.0, "NAMED_VALUE_FLOAT ARM_THETA")
    g.wait(lambda msg: msg.get_type() == "DEBUG_VECT" and _from(msg, APP)
           and msg.name == "ARM_FORCE", 10.0, "DEBUG_VECT ARM_FORCE")


def test_a_gcs_command_is_routed_to_the_app_and_acknowledged_by_it(setup: Setup) -> None:
    g = setup.gcs
    g.command(ARM_SET_CONFIGURATION, 30.0, 0.0, 1.0)
    ack = g.wait(lambda msg: msg.get_type() == "COMMAND_ACK" and _from(msg, APP)
                 and msg.command == ARM_SET_CONFIGURATION, 10.0, "the app's COMMAND_ACK")
    assert ack.result in (mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_IN_PROGRESS)
    g.wait_value("ARM_THETA", lambda v: abs(v - 30.0) < 3.0, 15.0)


def test_attitude_quaternion_is_requested_and_consumed(setup: Setup) -> None:
    from pymavlink import mavutil as mu

    g = setup.gcs

    def yaw_now() -> float:
        att = g.wait(lambda msg: msg.get_type() == "ATTITUDE_QUATERNION"
                     and _from(msg, AUTOPILOT), 10.0, "ATTITUDE_QUATERNION at the GCS")
        return math.atan2(2 * (att.q1 * att.q4 + att.q2 * att.q3),
                          1 - 2 * (att.q3 ** 2 + att.q4 ** 2))

    # the estimate settles for a while after start (DCM, then EKF3's yaw alignment): compare
    # once the vehicle's yaw holds still, so the app's last sample and ours are the same yaw
    yaw_vehicle = yaw_now()
    for _ in for_duration(45.0):
        g.pump(1.0)
        previous, yaw_vehicle = yaw_vehicle, yaw_now()
        if abs(math.remainder(yaw_vehicle - previous, 2 * math.pi)) < math.radians(0.5):
            break
    g.pump(2.0)  # the app's logs flush (the GCS keeps its heartbeat going meanwhile)
    yaw_vehicle = yaw_now()
    tlogs = sorted(setup.log_dir.glob("*mavlink*.tlog"))
    assert tlogs, f"no tlog in {setup.log_dir}"
    seen = 0
    for path in tlogs:
        log = mu.mavlink_connection(str(path), dialect="ardupilotmega")
        while True:
            msg = log.recv_match(type="ATTITUDE_QUATERNION")
            if msg is None:
                break
            seen += _from(msg, AUTOPILOT)
    assert seen > 20, "the app's link received (so requested) ATTITUDE_QUATERNION"
    samples = sorted(setup.log_dir.glob("*samples*.csv"))
    assert samples
    last = samples[-1].read_text().strip().splitlines()[-1].split(",")
    header = samples[-1].read_text().splitlines()[0].split(",")
    col = {name: i for i, name in enumerate(header)}
    w, x, y, z = (float(last[col[f"q_world_base_{c}"]]) for c in "wxyz")
    yaw_base = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    err = math.remainder(yaw_base - yaw_vehicle, 2 * math.pi)
    assert abs(err) < math.radians(10), "the app's base attitude follows the vehicle's yaw"


def _text_since(g: Peer, first: int, needle: str, timeout_s: float) -> None:
    """A STATUSTEXT from the app containing ``needle`` received since message ``first`` (it
    may already have arrived while something else was being waited for)."""
    if any(m.get_type() == "STATUSTEXT" and _from(m, APP) and needle in m.text
           for m in g.seen[first:]):
        return
    g.wait_text(needle, timeout_s)


def test_user_commands_are_rejected_in_missions(setup: Setup) -> None:
    ack = ap.upload(setup.gcs, [MissionItem(mav.MAV_CMD_NAV_WAYPOINT),
                                MissionItem(ARM_SET_CONFIGURATION, 30.0, 0.0, 1.0)])
    assert ack == mav.MAV_MISSION_UNSUPPORTED


PERCH_ITEM_S = 20
CONFIG_ITEM_S = 8
THETA_DEG = 25.0
DO_THETA_DEG = 15.0


def _flight_plan() -> list[MissionItem]:
    lat, lon = round(HOME[0] * 1e7), round(HOME[1] * 1e7)
    rel = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    script = mav.MAV_CMD_NAV_SCRIPT_TIME
    return [
        MissionItem(mav.MAV_CMD_NAV_WAYPOINT, x=lat, y=lon, frame=mav.MAV_FRAME_GLOBAL),  # home
        MissionItem(mav.MAV_CMD_NAV_TAKEOFF, z=5.0, frame=rel),  # 1
        MissionItem(mav.MAV_CMD_NAV_WAYPOINT, x=lat + 900, y=lon, z=5.0, frame=rel),  # 2: 10 m N
        MissionItem(mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, ARM_SET_CONFIGURATION, DO_THETA_DEG,
                    0.0, 1.0, frame=mav.MAV_FRAME_MISSION),  # 3: runs as item 2 starts
        # 4, 5: refused, as the same COMMAND_LONG would be, and move nothing (issue 18)
        MissionItem(mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, ARM_SET_CONFIGURATION, 500.0,
                    0.0, 1.0, frame=mav.MAV_FRAME_MISSION),  # 4: θ 500°
        MissionItem(mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, ARM_SET_CONFIGURATION, 5.0,
                    0.0, -1.0, frame=mav.MAV_FRAME_MISSION),  # 5: a negative move time
        MissionItem(script, nav_script_time_code(ARM_SET_CONFIGURATION), CONFIG_ITEM_S,
                    THETA_DEG, 0.0, frame=mav.MAV_FRAME_MISSION),  # 6: set configuration
        MissionItem(script, nav_script_time_code(ARM_PERCH), PERCH_ITEM_S, 0.25, 30.0,
                    frame=mav.MAV_FRAME_MISSION),  # 7: perch
        MissionItem(mav.MAV_CMD_NAV_LAND, x=lat + 900, y=lon, frame=rel),  # 8
    ]


def _arm_in_auto(g: Peer, timeout_s: float) -> None:
    """AUTO, then arm (AUTO_OPTIONS 7): retried until the pre-arm checks pass (GPS, EKF)."""
    def armed() -> bool:
        g.conn.mav.command_long_send(*AUTOPILOT, mav.MAV_CMD_DO_SET_MODE, 0,
                                     mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3, 0, 0, 0, 0, 0)
        g.conn.mav.command_long_send(*AUTOPILOT, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                     1, 0, 0, 0, 0, 0, 0)
        try:
            ack = g.wait(lambda m: m.get_type() == "COMMAND_ACK" and _from(m, AUTOPILOT)
                         and m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM, 3.0, "arm ACK")
        except AssertionError:
            return False
        if ack.result == mav.MAV_RESULT_ACCEPTED:
            return True
        g.pump(2.0)
        return False

    wait_until(armed, timeout_s, lambda: "SITL to arm in AUTO; its last texts: "
               f"{[m.text for m in g.seen if m.get_type() == 'STATUSTEXT'][-10:]}", poll_s=0.0)


def _armed(m: Any) -> bool:
    return bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)


def test_a_mission_with_payload_items_is_flown_in_auto(setup: Setup) -> None:
    """Take-off, waypoint with DO_SEND_SCRIPT_MESSAGE ARM_SET_CONFIGURATION (θ 15°, then
    θ 500° and a negative move time), NAV_SCRIPT_TIME 34 (θ 25° for 8 s), NAV_SCRIPT_TIME 36
    (perch for 20 s), land: the DO items run as the waypoint starts (and never show in
    MISSION_CURRENT), the two bad ones are refused with a STATUSTEXT and move nothing, the
    arm reaches θ during item 6, perches, releases and stows before item 7's time is up, the
    vehicle lands and disarms, and the payload never raises a failsafe."""
    g = setup.gcs
    first = len(g.seen)
    assert ap.upload(g, _flight_plan()) == mav.MAV_MISSION_ACCEPTED
    _text_since(g, first, "Mission: 9 items downloaded", 20.0)
    mark = len(g.seen)
    _arm_in_auto(g, 120.0)
    _text_since(g, mark, "Mission item 3: set configuration", 90.0)
    i3 = _index_of_text(g, mark, "Mission item 3")
    _text_since(g, i3, "Mission item 4 refused", 15.0)
    _text_since(g, i3, "Mission item 5 refused", 15.0)
    _text_since(g, i3, "Mission item 6: set configuration", 30.0)
    i6 = _index_of_text(g, i3, "Mission item 6")
    texts = [m.text for m in g.seen[i3:i6] if _app_text(m, "refused")]  # the first chunks
    assert any("item 4 refused: theta 500 deg outside" in t for t in texts), texts
    assert any("item 5 refused: move time -1 s outside" in t for t in texts), texts
    thetas = [m.value for m in g.seen[i3:i6] if _value(m, "ARM_THETA")]
    assert any(abs(v - DO_THETA_DEG) < 2.0 for v in thetas), f"θ after item 3: {thetas[::5]}"
    # the refused items moved nothing: θ went to item 3's 15° and stayed there (within what
    # the flight's accelerations bend a 40 g tip), never on towards item 5's 5° or θ max
    settled = thetas[next(i for i, v in enumerate(thetas) if abs(v - DO_THETA_DEG) < 2.0):]
    assert max(abs(v - DO_THETA_DEG) for v in settled) < 5.0, f"θ after item 3: {settled}"
    _text_since(g, i6, "Mission item 7: perch", CONFIG_ITEM_S + 15.0)
    i7 = _index_of_text(g, i6, "Mission item 7")
    thetas = [m.value for m in g.seen[i6:i7] if _value(m, "ARM_THETA")]
    assert any(abs(v - THETA_DEG) < 2.0 for v in thetas), f"θ during item 6: {thetas[::5]}"
    # the perch runs, and the arm is released and stowed before the autopilot leaves item 7
    left = g.wait(lambda m: m.get_type() == "MISSION_CURRENT" and _from(m, AUTOPILOT)
                  and m.seq >= 8, PERCH_ITEM_S + 15.0, "MISSION_CURRENT past item 7")
    i8 = next(i for i in range(len(g.seen) - 1, i7, -1) if g.seen[i] is left)
    states = [m.value for m in g.seen[i7:i8] if _value(m, "ARM_STATE")]
    assert PerchState.PERCHED in states, f"ARM_STATE during the perch item: {sorted(set(states))}"
    after = states[states.index(PerchState.PERCHED):]
    assert PerchState.RELEASE in after and PerchState.STOW in after, after
    assert after[-1] == PerchState.IDLE, f"not stowed before item 7 ended: {after[-5:]}"
    # the vehicle lands and disarms (ArduCopter disarms by itself on the ground)
    g.wait(lambda m: m.get_type() == "HEARTBEAT" and _from(m, AUTOPILOT) and not _armed(m),
           60.0, "the vehicle landed and disarmed")
    current = {m.seq for m in g.seen[mark:] if m.get_type() == "MISSION_CURRENT"
               and _from(m, AUTOPILOT)}
    assert not {3, 4, 5} & current and {2, 6, 7, 8} <= current, \
        f"MISSION_CURRENT showed {current}"
    app_texts = [m.text for m in g.seen[mark:] if m.get_type() == "STATUSTEXT"
                 and _from(m, APP)]
    assert not [t for t in app_texts if "failsafe" in t.lower()], app_texts
    assert not [m for m in g.seen[mark:] if m.get_type() == "HEARTBEAT" and _from(m, APP)
                and m.system_status == mav.MAV_STATE_EMERGENCY]
    assert setup.app.poll() is None, "the app is still running"


def _index_of_text(g: Peer, start: int, needle: str) -> int:
    return next(i for i in range(start, len(g.seen)) if _app_text(g.seen[i], needle))


def _app_text(m: Any, needle: str) -> bool:
    return m.get_type() == "STATUSTEXT" and _from(m, APP) and needle in m.text


def _value(m: Any, name: str) -> bool:
    return m.get_type() == "NAMED_VALUE_FLOAT" and _from(m, APP) and m.name == name
