"""The ground-side client (:class:`payload_app.client.PayloadClient`) against the payload's
own bridge over UDP loopback (a fake app behind it), and against a bare pymavlink peer that
plays a payload which loses ACKs or never answers."""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from mavlink_bridge.api import (
    ActionReporter,
    CommandOutcome,
    CommandResult,
    DenyReason,
    DriveMode,
    Health,
    ModeRequest,
    PerchAction,
    PerchRequest,
    SetConfigurationRequest,
    SetTipPositionRequest,
)
from mavlink_bridge.bridge import BridgeConfig, MavlinkBridge
from mavlink_bridge.commands import (
    CMD_ARM_PERCH,
    CMD_ARM_SET_CONFIGURATION,
    CommandIn,
    CommandLimits,
    encode_request,
    parse_request,
)
from mavlink_bridge.params import ParamRangeError, ParamStore
from payload_app.client import (
    CommandCancelledError,
    CommandDeniedError,
    CommandTimeoutError,
    ParamRejectedError,
    ParamTimeoutError,
    PayloadClient,
    PayloadClientError,
    PayloadNotFoundError,
    TelemetryTimeoutError,
    describe_request,
)
from payload_app.config import PARAM_TABLE
from payload_app.perch import PerchState
from testsupport.fakes import FakeHandler
from testsupport.peer import Peer, m
from testsupport.wait import wait_until


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_bridge(handler: FakeHandler, tmp_path: Path, **config: object
                 ) -> tuple[MavlinkBridge, str]:
    port = free_udp_port()
    bridge = MavlinkBridge(BridgeConfig(connection=f"udpout:127.0.0.1:{port}", system_id=1,
                                        **config),  # type: ignore[arg-type]
                           handler, ParamStore(PARAM_TABLE, path=tmp_path / "params.json"))
    bridge.start()
    return bridge, f"udpin:127.0.0.1:{port}"


@pytest.fixture
def handler() -> FakeHandler:
    return FakeHandler()


@pytest.fixture
def payload(handler: FakeHandler, tmp_path: Path) -> Iterator[tuple[MavlinkBridge, str]]:
    bridge, url = start_bridge(handler, tmp_path)
    yield bridge, url
    bridge.stop()


@pytest.fixture
def client(payload: tuple[MavlinkBridge, str]) -> Iterator[PayloadClient]:
    c = PayloadClient(payload[1], ack_timeout_s=0.5)
    c.connect(timeout_s=10.0)
    yield c
    c.close()


def later(fn, delay_s: float = 0.0) -> threading.Thread:
    def run() -> None:
        time.sleep(delay_s)
        fn()
    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def wait_action(handler: FakeHandler, n: int = 1, timeout_s: float = 10.0):
    def nth() -> ActionReporter | None:
        with handler.lock:
            return handler.actions[n - 1] if len(handler.actions) >= n else None

    return wait_until(nth, timeout_s, f"the payload to get command {n}")


# --- the codec ---------------------------------------------------------------------------------
@pytest.mark.parametrize("request_", [
    SetConfigurationRequest(30.0, -45.0, 2.0),
    SetTipPositionRequest(10.0, -20.0, 150.0, 3.0),
    PerchRequest(PerchAction.START, 0.3, 30.0, 10.0),
    PerchRequest(PerchAction.RELEASE),
    PerchRequest(PerchAction.ABORT),
    PerchRequest(PerchAction.RELEASE, via_gripper=True),
])
def test_encoding_a_request_is_the_inverse_of_the_payloads_parsing(request_) -> None:
    command, params = encode_request(request_)
    cmd = CommandIn((255, 190), (1, 191), command, params)  # type: ignore[arg-type]
    assert parse_request(cmd, CommandLimits()) == request_


def test_a_request_is_described_in_the_users_units() -> None:
    assert describe_request(SetConfigurationRequest(30.0, 0.0, 2.0)) == \
        "ARM_SET_CONFIGURATION theta 30 deg, delta 0 deg, move_time 2 s"
    assert describe_request(PerchRequest(PerchAction.START, 0.3, 30.0, 0.0)) == \
        "ARM_PERCH start, contact_threshold 0.3 N, approach_theta 30 deg, approach_delta 0 deg"


# --- against the payload's bridge ------------------------------------------------------------
def test_the_client_finds_component_191_and_reads_its_telemetry(client: PayloadClient) -> None:
    assert client.payload_ids == (1, 191)
    # complete: every part heard once (the perch state may come in a later message than
    # the force and the angles; a busy machine spreads them out)
    snap = client.wait_telemetry(5.0, lambda s: s.complete)
    assert snap.force_base_n == pytest.approx((1.0, -2.0, 3.0))
    assert snap.fmag_n == pytest.approx(3.74, abs=1e-5)
    assert (snap.theta_deg, snap.delta_deg) == pytest.approx((30.0, 45.0))
    assert snap.perch_state is PerchState.APPROACH
    assert snap.health is Health.ACTIVE
    assert snap.as_dict()["perch_state_name"] == "APPROACH"


