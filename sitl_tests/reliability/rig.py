"""The rig the fault and load campaigns run on: the real payload service.

:class:`payload_app.runtime.PayloadService` runs in this process (started by
:func:`testsupport.in_process.running_service`) on its emulated hardware — ``servos.driver =
"emulated"`` and ``imu.driver = "emulated"``: the servo emulator with the arm plant and the RVC
IMU emulator on ptys, read through the real SDK and the real serial source, the world
registered by :mod:`payload_app.sim` — against the mocked ArduPilot of :mod:`payload_app.sim`
on its companion link (UDP or TCP), with a GCS (:class:`GcsPeer`) on the mock's GCS link, whose
commands the mock routes to the service as a real autopilot does.

Faults act on the service's edges only: the servo emulator (``service.servo_emulator``), the
IMU emulator (``service.imu.emulator``), the mocked autopilot's link and heartbeats, the GCS's
heartbeats. What the service does about them (failsafe, safe action, ACKs) is its own: the rig
has no handler and no policy of its own.

The event log is the service's own: every line it logs on the ``payload_app`` logger (each
STATUSTEXT it says is one), stamped on arrival (:class:`EventLog`). What reached the link is
what the GCS received.
"""

from __future__ import annotations

import contextlib
import logging
import math
import socket
import struct
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import payload_app.sim  # noqa: F401  (registers the world of servos.driver = "emulated")
from arm.controller import DriveFaultError, Mode
from mavlink_bridge.api import CommandResult, SetConfigurationRequest
from mavlink_bridge.commands import encode_request
from payload_app.assembly import StartupError
from payload_app.cmd_demo import DEMO_CONFIG
from payload_app.config import Config, parse_config
from payload_app.runtime import PayloadService
from payload_app.sim.mock_autopilot import MockAutopilot, Received
from payload_app.sim.vehicle_motion import HoverMotion
from testsupport.in_process import running_service
from testsupport.peer import Peer, m
from testsupport.wait import seconds_until

log = logging.getLogger("rel.rig")
GCS = (255, 190)
OUR = (1, 191)
#: COMMAND_ACK results that mean "the command runs"
RUNS = (CommandResult.ACCEPTED, CommandResult.IN_PROGRESS)


@dataclass
class Event:
    t_s: float
    kind: str  # "raised" / "cleared" (text: the cause), "gcs_hold", "log"
    text: str


