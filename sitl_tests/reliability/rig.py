"""The component-level rig the fault and load campaigns run on, wired the way the app wires
the parts: the real bridge (over UDP or TCP loopback to a fake autopilot that also routes a
GCS), the real arm controller on the real SDK against the pty servo emulator with the arm plant,
the real RVC IMU source on a pty emulator, and the failsafe manager driven by a 100 Hz
supervisor that applies its actions to the controller.

Everything the rig does is logged to ``events`` (and the ``rel.rig`` logger); STATUSTEXT the
bridge sends arrive at the fake autopilot, which stands for the GCS's view of them.
"""

from __future__ import annotations

import logging
import math
import os
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from arm.controller import ArmController, DriveFaultError, Mode
from arm.errors import ArmError
from arm.plant import ArmPlant
from arm.servo_bus import BusConfig, DynamixelBus
from arm.servo_emulator import ServoEmulator
from arm.tendon_mapping import TendonMapping
from estimation.imu.emulator import RvcEmulator, constant_trajectory
from estimation.imu.sources import RvcSerialSource
from mavlink_bridge.api import (
    ActionReporter,
    CommandOutcome,
    CommandRequest,
    DenyReason,
    DriveMode,
    Health,
    ModeRequest,
    PayloadHandlerBase,
    PeerKind,
    SetConfigurationRequest,
    TelemetryState,
)
from mavlink_bridge.bridge import BridgeConfig, MavlinkBridge
from mavlink_bridge.params import ParamStore
from mavlink_bridge.socket_buffers import raise_receive_buffer
from payload_app.config import PARAM_TABLE
from payload_app.failsafe import (
    Cause,
    FailsafeCleared,
    FailsafeManager,
    FailsafeRaised,
    FailsafeSettings,
    servo_fault,
)
from sitl_tests.reliability.peer import encoder, m

log = logging.getLogger("rel.rig")
IDS = (1, 2, 3, 4)
AUTOPILOT = (1, 1)
GCS = (255, 190)


# --- the fake autopilot: heartbeats, a GCS routed through it, UDP or TCP --------------------
class FakeAutopilot:
    """Our bridge's only link. ``transport="udp"``: the bridge uses ``udpout:`` to our port;
    ``"tcp"``: the bridge uses ``tcp:`` to our listener (SITL's SERIAL1 style)."""

    def __init__(self, transport: str = "udp", heartbeat_hz: float = 10.0) -> None:
        self.transport = transport
        self.heartbeat_period_s = 1.0 / heartbeat_hz
        self.ap = encoder(*AUTOPILOT)
        self.gcs = encoder(*GCS)
        self.parser = m.MAVLink(None, use_native=False)
        self.parser.robust_parsing = True
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.silent = False  # UDP silence / cable cut: send nothing, drop what arrives
        self.gcs_heartbeats = True
        self.autopilot_heartbeats = True
        self.received: list[tuple[float, Any]] = []
        self._peer_addr: tuple[str, int] | None = None
        self._conn: socket.socket | None = None
        if transport == "udp":
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            raise_receive_buffer(self.sock)  # as the app does: ACK bursts fit
            self.sock.bind(("127.0.0.1", 0))
        elif transport == "tcp":
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind(("127.0.0.1", 0))
            self.sock.listen(2)
        else:
            raise ValueError(f"transport must be udp or tcp, got {transport!r}")
        self.sock.setblocking(False)
        self.tcp_accepts = 0
        self.accepting = True  # False: new TCP connections are reset at once (port "closed")
        self._thread = threading.Thread(target=self._run, name="fake-autopilot", daemon=True)

    @property
    def bridge_url(self) -> str:
        port = self.sock.getsockname()[1]
        return f"{'udpout' if self.transport == 'udp' else 'tcp'}:127.0.0.1:{port}"

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        with self._lock:
            if self._conn is not None:
                self._conn.close()
            self.sock.close()

    def send(self, enc: Any, msg: Any) -> None:
        data = bytes(msg.pack(enc))
        with self._lock:
            self._write(data)

    def _write(self, data: bytes) -> None:
        if self.silent:
            return
        try:
            if self.transport == "udp":
                if self._peer_addr is not None:
                    self.sock.sendto(data, self._peer_addr)
            elif self._conn is not None:
                self._conn.sendall(data)
        except (BlockingIOError, OSError):
            pass

    def reset_tcp(self) -> None:
        """Abort the bridge's TCP connection with a RST (SO_LINGER 0)."""
        with self._lock:
            if self._conn is not None:
                self._conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER,
                                      struct.pack("ii", 1, 0))
                self._conn.close()
                self._conn = None

    def messages(self, kind: str, since_s: float = 0.0) -> list[tuple[float, Any]]:
        with self._lock:
            return [(t, msg) for t, msg in self.received if t >= since_s
                    and msg.get_type() == kind]

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + self.heartbeat_period_s
                with self._lock:
                    if self.autopilot_heartbeats:
                        self._write(bytes(m.MAVLink_heartbeat_message(
                            2, 3, 81, 4, 4, 3).pack(self.ap)))
                    if self.gcs_heartbeats:
                        self._write(bytes(m.MAVLink_heartbeat_message(
                            6, 8, 0, 0, 4, 3).pack(self.gcs)))
            self._receive()
            time.sleep(0.002)

    def _receive(self) -> None:
        with self._lock:
            chunks: list[bytes] = []
            if self.transport == "udp":
                while True:
                    try:
                        data, addr = self.sock.recvfrom(65536)
                    except (BlockingIOError, OSError):
                        break
                    self._peer_addr = addr
                    chunks.append(data)
            else:
                try:
                    conn, _ = self.sock.accept()
                    conn.setblocking(False)
                    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    if not self.accepting:
                        conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER,
                                        struct.pack("ii", 1, 0))
                        conn.close()
                        raise BlockingIOError
                    if self._conn is not None:
                        self._conn.close()
                    self._conn = conn
                    self.tcp_accepts += 1
                except (BlockingIOError, OSError):
                    pass
                if self._conn is not None:
                    while True:
                        try:
                            data = self._conn.recv(65536)
                        except (BlockingIOError, OSError):
                            break
                        if not data:
                            self._conn.close()
                            self._conn = None
                            break
                        chunks.append(data)
            if self.silent:
                return
            now = time.monotonic()
            for data in chunks:
                for msg in self.parser.parse_buffer(data) or []:
                    if msg.get_type() != "BAD_DATA":
                        self.received.append((now, msg))