def test_a_telemetry_wait_that_is_never_satisfied_says_so_in_the_error_tree(
        client: PayloadClient) -> None:
    with pytest.raises(TelemetryTimeoutError, match="no telemetry update") as err:
        client.wait_telemetry(0.3, lambda s: s.theta_deg > 1000.0)
    assert isinstance(err.value, TimeoutError) and isinstance(err.value, PayloadClientError)


def test_telemetry_callbacks_get_every_update(client: PayloadClient) -> None:
    got: list[object] = []
    seen = threading.Event()

    def listener(snap: object) -> None:
        got.append(snap)
        if math.isfinite(snap.theta_deg):  # type: ignore[attr-defined]
            seen.set()  # an update per message: θ comes with its own

    client.on_telemetry(listener)
    assert seen.wait(10.0), f"no θ reached the callback in {len(got)} updates"
    assert any(s.theta_deg == pytest.approx(30.0) for s in got)  # type: ignore[attr-defined]


def test_the_control_lock_is_taken_and_released(client: PayloadClient) -> None:
    assert client.take_control().result is CommandResult.ACCEPTED
    assert client.release_control().result is CommandResult.ACCEPTED


def test_a_long_command_reports_progress_and_returns_on_its_final_ack(
        client: PayloadClient, handler: FakeHandler) -> None:
    handler.outcome = CommandOutcome.in_progress(0)
    seen: list[int] = []

    def drive() -> None:
        action = wait_action(handler)
        time.sleep(0.3)
        action.progress(50)
        time.sleep(0.3)
        action.finish(CommandResult.ACCEPTED)

    later(drive)
    reply = client.set_configuration(30.0, 10.0, 2.0, on_progress=seen.append)
    assert reply.result is CommandResult.ACCEPTED
    assert seen[:2] == [0, 50]
    assert handler.commands == [SetConfigurationRequest(30.0, 10.0, 2.0)]


def test_a_denial_says_what_is_wrong_in_degrees(client: PayloadClient,
                                                handler: FakeHandler) -> None:
    with pytest.raises(CommandDeniedError) as err:
        client.set_configuration(120.0, 0.0, 2.0)
    assert err.value.reason is DenyReason.THETA_RANGE
    assert "theta 120 deg outside 0..90 deg" in str(err.value)
    assert handler.commands == []


def test_cancel_ends_the_running_action_with_cancelled(client: PayloadClient,
                                                       handler: FakeHandler) -> None:
    handler.outcome = CommandOutcome.in_progress(10)
    later(lambda: (wait_action(handler), client.cancel(CMD_ARM_PERCH)))
    with pytest.raises(CommandCancelledError):
        client.perch(0.3, 30.0, 0.0)
    assert len(handler.cancelled) == 1


def test_a_cancel_that_ends_the_action_needs_no_fallback(client: PayloadClient,
                                                         handler: FakeHandler) -> None:
    handler.outcome = CommandOutcome.in_progress(10)
    reports = []
    later(lambda: (wait_action(handler), reports.append(client.cancel(CMD_ARM_PERCH))))
    with pytest.raises(CommandCancelledError):
        client.perch(0.3, 30.0, 0.0)
    wait_until(lambda: reports, 10.0, "cancel() to return")
    assert reports and reports[0].confirmed == (CMD_ARM_PERCH,), reports
    assert reports[0].fallbacks == ()
    assert handler.commands == [PerchRequest(PerchAction.START, pytest.approx(0.3), 30.0, 0.0)]


def test_a_cancel_that_does_not_arrive_is_followed_by_a_perch_abort(
        client: PayloadClient, handler: FakeHandler) -> None:
    """Through ArduPilot COMMAND_CANCEL never reaches the payload: no CANCELLED comes back (here
    the payload ignores it), and the client stops the perch with ARM_PERCH abort instead, so
    that the payload's own ``perch.abort_action`` applies (the start it ends is CANCELLED
    first; the abort's ACCEPTED is the abort's answer, not the start's)."""
    handler.outcome = CommandOutcome.in_progress(10)
    handler.cancel_result = False
    reports = []

    def cancel() -> None:
        action = wait_action(handler)
        handler.outcome = CommandOutcome.accepted()  # the abort is accepted at once
        reports.append(client.cancel(CMD_ARM_PERCH))
        action.finish(CommandResult.CANCELLED, message="aborted")  # as the app does

    later(cancel)
    with pytest.raises(CommandCancelledError):
        client.perch(0.3, 30.0, 0.0)
    wait_until(lambda: reports, 10.0, "cancel() to return")
    assert reports, "cancel() never returned"
    assert reports[0].confirmed == ()
    assert reports[0].fallbacks == ("ARM_PERCH abort: ACCEPTED",)
    assert handler.commands[-1] == PerchRequest(PerchAction.ABORT)
    assert "ArduPilot drops COMMAND_CANCEL" in reports[0].describe()


