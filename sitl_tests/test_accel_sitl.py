"""The accelerometer streams the app asks for (issue 12), against the mocked autopilot and
against ArduCopter SITL, on the companion's link (SERIAL1): nothing before the request; then
for HIGHRES_IMU (105), SCALED_IMU (26) and RAW_IMU (27) the same ACK, the rate asked on the
autopilot's own clock, the units (m/s² float; mG int16), the frame (body FRD specific force:
z ≈ −g at rest and level), the time base (HIGHRES_IMU ``time_usec`` on the clock of
ATTITUDE_QUATERNION's ``time_boot_ms``), and the stream stopping when asked.

Then the app itself (an arm with a tip mass) on SERIAL2 of the same SITL: the acceleration its
samples carry is ≈ 0 at rest. The mock half always runs; the SITL half needs
``ARDUPILOT_SITL_BIN`` (it skips with the reason otherwise). ≈ 45 s with SITL.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from estimation.replay import read_log_arrays
from payload_app.sim.mock_autopilot import MockAutopilot
from payload_app.sim.vehicle_motion import HoverMotion
from sitl_tests import ardupilot as ap
from testsupport.harness import REPO, app_env, supervised_app, write_config
from testsupport.peer import Peer
from testsupport.wait import wait_until

COMPANION = (1, 191)
G = 9.80665
#: (message id, interval asked (µs)): what the app asks (HIGHRES_IMU at ATT_RATE_HZ) and its
#: fallback, plus RAW_IMU, which ArduPilot also encodes in mG
REQUESTS = [(mav.MAVLINK_MSG_ID_HIGHRES_IMU, 40_000), (mav.MAVLINK_MSG_ID_SCALED_IMU, 100_000),
            (mav.MAVLINK_MSG_ID_RAW_IMU, 100_000)]
IMU_TYPES = ["HIGHRES_IMU", "SCALED_IMU", "RAW_IMU"]


def _from_autopilot(m: Any) -> bool:
    return (m.get_srcSystem(), m.get_srcComponent()) == ap.AUTOPILOT


def _stamp_s(m: Any) -> float:
    return m.time_usec * 1e-6 if hasattr(m, "time_usec") else m.time_boot_ms * 1e-3


def _interval(g: Peer, msgid: int, interval_us: float) -> int:
    g.conn.mav.command_long_send(*ap.AUTOPILOT, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msgid,
                                 interval_us, 0, 0, 0, 0, 0)
    return int(g.wait(lambda m: m.get_type() == "COMMAND_ACK" and _from_autopilot(m)
                      and m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL, 5.0,
                      "SET_MESSAGE_INTERVAL's ACK").result)


def run_script(g: Peer) -> dict[str, Any]:
    """What the comparison looks at (plain values, so mock and SITL compare with ==)."""
    out: dict[str, Any] = {}
    before = [m for m in g.pump(1.5) if m.get_type() in IMU_TYPES]
    out["streamed before asked"] = sorted({m.get_type() for m in before})
    for msgid, interval_us in REQUESTS:
        name = mav.mavlink_map[msgid].msgname
        ack = _interval(g, msgid, interval_us)
        got = [m for m in g.pump(3.0) if m.get_type() == name and _from_autopilot(m)]
        r: dict[str, Any] = {"ack": ack, "at least 10": len(got) >= 10}
        if len(got) >= 3:
            dt = statistics.median(b - a for a, b in zip(map(_stamp_s, got),
                                                         map(_stamp_s, got[1:]), strict=False))
            r["rate honoured (±25 %)"] = abs(dt * 1e6 / interval_us - 1.0) <= 0.25
            z = [m.zacc for m in got]
            xy = [max(abs(m.xacc), abs(m.yacc)) for m in got]
            if name == "HIGHRES_IMU":  # float m/s²
                r["z ≈ −g (m/s²)"] = all(-G - 0.6 < v < -G + 0.6 for v in z)
                r["x, y small (m/s²)"] = max(xy) < 1.0
                r["accel and gyro fields updated"] = all(
                    m.fields_updated & 0x3F == 0x3F for m in got)
                r["ids"] = sorted({m.id for m in got})
            else:  # int16 mG
                r["z ≈ −1000 (mG)"] = all(-1060 < v < -940 for v in z)
                r["x, y small (mG)"] = max(xy) < 100
        out[name] = r
    # the time base: HIGHRES_IMU.time_usec and ATTITUDE_QUATERNION.time_boot_ms, one clock
    _interval(g, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 40_000)
    _interval(g, mav.MAVLINK_MSG_ID_HIGHRES_IMU, 40_000)
    msgs = g.pump(1.5)
    imu = [m.time_usec * 1e-3 for m in msgs if m.get_type() == "HIGHRES_IMU"]
    att = [m.time_boot_ms for m in msgs if m.get_type() == "ATTITUDE_QUATERNION"]
    out["highres_imu on the attitude's boot clock (±200 ms)"] = bool(imu and att) and abs(
        imu[-1] - att[-1]) < 200.0
    for msgid, _ in REQUESTS:
        out[f"stop {msgid} ack"] = _interval(g, msgid, -1)
    g.pump(0.5)
    out["streamed after stopped"] = sorted({m.get_type() for m in g.pump(1.0)
                                            if m.get_type() in IMU_TYPES})
    return out


def _companion(url: str) -> Peer:
    conn = mavutil.mavlink_connection(url, source_system=COMPANION[0],
                                      source_component=COMPANION[1], dialect="ardupilotmega",
                                      autoreconnect=True)
    g = Peer(conn)
    g.wait(lambda m: m.get_type() == "HEARTBEAT" and _from_autopilot(m), 60.0,
           "the autopilot's HEARTBEAT on the companion link")
    return g


@pytest.fixture(scope="module")
def mock_script() -> Iterator[dict[str, Any]]:
    # at rest, level: as SITL sits on the ground before take-off
    with MockAutopilot(companion="tcpin:127.0.0.1:0", gcs=(),
                       motion=HoverMotion(wobble_deg=0.0, yaw_wander_deg=0.0)) as mock:
        g = _companion(mock.companion_url)
        try:
            yield run_script(g)
        finally:
            g.conn.close()


@pytest.fixture(scope="module")
def sitl(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[ap.Sitl, Peer]]:
    binary = ap.sitl_bin_or_skip()
    # SERIAL2 (5763 + 10·I) for the app in the last test, MAVLink 2 like SERIAL1
    s = ap.start_sitl(binary, tmp_path_factory.mktemp("sitl-accel"),
                      params=ap.SITL_PARAMS + "SERIAL2_PROTOCOL 2\n")
    try:
        gcs = ap.connect_gcs(s)  # first: SITL opens SERIAL1 only after SERIAL0 has a client
        gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and _from_autopilot(m), 60.0,
                 "the autopilot's HEARTBEAT on 5760")
        try:
            yield s, gcs
        finally:
            gcs.conn.close()
    finally:
        s.stop()


@pytest.fixture(scope="module")
def sitl_script(sitl: tuple[ap.Sitl, Peer]) -> dict[str, Any]:
    g = _companion(f"tcp:127.0.0.1:{sitl[0].companion_port}")
    try:
        return run_script(g)
    finally:
        g.conn.close()


def test_the_mock_streams_the_accelerometer_as_asked(mock_script: dict[str, Any]) -> None:
    print(f"\nmock: {mock_script}")
    assert mock_script["streamed before asked"] == []
    for _msgid, _ in REQUESTS:
        r = mock_script[mav.mavlink_map[_msgid].msgname]
        assert r["ack"] == mav.MAV_RESULT_ACCEPTED and all(
            v for k, v in r.items() if k not in ("ack", "ids")), r
    assert mock_script["streamed after stopped"] == []


def test_the_mock_streams_the_accelerometer_as_ardupilot_sitl_does(
        mock_script: dict[str, Any], sitl_script: dict[str, Any]) -> None:
    print(f"\nmock: {mock_script}\nSITL: {sitl_script}")
    assert mock_script == sitl_script


def test_the_app_turns_ardupilots_accelerometer_into_the_bases_acceleration(
        sitl: tuple[ap.Sitl, Peer], tmp_path: Path) -> None:
    """The app (emulated rig, a 40 g tip mass) on SERIAL2 of the same SITL, at rest on the
    ground: its samples carry a ≈ 0 (a wrong sign or frame would read ≈ 2 g)."""
    s, gcs = sitl
    port = s.companion_port + 1  # SERIAL2
    wait_until(lambda: not ap.port_free(port), 30.0, "SERIAL2 listening", poll_s=0.1)
    cfg = write_config(tmp_path, f"tcp:127.0.0.1:{port}", "[arm]\ntip_mass_kg = 0.04\n")
    err = (tmp_path / "app.err").open("w")
    proc = subprocess.Popen([sys.executable, "-m", "payload_app", "run", "--config", str(cfg),
                             "--log-level", "INFO"], cwd=REPO, env=app_env(tmp_path),
                            stdout=subprocess.DEVNULL, stderr=err, text=True)
    with supervised_app(proc, lambda: gcs.wait(
            lambda m: m.get_type() == "STATUSTEXT" and m.get_srcComponent() == 191
            and "Arm ready" in m.text, 60.0, "the app's Arm ready")):
        gcs.pump(3.0)
    err.close()
    logs = sorted((tmp_path / "logs").glob("continuum-samples-*.csv"))
    assert logs, "no sample log"
    a = read_log_arrays(logs[-1]).accel_world_mps2
    assert a is not None
    fresh = a[np.isfinite(a).all(axis=1)]
    assert len(fresh) >= 100, f"{len(fresh)} of {len(a)} samples had an acceleration"
    norms = np.linalg.norm(fresh, axis=1)
    print(f"\napp on SITL: {len(fresh)} of {len(a)} samples with an acceleration, |a| median "
          f"{np.median(norms):.3f} m/s², p95 {np.percentile(norms, 95):.3f} m/s²")
    assert float(np.median(norms)) < 0.5, f"median |a| {np.median(norms):.2f} m/s² at rest"
