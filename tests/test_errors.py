"""The product's one exception tree (continuum_payload.errors) and its best-effort helpers."""

from __future__ import annotations

import importlib
import logging
import pkgutil
from collections.abc import Callable

import pytest

from arm.errors import ArmError
from arm.servo_bus import ServoBusError
from continuum_payload.errors import (
    ContinuumPayloadError,
    FailureTally,
    PayloadInitError,
    PayloadOperationError,
    PayloadTimeoutError,
    best_effort,
)
from estimation.force_errors import EstimationError
from estimation.imu.errors import ImuError
from mavlink_bridge.link import LinkError
from mavlink_bridge.params import ParamError

PACKAGES = ("arm", "estimation", "mavlink_bridge", "payload_app")
CATEGORIES = (PayloadInitError, PayloadOperationError, PayloadTimeoutError)
PACKAGE_BASES = {ArmError, ServoBusError, EstimationError, ImuError, LinkError, ParamError}


def product_exceptions() -> list[type[BaseException]]:
    found: list[type[BaseException]] = []
    for package in PACKAGES:
        root = importlib.import_module(package)
        for info in pkgutil.walk_packages(root.__path__, f"{package}."):
            if ".generated" in info.name or info.name.endswith("__main__"):
                continue
            module = importlib.import_module(info.name)
            found += [obj for obj in vars(module).values()
                      if isinstance(obj, type) and issubclass(obj, BaseException)
                      and obj.__module__ == info.name and not obj.__name__.startswith("_")]
    return found


def test_every_exception_of_the_product_is_in_the_tree_in_exactly_one_category() -> None:
    classes = product_exceptions()
    assert len(classes) > 30
    outside = [c.__qualname__ for c in classes if not issubclass(c, ContinuumPayloadError)]
    assert not outside
    for c in set(classes) - PACKAGE_BASES:
        assert sum(issubclass(c, k) for k in CATEGORIES) == 1, c.__qualname__


def test_one_name_has_one_meaning() -> None:
    names = [c.__name__ for c in product_exceptions()]
    assert sorted({n for n in names if names.count(n) > 1}) == []


def test_a_timeout_is_also_the_builtin_timeout_error() -> None:
    assert issubclass(PayloadTimeoutError, TimeoutError)


def test_best_effort_logs_the_failed_step_with_its_traceback_and_goes_on(
        caplog: pytest.LogCaptureFixture) -> None:
    log = logging.getLogger("test.best_effort")

    def torque_off() -> None:
        raise ServoBusError("servo 2 did not answer")

    with caplog.at_level(logging.WARNING, logger="test.best_effort"):
        assert best_effort(log, "torque off", torque_off) is False
        assert best_effort(log, "stow", lambda: None) is True
    [record] = caplog.records
    assert record.getMessage() == "torque off failed: ServoBusError: servo 2 did not answer"
    assert record.levelno == logging.WARNING and record.exc_info is not None


def test_a_failure_tally_logs_the_first_of_a_run_and_counts_the_rest(
        caplog: pytest.LogCaptureFixture) -> None:
    tally = FailureTally(logging.getLogger("test.tally"), "log write")
    disk = {"full": True}

    def write(_row: str) -> None:
        if disk["full"]:
            raise OSError(28, "No space left on device")

    with caplog.at_level(logging.WARNING, logger="test.tally"):
        assert [tally.call(write, "row") for _ in range(100)] == [False] * 100
        disk["full"] = False
        assert tally.call(write, "row") is True
    assert tally.failures == 100
    first, back = caplog.records
    assert first.levelno == logging.ERROR and first.exc_info is not None
    assert first.getMessage().startswith("log write failed: OSError: [Errno 28]")
    assert back.getMessage() == "log write works again after 100 failures"


