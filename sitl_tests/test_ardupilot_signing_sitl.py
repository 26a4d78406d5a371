"""MAVLink 2 signing with ArduPilot in between: the app signs (``mavlink.signing_key_file``),
ArduCopter SITL has no key and routes, a GCS with the key is on SERIAL0 (TCP 5760 + 10·I) and
one without it on SERIAL2 (5763 + 10·I); the app is on SERIAL1.

Runs only when ``ARDUPILOT_SITL_BIN`` names an ``arducopter`` SITL binary; skips otherwise.
What was found, and is asserted here:

- ArduPilot without a key of its own forwards signed packets byte for byte, both ways: every
  packet of ours at the GCS is one the app's tlog shows it sent (signature included), and the
  GCS verifies each with the key; the GCS's signed commands and PARAM_SETs reach the app
  with a valid signature and take effect;
- ArduPilot's own packets stay unsigned (it has no key), and the app still accepts them;
- a GCS without the key still receives our (signed) telemetry — signing authenticates, it
  does not encrypt —, and its commands are DENIED / NOT_AUTHORIZED by the app, not dropped on
  the way; its PARAM_SET has no effect and no reply; the same for a GCS signing with a wrong
  key;
- last, given the key by SETUP_SIGNING, ArduPilot signs its own packets and drops badly or
  un-signed ones on every port but SERIAL0: the app (same key) goes on working, the GCS
  without the key on SERIAL2 is cut off by ArduPilot.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest

from sitl_tests import ardupilot as ap

SITL_BIN = ap.sitl_bin_or_skip()

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

from mavlink_bridge.api import DenyReason  # noqa: E402
from mavlink_bridge.commands import CMD_ARM_SET_CONFIGURATION  # noqa: E402
from mavlink_bridge.security import now_signing_timestamp  # noqa: E402
from testsupport.harness import tlog_messages  # noqa: E402
from testsupport.peer import Peer  # noqa: E402

APP = (1, 191)
AUTOPILOT = ap.AUTOPILOT
OTHER_GCS = (254, 190)
KEY = os.urandom(32)


@dataclass
class Setup:
    rig: ap.SitlApp
    keyless: Peer

    @property
    def gcs(self) -> Peer:
        return self.rig.gcs


def _from(msg: Any, ids: tuple[int, int]) -> bool:
    return (msg.get_srcSystem(), msg.get_srcComponent()) == ids


def _accept_unsigned(_mav: Any, _msgid: int) -> bool:
    return True  # the autopilot's own packets are unsigned; each message says which it was


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Setup]:
    work = tmp_path_factory.mktemp("sitl-signing")
    (work / "arm.key").write_text(KEY.hex())
    config = f"""