def test_perch_without_values_uses_the_payloads_perch_parameters(
        client: PayloadClient, handler: FakeHandler) -> None:
    client.param_set("PERCH_CONT_THR", 0.8)
    client.perch()
    assert handler.commands == [PerchRequest(PerchAction.START, pytest.approx(0.8), 30.0, 0.0)]


def test_parameters_are_listed_set_and_checked_against_the_payloads_table(
        client: PayloadClient, payload: tuple[MavlinkBridge, str],
        handler: FakeHandler) -> None:
    bridge = payload[0]
    default = {s.name: s.default for s in PARAM_TABLE}
    values = client.params()
    assert list(values) == [s.name for s in PARAM_TABLE]
    assert values == pytest.approx(default, rel=1e-7)  # float32 on the wire
    assert client.param_set("PERCH_TIMEOUT", 45.0) == 45.0
    kind = (default["EST_KIND"] + 1) % 3
    assert client.param_set("EST_KIND", kind) == kind  # INT32, byte-wise in the float
    assert bridge.params.get("EST_KIND") == kind
    assert client.param_get("EST_KIND") == kind
    with pytest.raises(ParamRangeError, match="outside"):
        client.param_set("PERCH_TIMEOUT", 6000.0)
    handler.refuse_params.add("EST_FILT_HZ")
    with pytest.raises(ParamRejectedError) as err:
        client.param_set("EST_FILT_HZ", default["EST_FILT_HZ"] + 5.0)
    assert err.value.value_in_force == default["EST_FILT_HZ"]
    assert f"kept {default['EST_FILT_HZ']:g} Hz" in str(err.value)


def test_with_signing_an_unsigned_client_is_refused_and_a_signed_one_obeyed(
        handler: FakeHandler, tmp_path: Path) -> None:
    key = tmp_path / "arm.key"
    key.write_text("ab" * 32)
    bridge, url = start_bridge(handler, tmp_path, signing_key_file=key)
    try:
        with PayloadClient(url, ack_timeout_s=0.5) as unsigned:
            unsigned.connect(10.0)
            with pytest.raises(CommandDeniedError, match="sign with the payload's key") as err:
                unsigned.set_configuration(10.0, 0.0, 1.0)
            assert err.value.reason is DenyReason.NOT_AUTHORIZED
            with pytest.raises(ParamTimeoutError):
                unsigned.param_set("PERCH_TIMEOUT", 40.0, timeout_s=1.0)
        with PayloadClient(url, key_file=key, ack_timeout_s=0.5) as signed:
            signed.connect(10.0)
            assert signed.set_configuration(10.0, 0.0, 1.0).result is CommandResult.ACCEPTED
            assert signed.param_set("PERCH_TIMEOUT", 40.0) == 40.0
    finally:
        bridge.stop()
    assert handler.commands == [SetConfigurationRequest(10.0, 0.0, 1.0)]


def test_no_payload_on_the_link_is_a_clear_error() -> None:
    with PayloadClient(f"udpin:127.0.0.1:{free_udp_port()}") as c, \
            pytest.raises(PayloadNotFoundError, match="no heartbeat of the payload"):
        c.connect(timeout_s=1.0)


# --- against a payload that loses ACKs --------------------------------------------------------
class BarePayload:
    """A pymavlink peer with the payload's ids; the test decides what it answers."""

    def __init__(self) -> None:
        self.peer = Peer.open("udpin:127.0.0.1:0", system_id=1, component_id=191)
        self.commands: list[tuple[int, int]] = []  # (command, confirmation)
        self._stop = threading.Event()
        self.answer = lambda cmd: []  # COMMAND_LONG -> [(result, progress)] to send
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"udpout:127.0.0.1:{self.peer.port}"

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 0.5
                try:
                    self.peer.heartbeat(mav_type=18, autopilot=8)
                except OSError:
                    pass  # udpin: nobody to send to until the client is heard
            for msg in self.peer.poll():
                if msg.get_type() == "COMMAND_LONG":
                    self.commands.append((msg.command, msg.confirmation))
                    for src_comp, result, progress in self.answer(msg):
                        self.peer.mav.srcComponent = src_comp
                        self.peer.send(m.MAVLink_command_ack_message(
                            msg.command, result, progress, 0, 255, 190))
                        self.peer.mav.srcComponent = 191
            time.sleep(0.005)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.peer.close()