def _bad_arguments() -> list[tuple[str, Callable[[], object], type[BaseException]]]:
    """(what, a call with a bad argument, the error it must raise): arguments a user can get
    wrong (a config value, a script's request), once a plain ValueError each."""
    from arm.dynamixel.control_table import decode_fast_block
    from arm.dynamixel.protocol import ProtocolError
    from arm.errors import InvalidParameterError
    from arm.servo_emulator import EmulatedServo, ServoEmulator
    from continuum_payload.schema import ConfigError
    from estimation.base_accel import AutopilotClock, BaseAccelInput
    from estimation.force_errors import EstimatorParameterError
    from estimation.frames import AttitudeBuffer
    from estimation.imu.emulator import RvcEmulator, waypoint_trajectory
    from estimation.imu.errors import ImuArgumentError, ImuConfigError
    from estimation.imu.shtp_parser import set_feature_command
    from mavlink_bridge.api import PerchAction, PerchRequest
    from mavlink_bridge.commands import CommandRequestError, encode_request
    from mavlink_bridge.ftp_codec import FtpEncodeError, FtpPacket, encode_ftp
    from mavlink_bridge.ftp_files import FtpSetupError, VirtualFile, VirtualTree
    from mavlink_bridge.ftp_server import FtpServer
    from mavlink_bridge.param_pack import ParamPackError, PckEntry, PckType, encode_param_pck
    from mavlink_bridge.security import Commander
    from mavlink_bridge.telemetry import StatusTextError, chunk_statustext
    from payload_app.assembly import WorldDriverError, register_world
    from payload_app.cmd_estimate import EstimateArgumentError, _parse_prior
    from payload_app.compliance import ApproachCompliance, ComplianceSettingError

    return [
        ("attitude buffer gap", lambda: AttitudeBuffer(max_gap_s=0.0), EstimatorParameterError),
        ("autopilot clock window", lambda: AutopilotClock(window=0), EstimatorParameterError),
        ("base accel staleness", lambda: BaseAccelInput(AttitudeBuffer(), AutopilotClock(),
                                                        stale_s=-1.0), EstimatorParameterError),
        ("emulated IMU rate", lambda: RvcEmulator(lambda t: (1.0, 0.0, 0.0, 0.0), rate_hz=0.0),
         ImuConfigError),
        ("emulated servo id", lambda: EmulatedServo(300, 57600), InvalidParameterError),
        ("emulated servo ids", lambda: ServoEmulator([1, 1]), InvalidParameterError),
        ("compliance gain", lambda: ApproachCompliance(gain=-1.0), ComplianceSettingError),
        ("gripper abort", lambda: encode_request(PerchRequest(PerchAction.ABORT,
                                                              via_gripper=True)),
         CommandRequestError),
        ("commander", lambda: Commander.parse("1:2:3"), ConfigError),
        # invariants the product's own callers keep (once plain ValueErrors too)
        ("fast block size", lambda: decode_fast_block(b"\x00"), ProtocolError),
        ("IMU trajectory times", lambda: waypoint_trajectory([2.0, 1.0], [(1, 0, 0, 0)] * 2),
         ImuArgumentError),
        ("IMU report interval", lambda: set_feature_command(0x08, 0), ImuArgumentError),
        ("param.pck name", lambda: encode_param_pck([PckEntry("", PckType.FLOAT, 0.0, 0.0)],
                                                    False), ParamPackError),
        ("FTP data size", lambda: encode_ftp(FtpPacket(1, 0, 0, data=bytes(300))),
         FtpEncodeError),
        ("FTP served path", lambda: VirtualTree({"": VirtualFile(lambda q: b"")}),
         FtpSetupError),
        ("FTP sessions", lambda: FtpServer(VirtualTree({}), max_sessions=0), FtpSetupError),
        ("STATUSTEXT chunk id", lambda: chunk_statustext("x" * 60, 0), StatusTextError),
        ("world of a hardware driver", lambda: register_world("dynamixel", lambda *a: None),
         WorldDriverError),
        ("estimate prior", lambda: _parse_prior("up"), EstimateArgumentError),
    ]


@pytest.mark.parametrize("what, call, error", _bad_arguments(), ids=lambda v: (
    v if isinstance(v, str) else ""))
def test_a_bad_argument_raises_the_trees_error_and_still_a_value_error(
        what: str, call: Callable[[], object], error: type[BaseException]) -> None:
    with pytest.raises(error) as raised:
        call()
    assert type(raised.value) is error, what
    assert isinstance(raised.value, ValueError), f"{what}: callers catch a ValueError"
    assert sum(isinstance(raised.value, k) for k in CATEGORIES) == 1, what


def test_the_state_errors_are_runtime_errors_in_the_tree() -> None:
    """A call the object's state does not allow (once a plain RuntimeError each)."""
    from mavlink_bridge.bridge import BridgeStateError
    from mavlink_bridge.dialect import DialectError
    from payload_app.sim.rig import RigStateError
    for error in (BridgeStateError, DialectError, RigStateError):
        assert issubclass(error, RuntimeError) and issubclass(error, ContinuumPayloadError)


def test_a_wrong_request_to_the_servo_bus_is_not_a_servo_bus_error() -> None:
    """The control loop counts a ServoBusError as a servo that did not answer (NO_REPLY): a
    servo id that is not on the bus is the caller's mistake, and must not be counted so."""
    from arm.servo_bus import ServoRequestError
    assert issubclass(ServoRequestError, ValueError)
    assert issubclass(ServoRequestError, PayloadOperationError)
    assert not issubclass(ServoRequestError, ServoBusError)