# --- the app stand-in: commands to the controller -------------------------------------------
class RigHandler(PayloadHandlerBase):
    def __init__(self, rig: Rig) -> None:
        self.rig = rig

    def on_command(self, request: CommandRequest, action: ActionReporter) -> CommandOutcome:
        ctrl = self.rig.controller
        if self.rig.failsafe.active:
            return CommandOutcome.denied(DenyReason.FAILSAFE, self.rig.failsafe.describe())
        try:
            if isinstance(request, SetConfigurationRequest):
                theta, delta = request.psi_rad
                ctrl.set_configuration(theta, delta, request.move_time_s)
                self.rig.commander = action.sender
            elif isinstance(request, ModeRequest):
                if request.mode is DriveMode.LIMP:
                    ctrl.limp()
                elif request.mode is DriveMode.HOLD:
                    ctrl.hold()
                else:
                    ctrl.stow()
        except DriveFaultError as exc:
            return CommandOutcome.denied(DenyReason.FAULT, str(exc))
        except ArmError as exc:
            return CommandOutcome.denied(DenyReason.WORKSPACE, str(exc))
        self.rig.commands_executed += 1
        return CommandOutcome.accepted()

    def telemetry_snapshot(self) -> TelemetryState:
        try:
            snap = self.rig.controller.snapshot()
        except DriveFaultError:
            return TelemetryState(health=Health.CRITICAL)
        psi = snap.measured_psi or snap.commanded_psi
        status = self.rig.failsafe.system_status
        return TelemetryState(theta_deg=math.degrees(psi[0]), delta_deg=math.degrees(psi[1]),
                              health=Health(status))

    def on_link_lost(self, peer: PeerKind) -> None:
        self.rig.event("link_lost", peer.name)
        if peer is PeerKind.GCS and self.rig.controller.snapshot().motion_active:
            self.rig.controller.hold()  # the commander is gone: stop its motion
            self.rig.event("safe", "hold: GCS lost during a commanded motion")

    def on_link_restored(self, peer: PeerKind) -> None:
        self.rig.event("link_restored", peer.name)


@dataclass
class Event:
    t_s: float
    kind: str
    text: str


