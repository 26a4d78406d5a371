"""A GCS that leaves must not stop a move another GCS commanded (the SITL run-15 failure: the
`gcs` CLI exited, MAVProxy's move came before MAVProxy's first heartbeat, and "GCS link lost"
cancelled MAVProxy's move). The service against the mocked autopilot, two plain pymavlink GCSs
on its GCS link; LINK_TIMEOUT is the config's 3 s."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.api import CommandResult, SetConfigurationRequest
from mavlink_bridge.commands import encode_request
from payload_app.cmd_demo import demo_config
from payload_app.runtime import PayloadService
from payload_app.sim.mock_autopilot import MockAutopilot
from testsupport.in_process import running_service
from testsupport.peer import Peer
from testsupport.wait import wait_until

MOVE_S = 8.0


@pytest.fixture
def app(tmp_path: Path) -> Iterator[tuple[PayloadService, MockAutopilot]]:
    with running_service(demo_config(str(tmp_path)), tolerate_load=True) as running:
        yield running.service, running.autopilot


def _heartbeat(conn) -> None:  # type: ignore[no-untyped-def]
    conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def _long_move(conn) -> None:  # type: ignore[no-untyped-def]
    command, params = encode_request(SetConfigurationRequest(60.0, 0.0, MOVE_S))
    conn.mav.command_long_send(1, 191, command, 0, *params)


def _final_ack(conn, timeout_s: float):  # type: ignore[no-untyped-def]
    return conn.next("COMMAND_ACK", timeout_s,
                      lambda m: m.result != CommandResult.IN_PROGRESS
                      and m.get_srcComponent() == 191)


def test_a_leaving_gcs_does_not_cancel_the_move_of_a_gcs_still_heard(app) -> None:
    service, ap = app
    url = f"udpout:127.0.0.1:{ap.link_port('gcs')}"
    leaving = Peer.open(url, 255, 190, dialect="ardupilotmega")
    commander = Peer.open(url, 250, 230, dialect="ardupilotmega")
    try:
        for _ in range(3):  # the app hears a GCS: its GCS link is up
            _heartbeat(leaving)
            time.sleep(0.3)
        wait_until(lambda: service.bridge is not None and service.bridge.status().gcs_up, 10.0,
                   "the GCS link up")
        _heartbeat(commander)  # the mock routes to a GCS it has heard from
        time.sleep(0.5)
        # the first GCS leaves; the commander sends its move but no more heartbeats, and
        # keeps talking (a parameter read every 0.5 s) so that it is heard throughout
        _long_move(commander)

        def final_ack() -> Any:
            commander.mav.param_request_read_send(1, 191, b"PERCH_TIMEOUT", -1)
            return _final_ack(commander, 0.5)

        ack = wait_until(final_ack, MOVE_S + 6.0, "the move's final COMMAND_ACK", poll_s=0.0)
        assert ack is not None, "no final COMMAND_ACK for the move"
        assert ack.result == CommandResult.ACCEPTED, ack
    finally:
        leaving.close()
        commander.close()


def test_the_move_of_a_gcs_that_goes_silent_is_held(app) -> None:
    service, ap = app
    url = f"udpout:127.0.0.1:{ap.link_port('gcs')}"
    commander = Peer.open(url, 250, 230, dialect="ardupilotmega")
    try:
        for _ in range(3):
            _heartbeat(commander)
            time.sleep(0.3)
        wait_until(lambda: service.bridge is not None and service.bridge.status().gcs_up, 10.0,
                   "the GCS link up")
        _long_move(commander)  # ... and then nothing more from it
        ack = _final_ack(commander, MOVE_S + 6.0)
        assert ack is not None, "no final COMMAND_ACK for the move"
        assert ack.result == CommandResult.CANCELLED, ack
    finally:
        commander.close()


def test_the_peer_tracker_says_who_fell_silent_and_stays_bounded() -> None:
    from mavlink_bridge.peers import MAX_SENDERS, PeerTracker

    peers = PeerTracker(timeout_s=3.0)
    assert peers.silent((250, 230), 0.0)  # never heard
    peers.heard((250, 230), 10.0)
    assert not peers.silent((250, 230), 12.9)
    assert peers.silent((250, 230), 13.1)
    for i in range(2 * MAX_SENDERS):  # a hostile link: every message from a new sender
        peers.heard((i % 256, i // 256), 20.0 + i)
    assert len(peers.last_heard) == MAX_SENDERS
    assert not peers.silent((255, 1), 20.0 + 2 * MAX_SENDERS)  # the newest are kept