class EventLog(logging.Handler):
    """The service's log lines, stamped with ``time.monotonic()`` as they are emitted: a
    failsafe raise is ``"Failsafe <cause>: <action>; ..."``, its clear ``"Failsafe <cause>
    cleared"`` (:mod:`payload_app.failsafe`)."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.events: list[Event] = []
        self._lock_events = threading.Lock()

    def emit(self, record: logging.LogRecord) -> None:
        t = time.monotonic()
        try:
            text = record.getMessage()
        except (TypeError, ValueError):
            return
        kind, what = "log", text
        if text.startswith("Failsafe "):
            cause, _, rest = text[len("Failsafe "):].partition(" ")
            if cause.endswith(":"):
                kind, what = "raised", cause[:-1]
            elif rest.startswith("cleared"):
                kind, what = "cleared", cause
        elif text.startswith("GCS link lost: holding"):
            kind = "gcs_hold"
        with self._lock_events:
            self.events.append(Event(t, kind, what))

    def since(self, t_s: float, kind: str | None = None, text: str | None = None
              ) -> list[Event]:
        with self._lock_events:
            return [e for e in self.events if e.t_s >= t_s and (kind is None or e.kind == kind)
                    and (text is None or e.text == text)]


class GcsPeer:
    """A GCS (255, 190) on the mocked autopilot's GCS link: HEARTBEAT at 1 Hz (while
    :attr:`heartbeats`), commands on request, and every message the autopilot routes to it,
    stamped on arrival. Its own thread; bounded waits."""

    def __init__(self, autopilot_port: int) -> None:
        self.peer = Peer.udp(autopilot_port, ids=GCS)
        self.heartbeats = True
        self.received: list[tuple[float, Any]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rig-gcs", daemon=True)

    def start(self) -> GcsPeer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.peer.close()

    def send(self, msg: Any) -> None:
        with self._lock:
            self.peer.send_packed(msg)

    def command(self, command: int, *params: float) -> None:
        p = [*params, *[0.0] * (7 - len(params))]
        self.send(m.MAVLink_command_long_message(*OUR, command, 0, *p))

    def messages(self, kind: str, since_s: float = 0.0) -> list[tuple[float, Any]]:
        with self._lock:
            return [(t, msg) for t, msg in self.received if t >= since_s
                    and msg.get_type() == kind]

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self.heartbeats and now >= next_hb:
                next_hb = now + 1.0
                with contextlib.suppress(OSError, TimeoutError):
                    self.send(m.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
            with self._lock:
                try:
                    msgs = self.peer.poll()
                except OSError:
                    msgs = []
                t = time.monotonic()
                self.received.extend((t, msg) for msg in msgs)
            self._stop.wait(0.002)


#: ``failsafe.imu_stale_s`` for the campaigns' *tests*: the service, both emulators, the mocked
#: autopilot, the GCS and the test share one process and one GIL; on a busy 2-core machine the
#: IMU emulator's thread can be starved past the product's 0.5 s, and imu_stale then rises in a
#: test about something else. The app on a vehicle is its own process; the e2e harness uses the
#: same 1.5 s for the same reason. The benchmark keeps the product default.
TEST_IMU_STALE_S = 1.5
#: ``failsafe.servo_fault_after_failures`` for the *tests*: 3 missed replies in a row were
#: missed under a CPU hog (the emulator's thread starved: it shares the service's process), and
#: servo_fault rose in a test about something else (the flood, the start-up).
TEST_SERVO_FAULT_AFTER_FAILURES = 10
#: ``mavlink.link_timeout_s`` and ``failsafe.recovery_s`` for the tests: the product's link
#: timeout (the mocked autopilot and the GCS send HEARTBEAT at 1 Hz; with 2 s, one TCP reset's
#: reconnect on a starved machine outlasted it), a shorter recovery (shorter runs).
TEST_LINK_TIMEOUT_S = 3.0
TEST_RECOVERY_S = 0.5
#: ``failsafe.force_limit_n`` for the tests, the config's largest: the force-limit failsafe is
#: not what they test, and its input, the force estimate, pairs IMU samples with servo readings
#: by time — a starved process gave a 1 s move an estimate over 3 N and limped it in the
#: wall-clock test.
TEST_FORCE_LIMIT_N = 100.0


@dataclass
class RigOptions:
    """The settings the rig changes in the demo config (the rest is the demo's)."""

    transport: str = "udp"  # the companion link: udp (udpin/udpout) or tcp (SITL SERIAL1 style)
    link_timeout_s: float = 3.0  # mavlink.link_timeout_s (the product default)
    imu_stale_s: float = 0.5  # failsafe.imu_stale_s (the product default)
    recovery_s: float = 2.0  # failsafe.recovery_s (the product default)
    servo_fault_after_failures: int = 3  # failsafe.servo_fault_after_failures (the default)
    force_limit_n: float = 3.0  # failsafe.force_limit_n (the demo's)

    @classmethod
    def for_tests(cls, **changes: Any) -> RigOptions:
        return cls(**{"link_timeout_s": TEST_LINK_TIMEOUT_S, "imu_stale_s": TEST_IMU_STALE_S,
                      "recovery_s": TEST_RECOVERY_S,
                      "servo_fault_after_failures": TEST_SERVO_FAULT_AFTER_FAILURES,
                      "force_limit_n": TEST_FORCE_LIMIT_N, **changes})


def rig_config(o: RigOptions, log_dir: str) -> Config:
    """The demo config with the rig's settings: no perch bar (nothing to touch), a still IMU
    (no sensor noise: the corruption campaign tells a wrong sample by its angle), no tip mass
    (no self-load, so no acceleration stream and its conversions: a quarter of the rig's CPU,
    which the campaigns' timing figures need more)."""
    data = {k: dict(v) for k, v in DEMO_CONFIG.items()}
    data["log"]["directory"] = log_dir
    data["mavlink"]["link_timeout_s"] = o.link_timeout_s
    data["failsafe"].update(imu_stale_s=o.imu_stale_s, recovery_s=o.recovery_s,
                            servo_fault_after_failures=o.servo_fault_after_failures,
                            force_limit_n=o.force_limit_n)
    data["imu"]["noise_deg"] = 0.0
    data["sim"]["bar"] = False
    data["arm"]["tip_mass_kg"] = 0.0
    return parse_config(data)


def mock_link_socket(ap: MockAutopilot, name: str) -> socket.socket:
    """The mocked autopilot's socket of link ``name`` (its kernel drop counter)."""
    return ap._links[name].transport.sockets()[0]


def mock_received(ap: MockAutopilot) -> list[Received]:
    """What the mocked autopilot has received so far (a copy, taken under its lock)."""
    with ap._lock:
        return list(ap.received)


def reset_companion_tcp(ap: MockAutopilot) -> None:
    """Abort the service's TCP connection to the mocked autopilot with a RST (SO_LINGER 0)."""
    transport = ap._links["companion"].transport
    with ap._lock:
        for c in list(transport._clients):
            c.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            transport._drop(c)


class Rig:
    """The running service, its emulators, the mocked autopilot and a GCS (module docstring).
    Use as a context manager."""

    def __init__(self, options: RigOptions | None = None, record: int = 20_000) -> None:
        self.options = options or RigOptions()
        self.record = record
        self.log = EventLog()
        self._stack = contextlib.ExitStack()
        self._tmp = tempfile.TemporaryDirectory(prefix="rel-rig-")
        self.log_dir = Path(self._tmp.name)
        self._old_level = logging.NOTSET
        self.service: PayloadService
        self.autopilot: MockAutopilot
        self.gcs: GcsPeer

    # -- lifecycle --------------------------------------------------------------------------
    def start(self) -> Rig:
        o = self.options
        app_log = logging.getLogger("payload_app")
        self._old_level = app_log.level
        app_log.addHandler(self.log)
        if app_log.getEffectiveLevel() > logging.INFO:
            app_log.setLevel(logging.INFO)
        companion = "udpin:127.0.0.1:0" if o.transport == "udp" else "tcpin:127.0.0.1:0"
        if o.transport not in ("udp", "tcp"):
            raise ValueError(f"transport must be udp or tcp, got {o.transport!r}")
        try:
            running = self._start_service(o, companion)
            self.service, self.autopilot = running.service, running.autopilot
            self.gcs = GcsPeer(self.autopilot.link_port("gcs")).start()
            self._stack.callback(self.gcs.stop)
        except BaseException:
            self.stop()
            raise
        return self

    def _start_service(self, o: RigOptions, companion: str) -> Any:
        """The service, started and ready. A start-up that failed on the emulated servos (their
        emulator is a thread of this process: starved on a busy machine, it misses the bus
        bring-up's replies, and the service's own retries) is tried again, twice."""
        attempt = 1
        while True:
            try:
                return self._stack.enter_context(running_service(
                    rig_config(o, str(self.log_dir)), ready_timeout_s=120.0,
                    companion=companion, motion=HoverMotion(wobble_deg=0.0, yaw_wander_deg=0.0),
                    record=self.record))
            except StartupError as exc:
                if attempt >= 3:
                    raise
                attempt += 1
                log.warning("the service did not start (%s); starting it again", exc)

    def stop(self) -> None:
        try:
            self._stack.close()
        finally:
            app_log = logging.getLogger("payload_app")
            app_log.removeHandler(self.log)
            app_log.setLevel(self._old_level)

    def cleanup(self) -> None:
        self._tmp.cleanup()

    def __enter__(self) -> Rig:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self.cleanup()

    # -- the service's hardware edges ----------------------------------------------------------
    @property
    def servos(self) -> Any:
        """The servo emulator behind the service's bus (``ServoEmulator``)."""
        return self.service.servo_emulator

    @property
    def imu_emulator(self) -> Any:
        """The RVC emulator behind the service's IMU source (:class:`RvcEmulator`)."""
        return self.service.imu.emulator  # type: ignore[union-attr]

    @property
    def controller(self) -> Any:
        return self.service.controller

    # -- observations -----------------------------------------------------------------------
    def events_since(self, t_s: float, kind: str | None = None, text: str | None = None
                     ) -> list[Event]:
        return self.log.since(t_s, kind, text)

    def in_safe_state(self, action: str) -> bool:
        """Checked on the hardware side: limp = torque off in every emulated servo that can be
        reached; hold = the service's controller holding (no motion)."""
        if action == "limp":  # an unplugged servo cannot be reached: the others must be off
            with self.servos.lock:
                reachable = [i for i, sv in self.servos.servos.items() if not sv.no_reply]
            torque = self.servos.torque_enabled()
            return not any(torque[i] for i in reachable)
        try:
            snap = self.controller.snapshot()
        except DriveFaultError:
            return False
        return snap.mode in (Mode.HOLD, Mode.LIMP) and not snap.motion_active

    def motion_active(self) -> bool:
        try:
            return bool(self.controller.snapshot().motion_active)
        except DriveFaultError:
            return False

    def measured_theta_deg(self) -> float | None:
        try:
            psi = self.controller.snapshot().measured_psi
        except DriveFaultError:
            return None
        return None if psi is None else math.degrees(psi[0])

    def wait(self, pred: Callable[[], bool], timeout_s: float, step_s: float = 0.002
             ) -> float | None:
        """Seconds until ``pred`` held (None on timeout)."""
        return seconds_until(pred, timeout_s, poll_s=step_s)

    def failsafe_idle(self) -> bool:
        return self.service.failsafe.action is None

    def wait_ready(self, timeout_s: float = 10.0) -> bool:
        bridge = self.service.bridge
        return self.wait(lambda: bridge is not None and bridge.status().autopilot_up
                         and bridge.status().gcs_up and self.failsafe_idle(),
                         timeout_s, 0.01) is not None

    # -- commands ---------------------------------------------------------------------------
    def move(self, theta_deg: float, delta_deg: float, move_s: float) -> float:
        """Send ARM_SET_CONFIGURATION from the GCS; returns when it was sent."""
        command, params = encode_request(SetConfigurationRequest(theta_deg, delta_deg, move_s))
        t = time.monotonic()
        self.gcs.command(command, *params)
        return t

    def ack_after(self, t_s: float, command: int, timeout_s: float) -> Any | None:
        """The first COMMAND_ACK for ``command`` from the service after ``t_s``."""
        found: list[Any] = []

        def got() -> bool:
            for _t, msg in self.gcs.messages("COMMAND_ACK", t_s):
                if msg.command == command and (msg.get_srcSystem(),
                                               msg.get_srcComponent()) == OUR:
                    found.append(msg)
                    return True
            return False

        self.wait(got, timeout_s, 0.005)
        return found[0] if found else None

    def start_motion(self, theta_deg: float, move_s: float) -> str:
        """Start a motion and wait until the controller runs it: "" or what went wrong."""
        command, _ = encode_request(SetConfigurationRequest(theta_deg, 0.0, move_s))
        t = self.move(theta_deg, 0.0, move_s)
        ack = self.ack_after(t, command, 3.0)
        if ack is None:
            return "no ACK for the motion command"
        if ack.result not in RUNS:
            return f"motion command refused: result {ack.result}, reason {ack.result_param2}"
        if self.wait(self.motion_active, 2.0) is None:
            return "the motion command was accepted but nothing moves"
        return ""

    def statustext_seen(self, since_s: float, needle: str) -> bool:
        return any(needle in str(msg.text) for _t, msg in self.gcs.messages("STATUSTEXT",
                                                                            since_s)
                   if (msg.get_srcSystem(), msg.get_srcComponent()) == OUR)


@dataclass
class FaultRecord:
    name: str
    cause: str
    expected_action: str
    raised: bool = False
    detect_s: float | None = None  # injection → failsafe raised (includes the configured timeout)
    to_safe_s: float | None = None  # failsafe raised → safe state confirmed on the hardware side
    recovered: bool = False  # failsafe cleared and a new command moves the arm, no restart
    recovery_s: float | None = None  # fault removed → failsafe cleared
    logged: bool = False  # raised and cleared both in the service's log and as STATUSTEXT
    notes: list[str] = field(default_factory=list)

