"""The payload's MAVLink interface over ArduPilot's routing: a GCS on ArduCopter SITL's SERIAL0
(TCP 5760 + 10·I), the app (emulated servos and IMU) on SERIAL1 (5762 + 10·I), as on a vehicle
with a companion computer.

Runs only when ``ARDUPILOT_SITL_BIN`` names an ``arducopter`` SITL binary; skips otherwise. One
SITL and one app serve the module; the last test kills SITL and starts it again on the same
ports. What this ArduCopter (4.7.0-dev) was seen to do, and the tests assert:

- PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET addressed to (1, 191) are forwarded to
  the companion's link and not answered by ArduPilot; our PARAM_VALUEs (no target) reach the
  GCS;
- COMMAND_LONG to (1, 191) is forwarded, every COMMAND_ACK of ours (IN_PROGRESS with its
  progress, the final result) is routed back to the commander, ArduPilot adds none;
- ArduPilot drops what it cannot check the CRC of, i.e. every message its own definitions
  lack: COMMAND_CANCEL (80) and our ARM_STATUS never cross it. Through ArduPilot a
  running move is stopped with ARM_MODE hold and a perch with ARM_PERCH abort (both end the
  running command with ACK CANCELLED);
- stream rates are per link: the app's SET_MESSAGE_INTERVAL sets ATTITUDE_QUATERNION on its
  link only, the GCS's on the GCS link only;
- killed and started again, SITL opens SERIAL1 only once a GCS is on SERIAL0 again; its stream
  rates are back at 0, so the app must ask again.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest

from sitl_tests import ardupilot as ap

SITL_BIN = ap.sitl_bin_or_skip()

from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

from mavlink_bridge import dialect  # noqa: E402
from mavlink_bridge.api import CommandResult, DenyReason  # noqa: E402
from mavlink_bridge.commands import (  # noqa: E402
    CMD_ARM_MODE,
    CMD_ARM_PERCH,
    CMD_ARM_SET_CONFIGURATION,
)
from payload_app.perch import PerchState  # noqa: E402
from testsupport.harness import request_param_list, tlog_messages  # noqa: E402
from testsupport.peer import Peer  # noqa: E402
from testsupport.wait import wait_until  # noqa: E402

APP = (1, 191)
GCS = (255, 190)
AUTOPILOT = ap.AUTOPILOT
ATT_RATE_HZ = 20.0  # not the app's 50 Hz default: the rate must be the one the app asks for
GCS_ATT_RATE_HZ = 4.0  # the GCS's own request, on its own link
HOLD = 1  # ARM_MODE p1
ARM_STATUS = "UNKNOWN_31010"  # as pymavlink's ardupilotmega dialect names our message
APP_CONFIG = f"""
[mavlink]
attitude_rate_hz = {ATT_RATE_HZ}
"""
MODULE_T0 = time.monotonic()


@dataclass
class Setup:
    rig: ap.SitlApp
    notes: dict[str, Any] = field(default_factory=dict)

    @property
    def gcs(self) -> Peer:
        return self.rig.gcs


def _from(msg: Any, ids: tuple[int, int]) -> bool:
    return (msg.get_srcSystem(), msg.get_srcComponent()) == ids


def _request_gcs_attitude(g: Peer) -> None:
    g.conn.mav.command_long_send(*AUTOPILOT, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                 mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                                 int(1e6 / GCS_ATT_RATE_HZ), 0, 0, 0, 0, 0)


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Setup]:
    with ap.sitl_with_app(SITL_BIN, tmp_path_factory.mktemp("sitl-routing"),
                          app_config=APP_CONFIG) as rig:
        # a slow start can outlast LINK_TIMEOUT before the first heartbeat: that clears
        rig.gcs.wait_status(mav.MAV_STATE_ACTIVE, 15.0)
        _request_gcs_attitude(rig.gcs)
        s = Setup(rig)
        yield s
    print(f"\ntest_ardupilot_routing_sitl: {s.notes}; module wall time "
          f"{time.monotonic() - MODULE_T0:.1f} s")


def _acks(g: Peer, since: int, command: int, ids: tuple[int, int] = APP) -> list[Any]:
    return [m for m in g.seen[since:] if m.get_type() == "COMMAND_ACK" and _from(m, ids)
            and m.command == command]


def _final_ack(g: Peer, since: int, command: int, timeout_s: float,
               result: int | None = None) -> Any:
    """The first ACK from the app for ``command`` after ``since`` that is not IN_PROGRESS
    (and has ``result``, if given)."""
    def final(m: Any) -> bool:
        return (m.get_type() == "COMMAND_ACK" and _from(m, APP) and m.command == command
                and m.result != mav.MAV_RESULT_IN_PROGRESS
                and (result is None or m.result == result))
    for m in g.seen[since:]:
        if final(m):
            return m
    return g.wait(final, timeout_s, f"the final COMMAND_ACK of {command}")


# ---------------------------------------------------------------------------- parameters
def test_the_parameter_protocol_of_191_runs_through_the_autopilot(setup: Setup) -> None:
    g = setup.gcs
    first = g.mark()
    g.conn.mav.param_request_read_send(*APP, b"ARM_THETA_MAX", -1)
    pv = g.wait(lambda m: m.get_type() == "PARAM_VALUE" and _from(m, APP)
                and m.param_id == "ARM_THETA_MAX", 10.0, "PARAM_VALUE ARM_THETA_MAX")
    count = int(pv.param_count)
    assert count >= 10
    got = request_param_list(g, APP, count)
    setup.notes["params_first_pass"] = f"{got.first_pass} of {count}"
    assert len(got.values) == count, f"list + re-reads: {sorted(got.values)} of {count}"
    assert sorted(m.param_index for m in got.values.values()) == list(range(count))
    assert all(int(m.param_count) == count for m in got.values.values())

    old = got.values["PERCH_TIMEOUT"].param_value
    new = 45.0 if abs(old - 45.0) > 1.0 else 50.0
    g.conn.mav.param_set_send(*APP, b"PERCH_TIMEOUT", new, mav.MAV_PARAM_TYPE_REAL32)
    g.wait(lambda m: m.get_type() == "PARAM_VALUE" and _from(m, APP)
           and m.param_id == "PERCH_TIMEOUT" and abs(m.param_value - new) < 1e-3, 10.0,
           f"PARAM_VALUE PERCH_TIMEOUT = {new} after PARAM_SET")
    g.conn.mav.param_request_read_send(*APP, b"PERCH_TIMEOUT", -1)
    g.wait(lambda m: m.get_type() == "PARAM_VALUE" and _from(m, APP)
           and m.param_id == "PERCH_TIMEOUT" and abs(m.param_value - new) < 1e-3, 10.0,
           "PERCH_TIMEOUT read back")
    g.pump(1.0)
    ours = set(got.values)
    answered = {m.param_id for m in g.seen[first:] if m.get_type() == "PARAM_VALUE"
                and not _from(m, APP) and m.param_id in ours}
    assert not answered, f"the autopilot answered for 191: {answered}"


# ---------------------------------------------------------------------------- commands
def test_set_configuration_is_acked_in_progress_with_progress_then_accepted(
        setup: Setup) -> None:
    g = setup.gcs
    first = g.mark()
    g.command(CMD_ARM_SET_CONFIGURATION, 30.0, 0.0, 3.0)
    final = _final_ack(g, first, CMD_ARM_SET_CONFIGURATION, 20.0)
    g.pump(1.0)
    acks = _acks(g, first, CMD_ARM_SET_CONFIGURATION)
    assert (final.result, final.progress) == (mav.MAV_RESULT_ACCEPTED, 100)
    assert acks[0].result == mav.MAV_RESULT_IN_PROGRESS and acks[0].progress == 0
    progress = [a.progress for a in acks if a.result == mav.MAV_RESULT_IN_PROGRESS]
    assert any(0 < p < 100 for p in progress), progress
    assert progress == sorted(progress), f"progress went backwards: {progress}"
    assert acks[-1] is final, "nothing after the final ACK"
    assert all((a.target_system, a.target_component) == GCS for a in acks)
    assert not _acks(g, first, CMD_ARM_SET_CONFIGURATION, AUTOPILOT), "ArduPilot ACKed too"
    g.wait_value("ARM_THETA", lambda v: abs(v - 30.0) < 3.0, 10.0)


def test_command_cancel_does_not_cross_ardupilot_and_arm_mode_hold_stops_a_move(
        setup: Setup) -> None:
    g = setup.gcs
    cancel = dialect.load().MAVLink_command_cancel_message(*APP, CMD_ARM_SET_CONFIGURATION)
    first = g.mark()
    t_sent = time.time()
    g.command(CMD_ARM_SET_CONFIGURATION, 10.0, 0.0, 2.0)
    g.wait(lambda m: m.get_type() == "COMMAND_ACK" and _from(m, APP)
           and m.command == CMD_ARM_SET_CONFIGURATION, 10.0, "the first ACK")
    g.conn.mav.send(cancel)
    final = _final_ack(g, first, CMD_ARM_SET_CONFIGURATION, 20.0)
    assert final.result == mav.MAV_RESULT_ACCEPTED, "the move was cancelled after all"
    g.pump(2.0)  # the app's tlog is flushed meanwhile
    at_app = [m for m in tlog_messages(setup.rig.log_dir, "UNKNOWN_80")
              if m._timestamp >= t_sent - 1.0]
    assert at_app == [], "COMMAND_CANCEL reached the app through ArduPilot"

    # what does work through ArduPilot: ARM_MODE hold ends the running move, CANCELLED
    first = g.mark()
    g.command(CMD_ARM_SET_CONFIGURATION, 40.0, 0.0, 8.0)
    g.wait(lambda m: m.get_type() == "COMMAND_ACK" and _from(m, APP)
           and m.command == CMD_ARM_SET_CONFIGURATION, 10.0, "the first ACK")
    g.pump(1.0)
    g.command(CMD_ARM_MODE, HOLD)
    hold = _final_ack(g, first, CMD_ARM_MODE, 10.0)
    assert hold.result == mav.MAV_RESULT_ACCEPTED
    move = _final_ack(g, first, CMD_ARM_SET_CONFIGURATION, 10.0)
    assert move.result == CommandResult.CANCELLED
    g.pump(2.0)
    theta = g.latest_value("ARM_THETA")
    assert theta is not None and theta < 35.0, f"the arm went on to 40°: θ {theta}"


def test_a_perch_is_acked_in_progress_then_accepted_and_its_abort_cancels_it(
        setup: Setup) -> None:
    g = setup.gcs
    first = g.mark()
    g.command(CMD_ARM_PERCH, 1, 0.25, 30.0, 0.0)
    g.wait_text("contact detected", 30.0, since=first)
    final = _final_ack(g, first, CMD_ARM_PERCH, 15.0)
    assert (final.result, final.progress) == (mav.MAV_RESULT_ACCEPTED, 100)
    acks = _acks(g, first, CMD_ARM_PERCH)
    progress = [a.progress for a in acks if a.result == mav.MAV_RESULT_IN_PROGRESS]
    assert acks[0].result == mav.MAV_RESULT_IN_PROGRESS
    assert any(0 < p < 100 for p in progress) and progress == sorted(progress), progress
    g.wait_value("ARM_STATE", lambda v: v == PerchState.PERCHED, 5.0)

    mark = g.mark()
    g.command(CMD_ARM_PERCH, 2)  # release: IN_PROGRESS until stowed, then ACCEPTED
    release = _final_ack(g, mark, CMD_ARM_PERCH, 30.0)
    assert release.result == mav.MAV_RESULT_ACCEPTED
    assert _acks(g, mark, CMD_ARM_PERCH)[0].result == mav.MAV_RESULT_IN_PROGRESS
    g.wait_value("ARM_STATE", lambda v: v == PerchState.IDLE, 10.0)

    # a perch stopped on its way: the abort is ACCEPTED, the running start ends CANCELLED
    mark = g.mark()
    g.command(CMD_ARM_PERCH, 1, 0.25, 30.0, 0.0)
    g.wait(lambda m: m.get_type() == "COMMAND_ACK" and _from(m, APP)
           and m.command == CMD_ARM_PERCH, 10.0, "the perch's first ACK")
    g.wait_value("ARM_STATE", lambda v: v not in (PerchState.IDLE, PerchState.PERCHED), 10.0)
    g.command(CMD_ARM_PERCH, 0)
    _final_ack(g, mark, CMD_ARM_PERCH, 10.0, CommandResult.CANCELLED)
    _final_ack(g, mark, CMD_ARM_PERCH, 10.0, mav.MAV_RESULT_ACCEPTED)
    g.pump(1.0)
    finals = [a.result for a in _acks(g, mark, CMD_ARM_PERCH)
              if a.result != mav.MAV_RESULT_IN_PROGRESS]
    assert sorted(finals) == [mav.MAV_RESULT_ACCEPTED, CommandResult.CANCELLED], finals
    g.wait_value("ARM_STATE", lambda v: v == PerchState.IDLE, 20.0)
    assert not _acks(g, first, CMD_ARM_PERCH, AUTOPILOT), "ArduPilot ACKed a perch"


def test_a_denied_command_comes_back_with_its_reason(setup: Setup) -> None:
    g = setup.gcs
    first = g.mark()
    g.command(CMD_ARM_SET_CONFIGURATION, 500.0, 0.0, 1.0)
    ack = _final_ack(g, first, CMD_ARM_SET_CONFIGURATION, 10.0)
    assert (ack.result, ack.result_param2) == (mav.MAV_RESULT_DENIED, DenyReason.THETA_RANGE)
    g.wait_text("theta 500 deg", 10.0, since=first)


# ---------------------------------------------------------------------------- telemetry
def test_arm_status_is_sent_but_ardupilot_does_not_forward_it(setup: Setup) -> None:
    g = setup.gcs
    first = g.mark()
    t0 = time.time()
    g.pump(4.0)  # ARM_STATUS goes out at 1 Hz
    kinds = {m.get_type() for m in g.seen[first:] if _from(m, APP)}
    assert {"HEARTBEAT", "DEBUG_VECT", "NAMED_VALUE_FLOAT"} <= kinds, kinds
    assert not [m for m in g.seen[first:] if m.get_type() == ARM_STATUS], \
        "ARM_STATUS reached the GCS through ArduPilot"
    g.pump(2.0)  # the app's tlog is flushed (each second) meanwhile
    # (pymavlink's ardupilotmega dialect does not know it: no source ids; only we send it)
    logged = [m for m in tlog_messages(setup.rig.log_dir) if m._timestamp >= t0]
    sent = [m for m in logged if m.get_type() == ARM_STATUS]
    assert len(sent) >= 2, f"the app sent no ARM_STATUS: {sorted({m.get_type() for m in logged})}"


def test_attitude_quaternion_comes_at_the_rate_the_app_asks_for(setup: Setup) -> None:
    g = setup.gcs
    g.pump(6.0)  # 5 s of GCS-side samples; the app's tlog flushes meanwhile
    att = [m for m in tlog_messages(setup.rig.log_dir, "ATTITUDE_QUATERNION")
           if _from(m, AUTOPILOT)]
    assert len(att) > 50, "the app's link received ATTITUDE_QUATERNION"
    last = att[-1]._timestamp
    window = [m for m in att if last - 5.0 <= m._timestamp <= last]
    rate = (len(window) - 1) / (window[-1]._timestamp - window[0]._timestamp)
    at_gcs = [m for m in g.seen if m.get_type() == "ATTITUDE_QUATERNION"
              and _from(m, AUTOPILOT)][-int(5 * GCS_ATT_RATE_HZ):]
    gcs_rate = (len(at_gcs) - 1) / (at_gcs[-1]._timestamp - at_gcs[0]._timestamp)
    setup.notes["attitude_rate_hz"] = round(rate, 1)
    setup.notes["gcs_attitude_rate_hz"] = round(gcs_rate, 1)
    # honoured, in a wide band: a busy machine thins the stream, and the figure is a note
    assert 0.5 * ATT_RATE_HZ <= rate <= 1.25 * ATT_RATE_HZ, f"{rate:.1f} Hz, asked {ATT_RATE_HZ}"
    # per link: the GCS's request did not change the app's, nor the app's the GCS's
    assert 0.5 * GCS_ATT_RATE_HZ <= gcs_rate <= 1.25 * GCS_ATT_RATE_HZ, f"{gcs_rate:.1f} Hz"


# ---------------------------------------------------------------------------- last: kill SITL
def test_heartbeat_lost_failsafe_when_sitl_dies_and_recovery_when_it_returns(
        setup: Setup) -> None:
    rig = setup.rig
    log_size = rig.app_err.stat().st_size
    rig.sitl.kill()
    t_killed = time.time()

    def app_log() -> str:
        with rig.app_err.open() as f:
            f.seek(log_size)
            return f.read()

    wait_until(lambda: "Failsafe heartbeat_lost" in app_log(), 15.0,
               "the app raising the heartbeat-lost failsafe (app.err)", poll_s=0.1)
    rig.gcs.conn.close()
    rig.sitl.restart()  # same folder, instance and ports
    rig.gcs = g = ap.connect_gcs(rig.sitl)  # first: SERIAL1 opens only after this
    ap.wait_heartbeat(g)
    _request_gcs_attitude(g)
    g.wait(lambda m: m.get_type() == "HEARTBEAT" and _from(m, APP), 30.0,
           "the app's HEARTBEAT through the restarted SITL (its TCP link reconnected)")
    g.wait_text("Failsafe heartbeat_lost cleared", 20.0, since=0)
    g.wait_status(mav.MAV_STATE_ACTIVE, 15.0)
    # SITL came back with every stream at 0: the app asked again, and attitude flows
    g.pump(2.0)
    att = [m for m in tlog_messages(rig.log_dir, "ATTITUDE_QUATERNION")
           if _from(m, AUTOPILOT) and m._timestamp > t_killed]
    assert len(att) > 10, "no ATTITUDE_QUATERNION at the app since SITL restarted"
    # and it obeys commands again
    first = g.mark()
    g.command(CMD_ARM_SET_CONFIGURATION, 15.0, 0.0, 1.0)
    assert _final_ack(g, first, CMD_ARM_SET_CONFIGURATION, 15.0).result == \
        mav.MAV_RESULT_ACCEPTED
    assert rig.app.poll() is None, "the app is still the same process"
