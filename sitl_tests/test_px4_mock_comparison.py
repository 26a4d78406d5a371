"""One script against PX4 SITL, the mock's PX4 personality and the MAVSDK stand-in's PX4
personality: what the app relies on must come out the same, item by item.

The script, from a companion (1/191) and a GCS (255/190): HEARTBEAT autopilot; the Onboard
link's default streams (ATTITUDE_QUATERNION, HIGHRES_IMU at 50 Hz, MISSION_CURRENT) unasked;
stream requests and their ACKs (and REQUEST_MESSAGE for MISSION_CURRENT: DENIED); MISSION_CURRENT
with no mission; a command to 191 forwarded and not answered by the autopilot; mission storage
(what is refused, what the companion downloads, MISSION_CURRENT's ``total``, no MISSION_ACK for
the companion); then a mission flown (take off, DO_SET_ACTUATOR, waypoint, DO_GRIPPER, land):
MISSION_CURRENT's states and NAV items, each DO item run once its NAV item is reached and re-sent
as COMMAND_LONG to (1, 0) with ``confirmation`` 0 to 3 (PX4's first re-send comes ≈ 1 s after,
the others 0.5 s apart: recorded, not compared), DO_TRIGGER_CONTROL re-sent so at the landing,
the mode and arming in the HEARTBEAT, and STATUSTEXT on the GCS link only (none on the Onboard
link).

Mock against stand-in runs always (≈ 40 s; the stand-in part skips if ``mavsdk`` cannot load).
Against PX4 SITL it needs ``PX4_SITL_RUN_SIH`` (see test_px4_sitl.py) and skips otherwise
(≈ 50 s more). Where MAVSDK cannot do what PX4 does, :data:`STAND_IN_CANNOT` holds what the
stand-in does instead, asserted as such (testsupport/mavsdk_autopilot.py says why).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from itertools import pairwise
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.commands import CMD_ARM_SET_CONFIGURATION
from mavlink_bridge.mission import is_nav_command
from mavlink_bridge.socket_buffers import raise_receive_buffer
from payload_app.sim.mock_px4 import (
    PX4_AUTO_LOITER,
    PX4_AUTO_MISSION,
    TEXT_ARMED,
    TEXT_DISARMED,
    TEXT_EXECUTING,
    TEXT_LANDING_DETECTED,
    TEXT_MISSION_FINISHED,
    TEXT_TAKEOFF_DETECTED,
    MockPx4Autopilot,
    text_climb,
)
from payload_app.sitl import upload as sitl_upload
from testsupport.mavproxy import free_udp_port
from testsupport.missions import from_rows
from testsupport.wait import for_duration

RUN_SIH = os.environ.get("PX4_SITL_RUN_SIH", "")
#: What tells "the default stream" from "the rate asked" without timing the machine: the
#: Onboard link streams ATTITUDE_QUATERNION at 50 Hz unasked, the script asks for 20 Hz. PX4
#: thins its streams when its loop or the link falls behind (14.5 Hz for 20 asked in a
#: clean-clone run on a busy machine), so the bands are wide and do not overlap.
UNASKED_MIN_HZ = 35.0
REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
NAN = float("nan")
#: (command, frame, p1..p4, x, y, z): a waypoint, a grab, a waypoint (near PX4 SITL's home)
STORED_MISSION = [
    (mav.MAV_CMD_NAV_WAYPOINT, REL, 0, 0, 0, NAN, 473978503, 85455956, 5.0),
    (mav.MAV_CMD_DO_GRIPPER, 2, 1, 1, 0, 0, 0, 0, 0.0),
    (mav.MAV_CMD_NAV_WAYPOINT, REL, 0, 0, 0, NAN, 473978503, 85457551, 5.0),
]
#: flown: take off at PX4 SITL's home, set the arm, 12 m north, grab, land there
FLOWN_MISSION = [
    (mav.MAV_CMD_NAV_TAKEOFF, REL, 0, 0, 0, NAN, 473977423, 85455956, 5.0),  # 0
    (mav.MAV_CMD_DO_SET_ACTUATOR, 2, 0.3, 0.0, NAN, NAN, 0, 0, 0.0),  # 1
    (mav.MAV_CMD_NAV_WAYPOINT, REL, 0, 0, 0, NAN, 473978503, 85455956, 5.0),  # 2
    (mav.MAV_CMD_DO_GRIPPER, 2, 1, 1, 0, 0, 0, 0, 0.0),  # 3
    (mav.MAV_CMD_NAV_LAND, REL, 0, 0, 0, NAN, 473978503, 85455956, 0.0),  # 4
]
ASKED_BAND_HZ = (8.0, 30.0)
#: PX4's texts on the flight below (take-off to 5 m), as PX4 SITL sent them to the GCS link
FLIGHT_TEXTS = frozenset({TEXT_ARMED, TEXT_EXECUTING, text_climb(5.0), TEXT_TAKEOFF_DETECTED,
                          TEXT_LANDING_DETECTED, TEXT_MISSION_FINISHED, TEXT_DISARMED})
#: the doubles' NAV items: long enough for a 1 Hz MISSION_CURRENT to show each one
DOUBLE_NAV_LEG_S = 1.5
#: What MAVSDK's server plugins cannot do as PX4 does, and what the stand-in does instead
#: (PX4 and the mock: MAV_MISSION_UNSUPPORTED): MissionRawServer ACKs every item ACCEPTED.
STAND_IN_CANNOT = {"user_item_upload": mav.MAV_MISSION_ACCEPTED}


def _rate(times: list[float], since: float) -> float:
    ts = [t for t in times if t >= since]
    return (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 2 else 0.0


def run_script(companion_url: str, gcs_url: str, system: int = 1, *,
               flight_timeout_s: float = 30.0) -> dict[str, Any]:
    """The script, with the vehicle as MAVLink ``system`` (the companion takes the same)."""
    comp = mavutil.mavlink_connection(companion_url, source_system=system,
                                      source_component=191, dialect="ardupilotmega")
    gcs = mavutil.mavlink_connection(gcs_url, source_system=255, source_component=190,
                                     dialect="ardupilotmega")
    for conn in (comp, gcs):  # 100 datagrams a second: a busy machine must not drop them
        raise_receive_buffer(conn.port)
    got: dict[str, list[tuple[float, Any]]] = {"comp": [], "gcs": []}
    next_hb = 0.0

    def pump(duration_s: float, until: Callable[[], bool] | None = None) -> None:
        nonlocal next_hb
        for _ in for_duration(duration_s):
            if until is not None and until():
                break
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0
                comp.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER,
                                        mav.MAV_AUTOPILOT_INVALID, 0, 0, 4)
                gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4)
            for name, conn in (("comp", comp), ("gcs", gcs)):
                while (m := conn.recv_match(blocking=False)) is not None:
                    if m.get_type() != "BAD_DATA":
                        m._order = len(got[name])  # arrival order on this link
                        got[name].append((now, m))
            time.sleep(0.002)

    def of(name: str, kind: str, since: float = 0.0) -> list[tuple[float, Any]]:
        return [(t, m) for t, m in got[name] if t >= since and m.get_type() == kind
                and (m.get_srcSystem(), m.get_srcComponent()) in ((system, 1), (system, 191))]

    def command(name: str, cmd: int, *params: float, timeout_s: float = 3.0) -> int | None:
        """COMMAND_LONG from ``name`` to the autopilot; its ACK's result (None: none came)."""
        t = time.monotonic()
        p = [*params, *[0.0] * (7 - len(params))]
        (comp if name == "comp" else gcs).mav.command_long_send(system, 1, cmd, 0, *p)
        pump(timeout_s, lambda: any(m.command == cmd for _t, m in of(name, "COMMAND_ACK", t)))
        acks = [m for _t, m in of(name, "COMMAND_ACK", t) if m.command == cmd]
        return int(acks[0].result) if acks else None

    try:
        pump(4.0)
        t1 = time.monotonic()
        hb = [m for _t, m in of("comp", "HEARTBEAT") if m.get_srcComponent() == 1]
        mc = [m for _t, m in of("comp", "MISSION_CURRENT")]
        out: dict[str, Any] = {
            "autopilot": hb[-1].autopilot if hb else None,
            # on the ground: MAV_TYPE_QUADROTOR, base mode 29, MAV_STATE_STANDBY
            "heartbeat_type_base_status": (hb[-1].type, hb[-1].base_mode,
                                           hb[-1].system_status) if hb else None,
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
            "mission_state_no_mission": mc[-1].mission_state if mc else None,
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
        # the app asks for one MISSION_CURRENT at start and waits for the ACK (any result)
        # before its next request: an autopilot that stays silent delays them by 3 retries
        out["request_message_mission_current"] = command(
            "comp", mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_MISSION_CURRENT)
        t2 = time.monotonic()
        gcs.mav.command_long_send(system, 191, CMD_ARM_SET_CONFIGURATION, 0, 10.0, 0, 1.0,
                                  0, 0, 0, 0)
        pump(1.5)
        out["command_to_191_forwarded"] = any(
            m.command == CMD_ARM_SET_CONFIGURATION
            and (m.target_system, m.target_component) == (system, 191)
            for _t, m in got["comp"][:] if m.get_type() == "COMMAND_LONG" and _t >= t2)
        out["autopilot_answered_for_191"] = any(
            m.command == CMD_ARM_SET_CONFIGURATION for _t, m in of("gcs", "COMMAND_ACK", t2)
            if m.get_srcComponent() == 1)

        # mission storage: a GCS uploads (the product's upload, driven through the
        # recorder's pump: what it reads is recorded as the rest), the companion downloads
        class RecordedGcs:
            def __init__(self) -> None:
                self.conn, self.read = gcs, len(got["gcs"])

            def pump(self, duration_s: float = 0.05) -> list[Any]:
                pump(duration_s)
                new = [m for _t, m in got["gcs"][self.read:]]
                self.read = len(got["gcs"])
                return new

        def upload(rows: list[tuple[Any, ...]]) -> int:
            return sitl_upload(RecordedGcs(), from_rows(rows), target=(system, 1),
                               timeout_s=10.0)

        def download() -> list[int] | None:
            t = time.monotonic()
            comp.mav.mission_request_list_send(system, 1, 0)
            commands: dict[int, int] = {}
            for _ in for_duration(10.0):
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

        out["user_item_upload"] = upload(
            [(CMD_ARM_SET_CONFIGURATION, 2, 20.0, 0, 1.0, 0, 0, 0, 0.0)])
        t3 = time.monotonic()
        out["mission_upload"] = upload(STORED_MISSION)
        out["companion_download"] = download()
        pump(1.5)
        after = of("comp", "MISSION_CURRENT", time.monotonic() - 1.2)
        out["total_after_upload"] = after[-1][1].total if after else None
        out["state_after_upload"] = after[-1][1].mission_state if after else None
        out["companion_heard_the_gcs_upload_ack"] = bool(
            [m for _t, m in got["comp"] if _t >= t3 and m.get_type() == "MISSION_ACK"
             and m.get_srcComponent() == 1 and m.target_component != 191])
        out.update(_fly(upload, command, pump, of, flight_timeout_s))
        return out
    finally:
        comp.close()
        gcs.close()


def _fly(upload: Any, command: Any, pump: Any, of: Any, timeout_s: float) -> dict[str, Any]:
    """Upload :data:`FLOWN_MISSION`, arm (again until accepted: PX4 waits for its pre-flight
    checks), AUTO.MISSION, until MISSION_CURRENT says complete; what the companion saw."""
    out: dict[str, Any] = {"flown_upload": upload(FLOWN_MISSION)}
    pump(1.5)
    t_arm = time.monotonic()
    armed = None
    for _ in for_duration(60.0):
        if armed == mav.MAV_RESULT_ACCEPTED:
            break
        armed = command("gcs", mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if armed != mav.MAV_RESULT_ACCEPTED:
            pump(1.0)
    out["armed"] = armed
    # AUTO.MISSION: base mode custom (+ armed), main mode 4 (AUTO), sub mode 4 (MISSION)
    out["mission_mode_set"] = command("gcs", mav.MAV_CMD_DO_SET_MODE, 1 | 128, 4, 4)
    t0 = time.monotonic()

    def complete() -> bool:
        return any(m.mission_state == 5 for _t, m in of("comp", "MISSION_CURRENT", t0))

    pump(timeout_s, complete)
    pump(2.5)  # the landing's re-sends: confirmation 3 comes 2 s after the first
    mc = [m for _t, m in of("comp", "MISSION_CURRENT", t0)]
    states = [m.mission_state for m in mc]
    seqs = [m.seq for m in mc if m.mission_state == 3]
    # from the first active one: a MISSION_CURRENT "not started" (2) sent as the mode changed
    # may come before it or not (PX4, one fresh-clone run in four)
    active = states[states.index(3):] if 3 in states else states
    out["mission_states"] = [s for i, s in enumerate(active) if i == 0 or active[i - 1] != s]
    out["nav_items_current"] = sorted({s for s in seqs if is_nav_command(FLOWN_MISSION[s][0])})
    out["current_never_goes_back"] = all(a <= b for a, b in pairwise(seqs))
    last = mc[-1] if mc else None
    out["last_mission_current"] = (last.seq, last.total, last.mission_state,
                                   last.mission_mode) if last else None
    # each DO item: re-sent to (1, 0) with confirmation 0..3; run while MISSION_CURRENT showed
    # the NAV item before it or the DO item itself (PX4 makes it current a moment before it
    # sends the COMMAND_LONG: a 1 Hz tick caught seq 1 first in one run), and every
    # MISSION_CURRENT after it on that item or beyond: run when the NAV item was reached, not
    # as it started (ArduPilot's rule would show the NAV item for its whole leg after it)
    runs = []
    for seq, item in enumerate(FLOWN_MISSION):
        if is_nav_command(item[0]):
            continue
        longs = [(t, m) for t, m in of("comp", "COMMAND_LONG", t0)
                 if m.get_srcComponent() == 1 and m.command == item[0]]
        if not longs:
            runs.append((item[0], None))
            continue
        # in the order the companion received them (one pump pass shares a timestamp)
        seen = [m for _t, m in of("comp", "MISSION_CURRENT", t0) + of("comp", "COMMAND_LONG", t0)]
        seen.sort(key=lambda m: m._order)
        i_run = seen.index(longs[0][1])
        before = [m.seq for m in seen[:i_run] if m.get_type() == "MISSION_CURRENT"]
        later = [m.seq for m in seen[i_run:] if m.get_type() == "MISSION_CURRENT"]
        nav_before = max(s for s in range(seq) if is_nav_command(FLOWN_MISSION[s][0]))
        # PX4 sends the COMMAND_LONG and MISSION_CURRENT from different loops: the 1 Hz
        # MISSION_CURRENT may show the next NAV item a moment before the DO item's command
        # arrives (seen in a clean-clone run); run as the NAV item before it *started* would
        # have shown that item or nothing
        nav_after = min(s for s in range(seq + 1, len(FLOWN_MISSION))
                        if is_nav_command(FLOWN_MISSION[s][0]))
        runs.append((item[0], {
            # p1..p4 as the item holds them (NaN kept: DO_SET_ACTUATOR's unused outputs)
            "params": tuple(f"{getattr(longs[0][1], f'param{i}'):.3g}" for i in range(1, 5)),
            "targets": sorted({(m.target_system, m.target_component) for _t, m in longs}),
            "confirmations": _first_and_last(longs),
            "run_after_its_nav_item": bool(before) and nav_before <= before[-1] <= nav_after,
            "then_current_at_or_beyond": bool(later) and later[0] >= seq}))
    out["do_items"] = runs
    landing = [(t, m) for t, m in of("comp", "COMMAND_LONG", t0) if m.get_srcComponent() == 1
               and m.command == mav.MAV_CMD_DO_TRIGGER_CONTROL]
    out["landing_resent"] = {
        "targets": sorted({(m.target_system, m.target_component) for _t, m in landing}),
        "confirmations": _first_and_last(landing)}
    out["statustext_on_companion"] = sorted({
        m.text for _t, m in of("comp", "STATUSTEXT", t0) if m.get_srcComponent() == 1})
    # PX4's flight texts (an arming refused while its checks run adds "Arming denied" texts on
    # a slow machine, which the doubles do not model: not compared)
    out["statustext_on_gcs"] = sorted({
        m.text for _t, m in of("gcs", "STATUSTEXT", t_arm - 1.5)
        if m.get_srcComponent() == 1 and m.text in FLIGHT_TEXTS})
    hbs = [m for _t, m in of("comp", "HEARTBEAT", t_arm - 1.5) if m.get_srcComponent() == 1]
    modes = [(m.custom_mode, bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)) for m in hbs]
    out["armed_status"] = sorted({m.system_status for m in hbs
                                  if m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED})
    out["first_mode"] = modes[0] if modes else None
    out["armed_in_mission_seen"] = (PX4_AUTO_MISSION, True) in modes
    out["last_mode"] = modes[-1] if modes else None
    return out


def _first_and_last(longs: list[tuple[float, Any]]) -> tuple[int, int] | None:
    """The first and last ``confirmation`` of a re-sent command: (0, 3) when it was sent and
    re-sent 3 times (a re-send lost to a busy machine in between changes nothing). PX4's
    timing (the first re-send ≈ 1 s after, then every 0.5 s, recorded on PX4 SITL:
    ``mock_px4.FIRST_RESEND_S``) is not compared: a busy machine shifts it."""
    seen = [int(m.confirmation) for _t, m in longs]
    return (min(seen), max(seen)) if seen else None


def _mock_results() -> dict[str, Any]:
    ap = MockPx4Autopilot(companion="udpin:127.0.0.1:0", gcs=("udpin:127.0.0.1:0",),
                          nav_leg_s=DOUBLE_NAV_LEG_S)
    ap.start()
    try:
        return run_script(f"udpout:127.0.0.1:{ap.companion_port}",
                          f"udpout:127.0.0.1:{ap.link_port('gcs')}")
    finally:
        ap.stop()


def _stand_in_results() -> tuple[dict[str, Any], int]:
    """The script against the stand-in, and the uploads it counted as refused by PX4."""
    try:
        from testsupport.mavsdk_autopilot import MavsdkAutopilot
    except Exception as exc:  # the native library missing raises at import time
        pytest.skip(f"mavsdk cannot be imported ({type(exc).__name__}: {exc})")
    gcs_port = free_udp_port()
    ap = MavsdkAutopilot("udpin://127.0.0.1:0", [f"udpin://127.0.0.1:{gcs_port}"],
                         personality="px4", nav_leg_s=DOUBLE_NAV_LEG_S)
    try:
        ap.start()
    except Exception as exc:  # libcmavsdk failing to start is an environment problem
        pytest.skip(f"MAVSDK's autopilot side cannot start ({type(exc).__name__}: {exc})")
    try:
        out = run_script(f"udpout:127.0.0.1:{ap.companion_port}",
                         f"udpout:127.0.0.1:{gcs_port}")
        return out, ap.refused_uploads
    finally:
        ap.stop()


@pytest.fixture(scope="module")
def mock() -> dict[str, Any]:
    return _mock_results()


@pytest.fixture(scope="module")
def stand_in() -> tuple[dict[str, Any], int]:
    return _stand_in_results()


def _as_px4_would(stand_in: dict[str, Any]) -> dict[str, Any]:
    """The stand-in's results with what MAVSDK cannot do checked and set to PX4's value."""
    out = dict(stand_in)
    for key, value in STAND_IN_CANNOT.items():
        assert out[key] == value, (key, out[key])
        out[key] = mav.MAV_MISSION_UNSUPPORTED
    return out


def test_the_mavsdk_stand_in_matches_the_mocks_px4_personality(
        mock: dict[str, Any], stand_in: tuple[dict[str, Any], int]) -> None:
    results, refused = stand_in
    print(f"\nmock:     {mock}\nstand-in: {results}")
    assert mock["autopilot"] == mav.MAV_AUTOPILOT_PX4, mock
    assert refused == 1, "the USER item upload, which PX4 refuses, was counted"
    assert _as_px4_would(results) == mock


def test_px4_sitl_matches_the_mock_and_the_stand_in(
        mock: dict[str, Any], stand_in: tuple[dict[str, Any], int], tmp_path: Path) -> None:
    if not RUN_SIH:
        pytest.skip("PX4_SITL_RUN_SIH is not set: no PX4 SITL to compare the mock and the "
                    "stand-in with (set it to PX4's run-sih, e.g. ../shared/px4/run-sih)")
    from sitl_tests.test_px4_sitl import Px4, _instance, px4_system_id

    px4 = Px4(tmp_path / "px4", _instance())
    try:
        px4.start()
        time.sleep(3.0)  # PX4's first HEARTBEAT comes at about 1.5 s
        real = run_script(f"udpout:127.0.0.1:{14580 + px4.instance}",
                          f"udpout:127.0.0.1:{18570 + px4.instance}",
                          system=px4_system_id(px4.instance), flight_timeout_s=90.0)
    finally:
        px4.stop()
    print(f"\nmock: {mock}\nPX4:  {real}")
    assert real["autopilot"] == mav.MAV_AUTOPILOT_PX4, real
    assert real["first_mode"] == (PX4_AUTO_LOITER, False), real
    assert mock == real
    assert _as_px4_would(stand_in[0]) == real
