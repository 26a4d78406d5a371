"""End to end: perching on command, payload items of a mission, SIGTERM — from outside only."""

from __future__ import annotations

import math
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.commands import CMD_ARM_PERCH, CMD_ARM_SET_CONFIGURATION
from payload_app.perch import PerchState
from payload_app.sim.mock_autopilot import MissionItem
from testsupport.harness import App, running_app
from testsupport.missions import upload, with_home

FORCE_TOLERANCE = 0.2  # relative, estimated vs the plant's true force


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[App]:
    with running_app(tmp_path_factory.mktemp("perch")) as a:
        yield a


def test_a_perch_command_reaches_perched_with_the_true_contact_force(app: App) -> None:
    g = app.gcs
    g.command(CMD_ARM_PERCH, 1, 0.25, 30.0, 0.0)
    ack = g.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == CMD_ARM_PERCH, 5.0,
                 "first ACK")
    assert ack.result == mav.MAV_RESULT_IN_PROGRESS
    g.wait_text("contact detected", 20.0)
    final = g.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == CMD_ARM_PERCH
                   and m.result != mav.MAV_RESULT_IN_PROGRESS, 10.0, "final ACK")
    assert final.result == mav.MAV_RESULT_ACCEPTED
    g.wait_value("ARM_STATE", lambda v: v == PerchState.PERCHED, 5.0)
    g.pump(1.0)  # settle, then compare the estimate with the plant's truth
    estimated = g.latest_value("ARM_FMAG")
    true = g.latest_value("SIM_FTRU")
    assert estimated is not None and true is not None and true > 0.3
    assert abs(estimated - true) <= FORCE_TOLERANCE * true
    assert g.latest_value("ARM_CONT") == 1.0


def test_a_release_command_unwraps_and_stows(app: App) -> None:
    g = app.gcs
    g.command(CMD_ARM_PERCH, 2)
    g.wait_value("ARM_STATE", lambda v: v == PerchState.RELEASE, 5.0)
    g.wait_value("ARM_STATE", lambda v: v == PerchState.STOW, 10.0)
    g.wait_value("ARM_STATE", lambda v: v == PerchState.IDLE, 10.0)
    g.wait_value("ARM_THETA", lambda v: abs(v) < 1.0, 5.0)
    g.wait_value("ARM_CONT", lambda v: v == 0.0, 5.0)


def test_mission_payload_items_run_in_order_as_the_mission_progresses(app: App) -> None:
    g = app.gcs
    items = [
        MissionItem(command=mav.MAV_CMD_NAV_TAKEOFF, z=5.0),
        MissionItem(command=mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, param1=CMD_ARM_SET_CONFIGURATION,
                    param2=20.0, param3=0.0, param4=1.0),
        MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT, param1=2.0),
        MissionItem(command=mav.MAV_CMD_DO_SET_SERVO, param1=9, param2=1500),
        MissionItem(command=mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, param1=CMD_ARM_SET_CONFIGURATION,
                    param2=10.0, param3=90.0, param4=1.0),
        MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT, param1=2.0),
    ]
    upload_and_wait_downloaded(g, items, "items downloaded")
    start = g.mark()
    g.conn.mav.command_long_send(1, 1, mav.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)
    # item 5's text first: at the straight pose the stowed arm's δ is undefined and may read
    # 90° by chance, and θ passes 10° on its way to item 2's 20° (a CI run waited on both and
    # checked before item 2 had finished)
    item5 = g.wait_text("Mission item 5", 25.0, since=start)
    g.wait(lambda m: m.get_type() == "NAMED_VALUE_FLOAT" and g.from_app(m)
           and m.name == "ARM_THETA" and abs(m.value - 10.0) < 1.0, 5.0, "θ of item 5")
    g.wait_value("ARM_DELTA", lambda v: abs(v - 90.0) < 2.0, 5.0)
    i5 = g.seen.index(item5)
    before = [m for m in g.seen[start:i5] if m.get_type() == "NAMED_VALUE_FLOAT"
              and g.from_app(m) and m.name == "ARM_THETA"]
    texts = [m.text for m in g.seen[start:i5] if m.get_type() == "STATUSTEXT" and g.from_app(m)]
    assert any(t.startswith("Mission item 2") for t in texts), texts
    assert any(abs(m.value - 20.0) < 2.0 for m in before), \
        f"θ never reached item 2's 20° before item 5: {[m.value for m in before][::10]}"


def test_mission_items_out_of_range_are_refused_and_move_nothing(app: App) -> None:
    # one codec for every way into the arm: a mission item gets a COMMAND_LONG's checks
    g = app.gcs
    items = [
        MissionItem(command=mav.MAV_CMD_NAV_TAKEOFF, z=5.0),
        MissionItem(command=mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, param1=CMD_ARM_SET_CONFIGURATION,
                    param2=500.0, param3=0.0, param4=1.0),  # 2: θ 500°
        MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT, param1=2.0),
        MissionItem(command=mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, param1=CMD_ARM_SET_CONFIGURATION,
                    param2=15.0, param3=0.0, param4=-1.0),  # 4: a negative move time
        MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT, param1=2.0),
        MissionItem(command=mav.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, param1=CMD_ARM_SET_CONFIGURATION,
                    param2=12.0, param3=45.0, param4=1.0),  # 6: fine
        MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT, param1=2.0),
    ]
    upload_and_wait_downloaded(g, items, f"Mission: {len(items) + 1} items downloaded")
    g.pump(1.0)
    theta0 = g.latest_value("ARM_THETA")
    assert theta0 is not None
    start = g.mark()
    g.conn.mav.command_long_send(1, 1, mav.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)
    g.wait_text("Mission item 2 refused", 15.0, since=start)
    g.wait_text("Mission item 4 refused", 15.0, since=start)
    ran = g.wait_text("Mission item 6: set configuration", 15.0, since=start)
    before = g.seen[start:g.seen.index(ran)]
    thetas = [m.value for m in before if m.get_type() == "NAMED_VALUE_FLOAT" and g.from_app(m)
              and m.name == "ARM_THETA"]
    assert thetas and all(abs(v - theta0) < 1.0 for v in thetas), (theta0, thetas[::5])
    g.wait_value("ARM_THETA", lambda v: abs(v - 12.0) < 1.0, 10.0)
    texts = whole_texts([m for m in g.seen[start:]
                         if m.get_type() == "STATUSTEXT" and g.from_app(m)])
    # the refusal says why, whole (a long text comes in chunks, MAVLink's STATUSTEXT id)
    assert any(t.startswith("Mission item 2 refused: ") and "theta 500 deg outside 0.." in t
               and t.endswith(" deg") for t in texts), texts
    assert any(t.startswith("Mission item 4 refused: ") and "move time -1 s outside (0, " in t
               and t.endswith("] s") for t in texts), texts