@pytest.fixture
def bare() -> Iterator[BarePayload]:
    p = BarePayload()
    yield p
    p.close()


def test_an_unanswered_command_is_retried_with_confirmation_then_times_out(
        bare: BarePayload) -> None:
    with PayloadClient(bare.url, ack_timeout_s=0.3, retries=3) as c:
        c.connect(10.0)
        with pytest.raises(CommandTimeoutError, match="no COMMAND_ACK from 1:191 after 4"):
            c.set_configuration(10.0, 0.0, 1.0)
    assert bare.commands == [(CMD_ARM_SET_CONFIGURATION, k) for k in range(4)]


def test_a_lost_ack_is_recovered_by_the_retransmission(bare: BarePayload) -> None:
    bare.answer = lambda cmd: [] if cmd.confirmation == 0 else [(191, 0, 100)]
    with PayloadClient(bare.url, ack_timeout_s=0.3) as c:
        c.connect(10.0)
        reply = c.set_configuration(10.0, 0.0, 1.0)
    assert reply.attempts == 2


def test_a_lost_final_ack_is_recovered_by_polling_the_running_action(
        bare: BarePayload) -> None:
    # IN_PROGRESS at once; the final ACK is "lost": only a poll (a retransmission) gets it
    bare.answer = lambda cmd: [(191, 5, 30)] if cmd.confirmation == 0 else [(191, 0, 100)]
    with PayloadClient(bare.url, ack_timeout_s=0.3, poll_s=0.5) as c:
        c.connect(10.0)
        assert c.perch(0.3, 30.0, 0.0, timeout_s=10.0).result is CommandResult.ACCEPTED
    assert bare.commands[:2] == [(CMD_ARM_PERCH, 0), (CMD_ARM_PERCH, 1)]


def test_the_autopilots_own_ack_for_the_same_command_is_not_ours(bare: BarePayload) -> None:
    # ArduPilot ACKs UNSUPPORTED from (1, 1) what reached it too: the client waits for 191's
    bare.answer = lambda cmd: [(1, 3, 0), (191, 0, 100)]
    with PayloadClient(bare.url, ack_timeout_s=0.3) as c:
        c.connect(10.0)
        assert c.set_configuration(10.0, 0.0, 1.0).result is CommandResult.ACCEPTED


def test_a_newer_command_of_the_same_id_supersedes_the_waiting_one(bare: BarePayload) -> None:
    # the payload answers the newer move IN_PROGRESS, then CANCELLED for the older one (the
    # ACK names only the command id), then the newer one's final ACCEPTED
    bare.answer = lambda cmd: [(191, 5, 0)] if cmd.param1 == 10.0 else \
        [(191, 5, 0), (191, 6, 0), (191, 0, 100)]
    with PayloadClient(bare.url, ack_timeout_s=0.3) as c:
        c.connect(10.0)
        older: list[BaseException] = []

        def first() -> None:
            try:
                c.set_configuration(10.0, 0.0, 5.0)
            except CommandCancelledError as exc:
                older.append(exc)

        t = later(first)
        wait_until(lambda: bare.commands, 10.0, "the first command at the payload")
        time.sleep(0.2)  # its IN_PROGRESS is in
        assert c.set_configuration(20.0, 0.0, 1.0).result is CommandResult.ACCEPTED
        t.join(10.0)
    assert older and "superseded by a newer ARM_SET_CONFIGURATION" in str(older[0])


def test_a_cancel_of_whatever_runs_aborts_a_perch_only_while_perching() -> None:
    """The fallbacks of a cancel that COMMAND_CANCEL did not carry out: one command, and a perch
    abort only for a perch (named, or seen in the telemetry), never for an arm that was only
    moving."""
    from mavlink_bridge.commands import CMD_ARM_SET_CONFIGURATION, CMD_ARM_TARE, MOTION_COMMANDS
    from payload_app.ground_protocol import cancel_fallbacks

    hold, abort = ModeRequest(DriveMode.HOLD), PerchRequest(PerchAction.ABORT)
    every = sorted(MOTION_COMMANDS)
    assert cancel_fallbacks(every, known=False, perching=False) == [hold]
    assert cancel_fallbacks(every, known=False, perching=True) == [abort]
    assert cancel_fallbacks([CMD_ARM_PERCH], known=True, perching=False) == [abort]
    assert cancel_fallbacks([CMD_ARM_SET_CONFIGURATION], known=True, perching=True) == [hold]
    assert cancel_fallbacks([CMD_ARM_TARE], known=True, perching=False) == []