[mavlink]
signing_key_file = "{work / 'arm.key'}"
"""
    with ap.sitl_with_app(SITL_BIN, work, app_config=config) as rig:
        rig.gcs.conn.setup_signing(KEY, sign_outgoing=True,
                                   allow_unsigned_callback=_accept_unsigned, link_id=1)
        port = rig.sitl.user_gcs_port  # SERIAL2, MAVLink 2 (ap.SITL_PARAMS)
        keyless = Peer(mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}",
                                                 source_system=OTHER_GCS[0],
                                                 source_component=OTHER_GCS[1],
                                                 dialect="ardupilotmega"))
        keyless.wait(lambda m: m.get_type() == "HEARTBEAT" and _from(m, APP), 20.0,
                     "the app's HEARTBEAT on SERIAL2")
        yield Setup(rig, keyless)
        keyless.conn.close()


def test_our_packets_cross_ardupilot_unchanged_and_verify_with_the_key(setup: Setup) -> None:
    g = setup.gcs
    first = g.mark()
    g.pump(4.0)
    ours = [m for m in g.seen[first:] if _from(m, APP)]
    g.pump(2.0)  # the app's tlog is flushed (each second) meanwhile
    kinds = {m.get_type() for m in ours}
    assert {"HEARTBEAT", "DEBUG_VECT", "NAMED_VALUE_FLOAT"} <= kinds, kinds
    unverified = [m.get_type() for m in ours if not m.get_signed()]
    assert not unverified, f"packets of 191 that do not verify: {unverified[:10]}"
    theirs = [m for m in g.seen[first:] if _from(m, AUTOPILOT)]
    assert theirs and not any(m.get_signed() for m in theirs), \
        "ArduPilot (no key) sent signed packets"
    sent = {bytes(m.get_msgbuf()) for m in tlog_messages(setup.rig.log_dir) if _from(m, APP)}
    changed = [m.get_type() for m in ours if bytes(m.get_msgbuf()) not in sent]
    assert not changed, f"not byte for byte what the app sent: {changed[:10]}"


def _move_accepted_signed(g: Peer, theta_deg: float) -> None:
    """ARM_SET_CONFIGURATION from ``g``: every ACK of it signed, the final one ACCEPTED."""
    first = g.mark()
    g.command(CMD_ARM_SET_CONFIGURATION, theta_deg, 0.0, 1.0)
    final = g.wait(lambda m: m.get_type() == "COMMAND_ACK" and _from(m, APP)
                   and m.command == CMD_ARM_SET_CONFIGURATION
                   and m.result != mav.MAV_RESULT_IN_PROGRESS, 15.0, "the final ACK")
    assert final.result == mav.MAV_RESULT_ACCEPTED
    assert all(m.get_signed() for m in g.seen[first:] if m.get_type() == "COMMAND_ACK"
               and _from(m, APP))


def test_a_signed_command_through_ardupilot_takes_effect(setup: Setup) -> None:
    _move_accepted_signed(setup.gcs, 25.0)
    setup.gcs.wait_value("ARM_THETA", lambda v: abs(v - 25.0) < 3.0, 10.0)


def _param(g: Peer, name: bytes, timeout_s: float = 10.0) -> float:
    g.conn.mav.param_request_read_send(*APP, name, -1)
    return float(g.wait(lambda m: m.get_type() == "PARAM_VALUE" and _from(m, APP)
                        and m.param_id == name.decode(), timeout_s, f"PARAM_VALUE {name!r}"
                        ).param_value)


def test_a_signed_param_set_through_ardupilot_takes_effect(setup: Setup) -> None:
    g = setup.gcs
    new = 40.0 if abs(_param(g, b"PERCH_TIMEOUT") - 40.0) > 1.0 else 42.0
    g.conn.mav.param_set_send(*APP, b"PERCH_TIMEOUT", new, mav.MAV_PARAM_TYPE_REAL32)
    pv = g.wait(lambda m: m.get_type() == "PARAM_VALUE" and _from(m, APP)
                and m.param_id == "PERCH_TIMEOUT" and abs(m.param_value - new) < 1e-3, 10.0,
                f"PARAM_VALUE PERCH_TIMEOUT = {new}")
    assert pv.get_signed()


@pytest.mark.parametrize("signing", ["unsigned", "wrong key"])
def test_a_gcs_without_the_key_sees_telemetry_but_is_refused(setup: Setup,
                                                             signing: str) -> None:
    k = setup.keyless
    if signing == "wrong key":
        k.conn.setup_signing(bytes(reversed(KEY)), sign_outgoing=True,
                             allow_unsigned_callback=_accept_unsigned, link_id=2)
    k.wait(lambda m: m.get_type() == "NAMED_VALUE_FLOAT" and _from(m, APP)
           and m.name == "ARM_THETA", 10.0, "telemetry at the GCS without the key")
    setup.gcs.pump(0.5)
    theta0 = setup.gcs.latest_value("ARM_THETA")
    first = k.mark()
    k.command(CMD_ARM_SET_CONFIGURATION, 5.0, 0.0, 1.0)
    ack = k.wait(lambda m: m.get_type() == "COMMAND_ACK" and _from(m, APP)
                 and m.command == CMD_ARM_SET_CONFIGURATION, 10.0, "the app's answer")
    assert (ack.result, ack.result_param2) == (mav.MAV_RESULT_DENIED,
                                               DenyReason.NOT_AUTHORIZED)
    assert (ack.target_system, ack.target_component) == OTHER_GCS
    before = _param(setup.gcs, b"PERCH_TIMEOUT")
    k.conn.mav.param_set_send(*APP, b"PERCH_TIMEOUT", before + 7.0, mav.MAV_PARAM_TYPE_REAL32)
    k.pump(2.0)
    assert not [m for m in k.seen[first:] if m.get_type() == "PARAM_VALUE"
                and _from(m, APP) and abs(m.param_value - (before + 7.0)) < 1e-3]
    assert _param(setup.gcs, b"PERCH_TIMEOUT") == before, "an unauthorised PARAM_SET took"
    setup.gcs.pump(1.0)
    theta = setup.gcs.latest_value("ARM_THETA")
    assert theta0 is not None and theta is not None and abs(theta - theta0) < 2.0, \
        f"the arm moved for a GCS without the key: θ {theta0} → {theta}"


# ---------------------------------------------------------------------------- last: key in SITL
def test_with_the_key_in_ardupilot_too_the_app_works_and_unsigned_links_are_cut(
        setup: Setup) -> None:
    """SETUP_SIGNING gives ArduPilot the same key: it signs its own packets, checks every
    packet on SERIAL1..n (SERIAL0 takes unsigned ones too: ArduPilot treats it as the secure
    channel) and drops the bad ones. The app signs with that key, so it goes on working; the
    GCS without the key on SERIAL2 is cut off at ArduPilot, not by the app."""
    g = setup.gcs
    # 10 s in the past: ArduPilot starts its own clock a minute past the key's timestamp, and
    # refuses a new stream more than a minute behind that
    g.conn.mav.setup_signing_send(*AUTOPILOT, list(KEY), now_signing_timestamp() - 1_000_000)
    g.wait(lambda m: m.get_type() == "HEARTBEAT" and _from(m, AUTOPILOT) and m.get_signed(),
           15.0, "ArduPilot's HEARTBEAT signed with the key")
    first = g.mark()
    _move_accepted_signed(g, 12.0)
    g.pump(2.0)
    assert setup.rig.app.poll() is None
    assert not [m for m in g.seen[first:] if m.get_type() == "STATUSTEXT" and _from(m, APP)
                and "heartbeat_lost" in m.text], "the app stopped hearing ArduPilot"
    k = setup.keyless
    mark = k.mark()
    k.command(CMD_ARM_SET_CONFIGURATION, 5.0, 0.0, 1.0)
    k.pump(3.0)
    assert not [m for m in k.seen[mark:] if m.get_type() == "COMMAND_ACK" and _from(m, APP)], \
        "a command from the GCS without the key reached the app through a keyed ArduPilot"