#: ``imu_stale_s`` for the campaigns' *tests*. The rig runs the emulators, the bridge, the
#: controller, the supervisor and the test's own sender in one process and one GIL; on a busy
#: 2-core machine (a CPU hog per core) the IMU emulator's thread can be starved past the
#: product's 0.5 s, and imu_stale then rises in a test about something else (a wall-clock jump,
#: a UDP silence's recovery). The real app is its own process; the e2e harness uses the same
#: 1.5 s for the same reason. The benchmark keeps the product default.
TEST_IMU_STALE_S = 1.5
#: The same for the servo emulator's thread under the load test's flood: 3 missed replies in a
#: row (30 ms) were missed under a CPU hog, and servo_fault rose in a test about the flood.
TEST_SERVO_DROP_AFTER_FAILURES = 10


@dataclass
class RigOptions:
    transport: str = "udp"
    link_timeout_s: float = 1.0
    imu_stale_s: float = 0.5
    recovery_s: float = 0.5
    servo_drop_after_failures: int = 3  # the product's; see TEST_SERVO_DROP_AFTER_FAILURES
    control_rate_hz: float = 100.0
    supervisor_hz: float = 100.0
    imu: bool = True


class Rig:
    def __init__(self, options: RigOptions | None = None) -> None:
        self.options = o = options or RigOptions()
        self.events: list[Event] = []
        self._events_lock = threading.Lock()
        self.commander: tuple[int, int] | None = None
        self.commands_executed = 0
        self.autopilot = FakeAutopilot(o.transport)
        self.plant = ArmPlant()
        self.emulator = ServoEmulator(IDS, 1_000_000, self.plant)
        port = self.emulator.start()
        self.bus = DynamixelBus(BusConfig(port=port, ids=IDS, latency_timer_ms=8.0,
                                          reping_period_s=0.1,
                                          drop_after_failures=o.servo_drop_after_failures))
        self.mapping = TendonMapping(ids=IDS)
        self.controller = ArmController(self.bus, self.mapping, rate_hz=o.control_rate_hz)
        self.failsafe = FailsafeManager(FailsafeSettings(
            heartbeat_timeout_s=o.link_timeout_s, imu_stale_s=o.imu_stale_s,
            recovery_s=o.recovery_s))
        self.store = ParamStore(PARAM_TABLE, path=None, config_values={
            "mavlink.link_timeout_s": o.link_timeout_s})
        self.handler = RigHandler(self)
        self.bridge = MavlinkBridge(BridgeConfig(connection=self.autopilot.bridge_url,
                                                 system_id=1, download_mission=False,
                                                 statustext_rate_per_s=20.0),
                                    self.handler, self.store)
        self.imu_emulator: RvcEmulator | None = None
        self.imu_source: RvcSerialSource | None = None
        self.imu_samples = 0
        self.imu_bad_samples = 0
        self.imu_wrong_samples = 0  # passed the checksum but differ from the truth
        self.last_imu_s = time.monotonic()
        if o.imu:
            self.imu_emulator = RvcEmulator(constant_trajectory(), rate_hz=100.0, seed=3)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.supervisor_ticks = 0
        self.supervisor_late = 0

    # -- lifecycle --------------------------------------------------------------------------
    def start(self) -> Rig:
        self.autopilot.start()
        self.controller.start()
        self.bridge.start()
        if self.imu_emulator is not None:
            self.imu_emulator.start()
            self.imu_source = RvcSerialSource(self.imu_emulator.port)
            self._spawn(self._imu_loop, "rig-imu")
        self._spawn(self._supervise, "rig-supervisor")
        return self

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(2.0)
        self.bridge.stop()
        self.controller.shutdown(stow_first=False)
        self.emulator.stop()
        if self.imu_source is not None:
            self.imu_source.close()
        if self.imu_emulator is not None:
            self.imu_emulator.stop()
        self.autopilot.stop()

    def __enter__(self) -> Rig:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _spawn(self, fn: Callable[[], None], name: str) -> None:
        t = threading.Thread(target=fn, name=name, daemon=True)
        self._threads.append(t)
        t.start()

    def event(self, kind: str, text: str) -> None:
        e = Event(time.monotonic(), kind, text)
        with self._events_lock:
            self.events.append(e)
        log.info("%s: %s", kind, text)

    def events_since(self, t_s: float, kind: str | None = None) -> list[Event]:
        with self._events_lock:
            return [e for e in self.events if e.t_s >= t_s and (kind is None or e.kind == kind)]

    # -- loops ------------------------------------------------------------------------------
    def _imu_loop(self) -> None:
        assert self.imu_source is not None
        while not self._stop.is_set():
            samples = self.imu_source.read(0.05)
            for s in samples:
                q = s.q_imuworld_imu_wxyz
                norm = math.sqrt(sum(c * c for c in q))
                if not all(math.isfinite(c) for c in q) or abs(norm - 1.0) > 1e-6:
                    self.imu_bad_samples += 1
                elif abs(q[0]) < math.cos(math.radians(1.0) / 2):  # truth: identity
                    self.imu_wrong_samples += 1
                self.imu_samples += 1
            if samples:
                self.last_imu_s = time.monotonic()
            for text in self.imu_source.drain_events():
                self.event("imu", text)

    def servo_fault(self) -> str | None:
        try:
            snap = self.controller.snapshot()
        except DriveFaultError as exc:
            return str(exc)
        return servo_fault(snap.servo_health.values(), self.bus.config.drop_after_failures)

    def autopilot_age_s(self, now: float) -> float:
        ap = self.bridge.peers.autopilot
        return now - (ap.last_heartbeat_s if ap is not None else 0.0)

    def _supervise(self) -> None:
        from payload_app.failsafe import HealthInputs

        period = 1.0 / self.options.supervisor_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now - next_t > period:
                self.supervisor_late += 1
                next_t = now
            inputs = HealthInputs(
                now_s=now, autopilot_age_s=self.autopilot_age_s(now),
                imu_age_s=(now - self.last_imu_s) if self.imu_emulator is not None else 0.0,
                estimate_invalid_s=0.0, force_n=0.0, servo_fault=self.servo_fault())
            for ev in self.failsafe.update(inputs):
                if isinstance(ev, FailsafeRaised):
                    self.event("raised", ev.cause.value)
                    self._apply(ev.action)
                    self.bridge.send_statustext(ev.text, 2)
                elif isinstance(ev, FailsafeCleared):
                    self.event("cleared", ev.cause.value)
                    self.bridge.send_statustext(ev.text, 5)
            self.supervisor_ticks += 1
            next_t += period
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def _apply(self, action: str) -> None:
        try:
            if action == "limp":
                self.controller.limp()
            elif action == "stow":
                self.controller.stow()
            else:
                self.controller.hold()
            self.event("safe_commanded", action)
        except (ArmError, DriveFaultError) as exc:
            self.event("safe_failed", f"{action}: {exc}")
            if action != "limp":
                self.controller.limp()

    # -- observations -----------------------------------------------------------------------
    def in_safe_state(self, action: str) -> bool:
        """Checked on the hardware side: limp = torque off in every emulated servo; hold =
        controller holding (no motion) and every goal still."""
        if action == "limp":  # an unplugged servo cannot be reached: the others must be off
            with self.emulator.lock:
                reachable = [i for i, sv in self.emulator.servos.items() if not sv.no_reply]
            torque = self.emulator.torque_enabled()
            return not any(torque[i] for i in reachable)
        snap = self.controller.snapshot()
        return snap.mode in (Mode.HOLD, Mode.LIMP) and not snap.motion_active

    def wait(self, pred: Callable[[], bool], timeout_s: float, step_s: float = 0.001
             ) -> float | None:
        """Seconds until ``pred`` held (None on timeout)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            if pred():
                return time.monotonic() - t0
            time.sleep(step_s)
        return None

    def gcs_command(self, command: int, *params: float) -> None:
        p = [*params, *[0.0] * (7 - len(params))]
        self.autopilot.send(self.autopilot.gcs, m.MAVLink_command_long_message(
            1, 191, command, 0, *p))

    def wait_ready(self, timeout_s: float = 5.0) -> bool:
        return self.wait(lambda: self.bridge.peers.is_up(PeerKind.AUTOPILOT)
                         and self.failsafe.action is None
                         and (self.imu_emulator is None or self.imu_samples > 5),
                         timeout_s, 0.01) is not None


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
    logged: bool = False  # raised and cleared both in the event log and as STATUSTEXT
    notes: list[str] = field(default_factory=list)


CAUSES = {c.value: c for c in Cause}
