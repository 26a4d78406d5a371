"""The same script against the mock's PX4 personality and against PX4 SITL: what the app relies
on must come out the same (HEARTBEAT autopilot, the Onboard link's default streams including
HIGHRES_IMU, stream requests and their ACKs, MISSION_CURRENT with no mission, command
forwarding to 191, mission storage: what is refused, what a companion downloads,
MISSION_CURRENT's total, no MISSION_ACK for the companion).

Needs ``PX4_SITL_RUN_SIH`` (see test_px4_sitl.py); skips otherwise. ≈ 25 s.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from payload_app.sim.mock_px4 import MockPx4Autopilot
from sitl_tests.test_px4_sitl import Px4, _instance, px4_system_id  # skips the module without PX4

#: What tells "the default stream" from "the rate asked" without timing the machine: the
#: Onboard link streams ATTITUDE_QUATERNION at 50 Hz unasked, the script asks for 20 Hz. PX4
#: thins its streams when its loop or the link falls behind (14.5 Hz for 20 asked in a
#: clean-clone run on a busy machine), so the bands are wide and do not overlap.
UNASKED_MIN_HZ = 35.0
REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
#: (command, frame, p1..p4, x, y, z): a waypoint, a grab, a waypoint (near PX4 SITL's home)
STORED_MISSION = [
    (mav.MAV_CMD_NAV_WAYPOINT, REL, 0, 0, 0, float("nan"), 473978503, 85455956, 5.0),
    (mav.MAV_CMD_DO_GRIPPER, 2, 1, 1, 0, 0, 0, 0, 0.0),
    (mav.MAV_CMD_NAV_WAYPOINT, REL, 0, 0, 0, float("nan"), 473978503, 85457551, 5.0),
]
ASKED_BAND_HZ = (8.0, 30.0)


def _rate(times: list[float], since: float) -> float:
    ts = [t for t in times if t >= since]
    return (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 2 else 0.0


def run_script(companion_url: str, gcs_url: str, system: int = 1) -> dict[str, Any]:
    """The script, with the vehicle as MAVLink ``system`` (the companion takes the same)."""
    comp = mavutil.mavlink_connection(companion_url, source_system=system,
                                      source_component=191, dialect="ardupilotmega")
    gcs = mavutil.mavlink_connection(gcs_url, source_system=255, source_component=190,
                                     dialect="ardupilotmega")
    got: dict[str, list[tuple[float, Any]]] = {"comp": [], "gcs": []}
    next_hb = 0.0

    def pump(duration_s: float) -> None:
        nonlocal next_hb
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0
                comp.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER,
                                        mav.MAV_AUTOPILOT_INVALID, 0, 0, 4)
                gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4)
            for name, conn in (("comp", comp), ("gcs", gcs)):
                while (m := conn.recv_match(blocking=False)) is not None:
                    if m.get_type() != "BAD_DATA":
                        got[name].append((now, m))
            time.sleep(0.002)

    def of(name: str, kind: str, since: float = 0.0) -> list[tuple[float, Any]]:
        return [(t, m) for t, m in got[name] if t >= since and m.get_type() == kind
                and (m.get_srcSystem(), m.get_srcComponent()) in ((system, 1), (system, 191))]

    try:
        pump(4.0)
        t1 = time.monotonic()
        hb = [m for _t, m in of("comp", "HEARTBEAT") if m.get_srcComponent() == 1]
        mc = [m for _t, m in of("comp", "MISSION_CURRENT")]
        out: dict[str, Any] = {
            "autopilot": hb[-1].autopilot if hb else None,
            "att_q_unasked_50hz": _rate([t for t, _m in of("comp", "ATTITUDE_QUATERNION")],
                                        t1 - 2.0) > UNASKED_MIN_HZ,
            "mission_current_unasked": bool(mc),
            # the accelerometer the app uses for the self-load (issue 12): body FRD specific
            # force in m/s², z ≈ −g at rest and level
            "highres_imu_unasked_50hz": _rate([t for t, _m in of("comp", "HIGHRES_IMU")],
                                              t1 - 2.0) > UNASKED_MIN_HZ,
            "highres_imu_z_is_minus_g": bool(of("comp", "HIGHRES_IMU")) and all(
                -10.4 < m.zacc < -9.2 for _t, m in of("comp", "HIGHRES_IMU", t1 - 2.0)),
            "mission_current_total_no_mission": mc[-1].total if mc else None,
        }
        comp.mav.command_long_send(system, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                   mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 50_000, 0, 0, 0, 0, 0)
        pump(0.5)
        comp.mav.command_long_send(system, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                   mav.MAVLINK_MSG_ID_MISSION_CURRENT, 1e6, 0, 0, 0, 0, 0)
        pump(0.5)
        # what the app asks for an arm with mass: HIGHRES_IMU at ATT_RATE_HZ
        comp.mav.command_long_send(system, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                   mav.MAVLINK_MSG_ID_HIGHRES_IMU, 50_000, 0, 0, 0, 0, 0)
        pump(3.0)
        acks = [m for _t, m in of("comp", "COMMAND_ACK", t1)
                if m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL]
        out["interval_acks"] = [int(m.result) for m in acks]
        out["att_q_asked_20hz"] = ASKED_BAND_HZ[0] <= _rate(
            [t for t, _m in of("comp", "ATTITUDE_QUATERNION")],
            time.monotonic() - 2.0) <= ASKED_BAND_HZ[1]
        out["highres_imu_asked_20hz"] = ASKED_BAND_HZ[0] <= _rate(
            [t for t, _m in of("comp", "HIGHRES_IMU")],
            time.monotonic() - 2.0) <= ASKED_BAND_HZ[1]
        t2 = time.monotonic()
        gcs.mav.command_long_send(system, 191, 31010, 0, 10.0, 0, 1.0, 0, 0, 0, 0)
        pump(1.5)
        out["command_to_191_forwarded"] = any(
            m.command == 31010 and (m.target_system, m.target_component) == (system, 191)
            for _t, m in got["comp"][:] if m.get_type() == "COMMAND_LONG" and _t >= t2)
        out["autopilot_answered_for_191"] = any(
            m.command == 31010 for _t, m in of("gcs", "COMMAND_ACK", t2)
            if m.get_srcComponent() == 1)

        # mission storage: a GCS uploads, the companion downloads what was stored
        def upload(items: list[tuple[Any, ...]]) -> int | None:
            t = time.monotonic()
            gcs.mav.mission_count_send(system, 1, len(items), 0)
            sent: set[int] = set()
            while time.monotonic() < t + 10.0:
                pump(0.05)
                for _t, m in of("gcs", "MISSION_REQUEST_INT", t):
                    if m.seq not in sent and m.seq < len(items):
                        sent.add(m.seq)
                        cmd, frame, p1, p2, p3, p4, x, y, z = items[m.seq]
                        gcs.mav.mission_item_int_send(system, 1, m.seq, frame, cmd, 0, 1, p1,
                                                      p2, p3, p4, x, y, z, 0)
                if acks := of("gcs", "MISSION_ACK", t):
                    return int(acks[-1][1].type)
            return None

        def download() -> list[int] | None:
            t = time.monotonic()
            comp.mav.mission_request_list_send(system, 1, 0)
            commands: dict[int, int] = {}
            while time.monotonic() < t + 10.0:
                pump(0.05)
                counts = of("comp", "MISSION_COUNT", t)
                if not counts:
                    continue
                count = counts[0][1].count
                for _t, m in of("comp", "MISSION_ITEM_INT", t):
                    commands.setdefault(m.seq, m.command)
                if len(commands) == count:
                    comp.mav.mission_ack_send(system, 1, 0, 0)
                    return [commands[i] for i in range(count)]
                comp.mav.mission_request_int_send(system, 1, len(commands), 0)
            return None

        out["user_item_upload"] = upload([(31010, 2, 20.0, 0, 1.0, 0, 0, 0, 0.0)])
        t3 = time.monotonic()
        out["mission_upload"] = upload(STORED_MISSION)
        out["companion_download"] = download()
        pump(1.5)
        after = of("comp", "MISSION_CURRENT", time.monotonic() - 1.2)
        out["total_after_upload"] = after[-1][1].total if after else None
        out["companion_heard_the_gcs_upload_ack"] = bool(
            [m for _t, m in got["comp"] if _t >= t3 and m.get_type() == "MISSION_ACK"
             and m.get_srcComponent() == 1 and m.target_component != 191])
        return out
    finally:
        comp.close()
        gcs.close()


def test_the_mocks_px4_personality_matches_px4_sitl(tmp_path: Path) -> None:
    ap = MockPx4Autopilot(companion="udpin:127.0.0.1:0", gcs=("udpin:127.0.0.1:0",))
    ap.start()
    try:
        mock = run_script(f"udpout:127.0.0.1:{ap.companion_port}",
                          f"udpout:127.0.0.1:{ap.link_port('gcs')}")
    finally:
        ap.stop()
    px4 = Px4(tmp_path / "px4", _instance())
    try:
        px4.start()
        time.sleep(3.0)  # PX4's first HEARTBEAT comes at about 1.5 s
        real = run_script(f"udpout:127.0.0.1:{14580 + px4.instance}",
                          f"udpout:127.0.0.1:{18570 + px4.instance}",
                          system=px4_system_id(px4.instance))
    finally:
        px4.stop()
    print(f"\nmock: {mock}\nPX4:  {real}")
    assert real["autopilot"] == mav.MAV_AUTOPILOT_PX4, real
    assert mock == real