def whole_texts(msgs: list[Any]) -> list[str]:
    """STATUSTEXTs with their chunks joined (by ``id``, in ``chunk_seq`` order)."""
    out: list[str] = []
    parts: dict[int, list[tuple[int, str]]] = {}
    for m in msgs:
        if not getattr(m, "id", 0):
            out.append(m.text)
            continue
        parts.setdefault(m.id, []).append((m.chunk_seq, m.text))
    out += ["".join(t for _seq, t in sorted(p)) for p in parts.values()]
    return out


def upload_and_wait_downloaded(g: Any, items: list[MissionItem], text: str) -> None:
    """Upload ``items`` after a home item, then the app's STATUSTEXT ``text`` sent after the
    autopilot's MISSION_ACK (a download the app began on the half-uploaded mission may end
    before it)."""
    assert upload(g, with_home(items)) == mav.MAV_MISSION_ACCEPTED
    acked = max(i for i, m in enumerate(g.seen) if m.get_type() == "MISSION_ACK")
    g.wait_text(text, 10.0, since=acked + 1)


def test_sigterm_stows_the_arm_flushes_the_logs_and_exits_0(app: App) -> None:
    code, err = app.terminate(signal.SIGTERM)
    assert code == 0, err[-2000:]
    texts = [m.text for m in app.gcs.pump(0.3) + app.gcs.seen
             if m.get_type() == "STATUSTEXT" and app.gcs.from_app(m)]
    assert any("shutting down" in t for t in texts)
    tlogs = sorted(Path(app.log_dir).glob("continuum-mavlink-*.tlog"))
    assert tlogs and tlogs[-1].stat().st_size > 0
    reader = mavutil.mavlink_connection(str(tlogs[-1]), dialect="ardupilotmega")
    assert reader.recv_match(type="HEARTBEAT") is not None
    csvs = sorted(Path(app.log_dir).glob("continuum-samples-*.csv"))
    assert csvs and len(csvs[-1].read_text().splitlines()) > 100


def test_the_sample_log_replays_through_the_estimate_command(app: App, tmp_path: Path) -> None:
    """The service's CSV sample log is the estimator log format: `continuum-payload estimate`
    replays it and sees the contact the service saw on line.

    Replayed with the estimator the service ran (``observer``) it must reproduce the on-line
    peak. The ``paper`` estimator sees the same contact but, by design, with the paper's
    stiffness, every tendon taut (K_θ = E_pI_p/L + 2kr²); with the app's low pretension the
    tendon opposite the push goes slack while the arm wraps the bar, and the true in-plane
    stiffness is only E_pI_p/L + kr²: its peak lies between the on-line one and that ratio
    times it. (Until the tendon numbering was fixed this test compared the paper replay with a
    false 1.6 N on-line reading at δ = 90° from the mission test, and passed by accident.)"""
    import csv
    import subprocess
    import sys

    from arm import ArmParams

    if app.proc.poll() is None:
        app.terminate(signal.SIGTERM)
    logs = sorted(Path(app.log_dir).glob("continuum-samples-*.csv"))
    assert logs
    with logs[0].open() as f:
        online = list(csv.DictReader(f))
    in_contact = [i for i, row in enumerate(online) if row["contact"] == "1"]
    assert in_contact, "the service logged no contact"
    online_peak = max(float(online[i]["fmag_n"]) for i in in_contact)

    def replay_peak(estimator: str) -> float:
        out = tmp_path / f"forces-{estimator}.csv"
        run = subprocess.run(
            [sys.executable, "-m", "payload_app", "estimate", str(logs[0]), "--estimator",
             estimator, "--tare-s", "1", "--out", str(out)],
            capture_output=True, text=True, timeout=120,
        )
        assert run.returncode == 0, run.stderr[-2000:]
        with out.open() as f:
            replayed = list(csv.DictReader(f))
        assert len(replayed) == len(online)
        fmag = [math.hypot(float(r["force_x_n"]), float(r["force_y_n"]), float(r["force_z_n"]))
                for r in (replayed[i] for i in in_contact)
                if r["valid"] in ("1", "True", "true")]
        assert fmag, f"{estimator}: no valid estimate while in contact"
        return max(fmag)

    assert replay_peak("observer") == pytest.approx(online_peak, rel=0.1)
    p = ArmParams()
    kb = p.bending_stiffness_nm_per_rad
    kr2 = p.tendon_stiffness_n_per_m * p.pitch_radius_m**2
    all_taut_over_one = (kb + 2.0 * kr2) / (kb + kr2)
    assert online_peak <= replay_peak("paper") <= all_taut_over_one * online_peak
