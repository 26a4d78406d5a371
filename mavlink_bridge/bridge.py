"""The facade: one I/O thread that owns the link and runs heartbeat, telemetry, commands,
parameters, signing policy, the control lock and the autopilot inputs.

Usage (from the app)::

    store = ParamStore(PARAM_TABLE, path=Path("/var/lib/continuum/params.json"),
                       config_values=flat_config)  # PARAM_TABLE: payload_app.config's
    bridge = MavlinkBridge(BridgeConfig(connection="/dev/ttyAMA0,921600"), handler, store,
                           arm=ArmParams.from_mapping(cfg["arm"]))
    bridge.start()
    ...
    bridge.send_force_now(state)          # fresh estimate, minimal latency
    bridge.send_statustext("contact", severity=Severity.NOTICE)
    bridge.stop()
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import select
import socket
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path
from typing import Any

from arm.params import ArmParams
from continuum_payload.errors import PayloadOperationError
from continuum_payload.threads import name_this_thread
from mavlink_bridge import dialect
from mavlink_bridge.api import (
    AutopilotState,
    CommandResult,
    DenyReason,
    Health,
    MissionCurrent,
    PayloadHandler,
    PeerKind,
    TelemetryState,
)
from mavlink_bridge.autopilot import (
    StreamRequester,
    accelerometer_sample,
    attitude_sample,
    attitude_sample_from_euler,
    autopilot_state,
    mission_current,
)
from mavlink_bridge.commands import (
    CMD_ARM_CONTROL,
    MAV_CMD_REQUEST_MESSAGE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    CommandIn,
    CommandLimits,
    CommandProcessor,
    Denial,
)
from mavlink_bridge.component_metadata import build_metadata
from mavlink_bridge.ftp_codec import PAYLOAD_LEN
from mavlink_bridge.ftp_files import payload_tree
from mavlink_bridge.ftp_server import FtpServer
from mavlink_bridge.link import MavLink, TlogSink
from mavlink_bridge.mission import MissionDownloader
from mavlink_bridge.param_protocol import ParamServer
from mavlink_bridge.params import ParamStore
from mavlink_bridge.peers import PeerTracker
from mavlink_bridge.security import Commander, ControlLock, Security, load_key
from mavlink_bridge.telemetry import (
    MAX_INTERVAL_US,
    MIN_INTERVAL_US,
    MSG_ID_HEARTBEAT,
    StatusTextQueue,
    Stream,
    StreamScheduler,
    encode_force,
    encode_heartbeat,
    encode_stream,
    streams_for_message,
)


class BridgeStateError(PayloadOperationError, RuntimeError):
    """A bridge call that its state does not allow (starting it twice)."""


log = logging.getLogger("mavlink_bridge")

MSG_ID_MESSAGE_INTERVAL: int = dialect.load().MAVLINK_MSG_ID_MESSAGE_INTERVAL
TIMESTAMP_PERSIST_PERIOD_S = 10.0
MAX_TICK_S = 0.05
TIMERS_PERIOD_S = 0.02  # timers run at least this often, and at every deadline
ATTITUDE_EULER_FALLBACK_S = 1.0  # use ATTITUDE once no ATTITUDE_QUATERNION came for this long
SCALED_IMU_FALLBACK_S = 1.0  # use SCALED_IMU once no HIGHRES_IMU came for this long


class Severity(IntEnum):
    """MAV_SEVERITY."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


MAX_FAILED_STEPS = 50  # I/O steps in a row that raise before the I/O thread gives up


@dataclass(frozen=True, slots=True)
class BridgeConfig:
    """What the bridge takes of the app's ``[mavlink]`` section (the app's config schema
    validates it; ``payload_app.startup.bridge_config`` builds this). Telemetry rates and
    timeouts are parameters (ParamStore)."""

    connection: str = "udpout:127.0.0.1:14550"
    baud: int = 57600
    system_id: int | None = None  # None = "auto": the autopilot's, learned from its heartbeat
    fallback_system_id: int = 1  # "auto" only: HEARTBEATs carry this id until then
    component_id: int = 191
    signing_key_file: Path | None = None
    signing_timestamp_file: Path | None = None  # default: <key file>.timestamp
    allowed_commanders: tuple[Commander, ...] = ()
    tlog_file: Path | None = None
    heartbeat_hz: float = 1.0
    statustext_rate_per_s: float = 2.0
    download_mission: bool = True
    # request the autopilot's accelerometer (HIGHRES_IMU, else SCALED_IMU) at ATT_RATE_HZ; the
    # app asks for it only for an arm with mass (its self-load needs the base's acceleration)
    request_acceleration: bool = True


@dataclass(frozen=True, slots=True)
class BridgeStatus:
    connected: bool
    system_id: int | None
    component_id: int
    autopilot_up: bool
    gcs_up: bool
    lock_holder: tuple[int, int] | None
    counters: dict[str, int]
    last_error: str
    missions_downloaded: int
    commands: dict[str, int] = field(default_factory=dict)


class MavlinkBridge:
    """Our MAVLink component. All pymavlink work happens on one I/O thread."""

    def __init__(
        self,
        config: BridgeConfig,
        handler: PayloadHandler,
        params: ParamStore,
        *,
        arm: ArmParams | None = None,
        tlog: TlogSink | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config
        self.handler = handler
        self.params = params  # must hold the parameters the bridge reads (LINK_TIMEOUT, TEL_*, ...)
        self.arm = arm if arm is not None else ArmParams()
        self._clock = clock
        self._system_id: int | None = config.system_id
        self.link = MavLink(
            config.connection, baud=config.baud,
            source_system=config.system_id or config.fallback_system_id,
            source_component=config.component_id, tlog_path=config.tlog_file, tlog=tlog,
            clock=clock,
        )
        self.m = self.link.module
        key = load_key(config.signing_key_file) if config.signing_key_file else None
        ts_path = config.signing_timestamp_file
        if key is not None and ts_path is None and config.signing_key_file is not None:
            ts_path = config.signing_key_file.with_name(config.signing_key_file.name + ".timestamp")
        self.security = Security(key=key, timestamp_path=ts_path,
                                 allowed=config.allowed_commanders)
        self.security.apply(self.link.mav)
        link_timeout = self.params.get("LINK_TIMEOUT")
        self.lock = ControlLock(link_timeout)
        self.peers = PeerTracker(link_timeout, autopilot_system_id=config.system_id)
        self.scheduler = StreamScheduler(
            {s: self.params.get(s.param_name) for s in Stream}
        )
        self.statustext = StatusTextQueue(rate_per_s=config.statustext_rate_per_s)
        self.commands = CommandProcessor(
            handler, self._send_ack, self.post,
            our_ids=self._our_ids, limits=self._limits, authorized=self.security.authorized,
            lock_take=self.lock.try_take, bridge_command=self._bridge_command,
            on_message=self._queue_text, clock=clock, run_posted=self._run_posted,
        )
        self.param_server = ParamServer(
            self.m, self.params, self._send, our_ids=self._our_ids,
            authorized=self.security.authorized, on_changed=self._on_param_changed,
            on_message=self._queue_text,
        )
        self.metadata = build_metadata(self.params.table, config.component_id)
        self.ftp = FtpServer(payload_tree(self.params, self.metadata), clock=clock,
                             on_refused=lambda text: self._queue_text(text, Severity.WARNING))
        self.mission = MissionDownloader(self.m, self._send)
        self.requester = StreamRequester(self.m, self._send)
        self._autopilot_state: AutopilotState | None = None
        self._mission_current: MissionCurrent | None = None
        self._last_quaternion_s = -math.inf
        self._last_highres_imu_s = -math.inf
        self._mission_len: int | None = None
        self._next_heartbeat = 0.0
        self._timers_next = 0.0
        self._next_ts_persist = 0.0
        self._posted: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._status_lock = threading.Lock()
        self._status: BridgeStatus | None = None

    # --- public API (any thread) ----------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            raise BridgeStateError("bridge already started")
        self.link.open()
        self._thread = threading.Thread(target=self._run, name="mavlink-io", daemon=True)
        self._thread.start()

    def restart_io_thread(self) -> None:
        """Start the I/O thread again after it died (all its state lives in the bridge);
        nothing if it is running or the bridge is stopping."""
        if self._stop.is_set() or (self._thread is not None and self._thread.is_alive()
                                   and self._thread is not threading.current_thread()):
            return
        self._thread = threading.Thread(target=self._run, name="mavlink-io", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        with contextlib.suppress(OSError):
            self.security.persist_timestamp()
        self.link.close()
        self._wake_r.close()
        self._wake_w.close()

    def __enter__(self) -> MavlinkBridge:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    def post(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` on the I/O thread soon."""
        self._posted.put(fn)
        self._wake()

    def request_mission_download(self) -> None:
        """Download the autopilot's mission again (nothing if a download is running)."""
        def start() -> None:
            if not self.mission.busy:
                self._start_mission_download(self._clock())
        self.post(start)

    def send_statustext(self, text: str, severity: int = Severity.INFO) -> None:
        """Queue an event text (rate-limited; long texts are chunked)."""
        self.post(lambda: self._queue_text(text, int(severity)))

    def send_force_now(self, state: TelemetryState | None = None) -> None:
        """Send DEBUG_VECT ARM_FORCE now (fresh estimate), from ``state`` or a new snapshot."""
        def send() -> None:
            snapshot = state if state is not None else self._snapshot()
            if snapshot is not None:
                self._send(encode_force(self.m, snapshot, self._time_usec()))
        self.post(send)

    def send_message(self, msg: Any) -> None:
        """Send any message of our dialect from the I/O thread (dropped while the system id is
        still being learned)."""
        self.post(lambda: self._send(msg))

    def status(self) -> BridgeStatus:
        """Snapshot refreshed by the I/O thread on every loop."""
        with self._status_lock:
            if self._status is not None:
                return self._status
        return self._make_status()

    @property
    def system_id(self) -> int | None:
        return self._system_id

    def silent(self, sender: tuple[int, int]) -> bool:
        """True when nothing came from ``sender`` (system id, component id) for longer than
        LINK_TIMEOUT. Safe from any thread (a read of what the I/O thread records)."""
        return self.peers.silent(sender, self._clock())

    # --- I/O thread -----------------------------------------------------------------------
    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            self._wake_w.send(b"\x00")

    def _run(self) -> None:
        name_this_thread()  # `top -H` shows it by its job
        failures = 0
        while not self._stop.is_set():
            try:
                self.step(MAX_TICK_S)
                failures = 0
            except Exception:
                # one bad step is logged and the loop goes on; a step that keeps failing
                # ends the thread, for its owner's thread rule (the service restarts it)
                failures += 1
                if failures >= MAX_FAILED_STEPS:
                    raise
                log.exception("mavlink bridge loop error")
                time.sleep(0.01)
        with contextlib.suppress(Exception):
            self._run_posted()

    def step(self, max_wait_s: float) -> None:
        """One loop iteration: wait for input (or a wake-up), process it, run timers."""
        self.link.maintain()
        now = self._clock()
        wait = max(0.0, min(max_wait_s, self._next_deadline() - now))
        fds: list[Any] = [self._wake_r]
        fd = self.link.fileno()
        if fd is not None:
            fds.append(fd)
        try:
            readable, _, _ = select.select(fds, [], [], wait)
        except (OSError, ValueError):
            readable = []
        if self._wake_r in readable:
            with contextlib.suppress(OSError):
                while self._wake_r.recv(4096):
                    pass
        for msg in self.link.receive():
            try:
                self._dispatch(msg)
            except Exception:
                log.exception("error handling %s", msg.get_type())
        self._run_posted()
        # Timers (heartbeat, streams, texts, peer/lock/mission/request timeouts) run when a
        # deadline is due, or every TIMERS_PERIOD_S: not on each of the ~60 datagrams a
        # second the autopilot sends (attitude at 50 Hz). The status snapshot follows every
        # step, so what status() says agrees with every ACK already sent.
        now = self._clock()
        if now >= self._timers_next or now >= self._next_deadline():
            self._timers_next = now + TIMERS_PERIOD_S
            self._timers(now)
        with self._status_lock:
            self._status = self._make_status()

    def _run_posted(self) -> None:
        while True:
            try:
                fn = self._posted.get_nowait()
            except queue.Empty:
                return
            try:
                fn()
            except Exception:
                log.exception("error in posted bridge work")

    def _next_deadline(self) -> float:
        return min(self._next_heartbeat, self.scheduler.next_deadline())

    def _make_status(self) -> BridgeStatus:
        return BridgeStatus(
            connected=self.link.connected, system_id=self._system_id,
            component_id=self.config.component_id,
            autopilot_up=self.peers.is_up(PeerKind.AUTOPILOT),
            gcs_up=self.peers.is_up(PeerKind.GCS), lock_holder=self.lock.holder,
            counters={**self.link.counters.as_dict(),
                      "kernel_drops": self.link.kernel_drops()},
            last_error=self.link.last_error,
            missions_downloaded=self.mission.completed,
            commands={"received": self.commands.stats.received,
                      "answered": self.commands.stats.answered,
                      "executed": self.commands.stats.executed,
                      "duplicates": self.commands.stats.duplicates,
                      "acks_sent": self.commands.stats.acks_sent,
                      "denied": self.commands.stats.denied},
        )

    # --- sending --------------------------------------------------------------------------
    def _our_ids(self) -> tuple[int, int]:
        return (self._system_id if self._system_id is not None else -1,
                self.config.component_id)

    def _send(self, msg: Any) -> None:
        if self._system_id is None and msg.id != MSG_ID_HEARTBEAT:
            # system id "auto" not learned yet: only heartbeats (with the fallback id), so an
            # autopilot on UDP learns where we are; nothing else until we know our id
            return
        self.link.send(msg)

    def _send_ack(self, target: tuple[int, int], command: int, result: CommandResult,
                  progress: int, reason: int) -> None:
        # status() agrees with every ACK already sent: a client that reads it as soon as its
        # ACK arrives sees what the command did (the lock holder, the counters), not the
        # snapshot of the step before (the I/O thread refreshes it at the end of each step)
        with self._status_lock:
            self._status = self._make_status()
        self._send(self.m.MAVLink_command_ack_message(
            command, int(result), progress, reason, target[0], target[1]))

    def _queue_text(self, text: str, severity: int) -> None:
        self.statustext.push(text, severity)

    # Our time base is the bridge's clock, time.monotonic() by default: on Linux the time since
    # the companion computer booted, as MAVLink's time_boot_ms means it, and the time base of
    # the IMU samples (so ARM_FORCE's time_usec is comparable with the sample log).
    def _time_usec(self) -> int:
        return int(self._clock() * 1e6)

    def _time_boot_ms(self) -> int:
        return int(self._clock() * 1e3) & 0xFFFFFFFF

    def _snapshot(self) -> TelemetryState | None:
        try:
            return self.handler.telemetry_snapshot()
        except Exception:
            log.exception("telemetry_snapshot failed")
            return None

    def _timers(self, now: float) -> None:
        for event, kind in self.peers.check(now):
            if event == "lost":
                self._queue_text(f"link lost: {kind.name.lower()}", Severity.WARNING)
                self._call(self.handler.on_link_lost, kind)
                if kind is PeerKind.AUTOPILOT:
                    self.mission.cancel()
        lost = self.lock.expire(now)
        if lost is not None:
            self._queue_text(f"control released: {lost[0]}:{lost[1]} silent", Severity.NOTICE)
        self.mission.tick(now)
        if self.mission.last_error and not self.mission.busy:
            self._queue_text(self.mission.last_error, Severity.WARNING)
            self.mission.last_error = ""
        self.requester.tick(now)
        if now >= self._next_heartbeat:
            self._next_heartbeat = max(self._next_heartbeat + 1.0 / self.config.heartbeat_hz,
                                       now)
            snapshot = self._snapshot()
            health = snapshot.health if snapshot is not None else Health.CRITICAL
            self._send(encode_heartbeat(self.m, int(health)))
            due = self.scheduler.due(now)
        else:
            due = self.scheduler.due(now)
            snapshot = self._snapshot() if due else None
        if due and snapshot is not None:
            for stream in due:
                for msg in encode_stream(self.m, stream, snapshot, self._time_boot_ms(),
                                         self._time_usec()):
                    self._send(msg)
        for severity, text, chunk_id, chunk_seq in self.statustext.pop_due(now):
            self._send(self.m.MAVLink_statustext_message(severity, text, chunk_id, chunk_seq))
        if self.security.signing and now >= self._next_ts_persist:
            self._next_ts_persist = now + TIMESTAMP_PERSIST_PERIOD_S
            try:
                self.security.persist_timestamp()
            except OSError as exc:
                log.warning("cannot persist signing timestamp: %s", exc.strerror)

    def _call(self, fn: Callable[..., Any], *args: Any) -> Any:
        try:
            return fn(*args)
        except Exception:
            log.exception("handler %s failed", getattr(fn, "__name__", fn))
            return None

    # --- receiving ------------------------------------------------------------------------
    def _from_autopilot(self, msg: Any) -> bool:
        ap = self.peers.autopilot
        return ap is not None and (msg.get_srcSystem(), msg.get_srcComponent()) == (
            ap.system_id, ap.component_id)

    def _dispatch(self, msg: Any) -> None:
        now = self._clock()
        kind = msg.get_type()
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        self.lock.heard(sender, now)
        self.peers.heard(sender, now)
        if kind == "HEARTBEAT":
            self._on_heartbeat(msg, now)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self.commands.handle_command(msg, now)
        elif kind == "COMMAND_CANCEL":
            self.commands.handle_cancel(msg, now)
        elif kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            self.param_server.handle(msg)
        elif kind == "FILE_TRANSFER_PROTOCOL":
            self._on_ftp(msg, sender)
        elif not self._from_autopilot(msg):
            return
        elif kind == "ATTITUDE_QUATERNION":
            self._last_quaternion_s = now
            self._call(self.handler.on_attitude, attitude_sample(msg, now))
        elif kind == "ATTITUDE":
            # Euler angles only if no quaternions come (MAVSDK-based autopilots send ATTITUDE
            # and ignore the ATTITUDE_QUATERNION stream request)
            if now - self._last_quaternion_s > ATTITUDE_EULER_FALLBACK_S:
                self._call(self.handler.on_attitude, attitude_sample_from_euler(msg, now))
        elif kind in ("HIGHRES_IMU", "SCALED_IMU"):
            # SCALED_IMU only if no HIGHRES_IMU comes (ArduPilot boards of ≤ 1 MB flash)
            if kind == "HIGHRES_IMU":
                self._last_highres_imu_s = now
            elif now - self._last_highres_imu_s <= SCALED_IMU_FALLBACK_S:
                return
            sample = accelerometer_sample(msg, now)
            if sample is not None:
                self._call(self.handler.on_acceleration, sample)
        elif kind == "COMMAND_ACK":
            if msg.target_system in (0, self._system_id) and msg.target_component in (
                    0, self.config.component_id):
                self.requester.on_ack(msg, now)
        elif kind == "MISSION_CURRENT":
            self._on_mission_current(msg, now)
        elif kind == "MISSION_COUNT":
            if self._addressed_to_us(msg):
                self._deliver_mission(self.mission.on_count(msg, now))
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            if self._addressed_to_us(msg):
                self._deliver_mission(self.mission.on_item(msg, now))
        elif kind == "MISSION_ACK":
            # the autopilot accepted an upload (from a GCS): the mission changed
            if (getattr(msg, "mission_type", 0) == 0 and msg.type == 0
                    and not self._addressed_to_us(msg)):
                self._start_mission_download(now)

    def _on_ftp(self, msg: Any, sender: tuple[int, int]) -> None:
        # to our component only (the autopilot answers FTP sent to its own or to component 0)
        if msg.target_system not in (0, self._system_id) or (
                msg.target_component != self.config.component_id):
            return
        for reply in self.ftp.handle(bytes(msg.payload), sender):
            self._send(self.m.MAVLink_file_transfer_protocol_message(
                0, sender[0], sender[1], list(reply.ljust(PAYLOAD_LEN, b"\x00"))))

    def _addressed_to_us(self, msg: Any) -> bool:
        return msg.target_system == self._system_id and msg.target_component in (
            0, self.config.component_id)

    def _on_heartbeat(self, msg: Any, now: float) -> None:
        events = self.peers.on_heartbeat(msg, now)
        if self._from_autopilot(msg):
            if self._system_id is None:
                self._system_id = msg.get_srcSystem()
                self.link.set_source_system(self._system_id)
                self._next_heartbeat = now  # announce ourselves at once
            state = autopilot_state(msg)
            if state != self._autopilot_state:
                self._autopilot_state = state
                self._call(self.handler.on_autopilot_state, state)
        for event, kind in events:
            if event == "restored":
                self._call(self.handler.on_link_restored, kind)
                if kind is PeerKind.AUTOPILOT and self.peers.autopilot is not None:
                    ap = (self.peers.autopilot.system_id, self.peers.autopilot.component_id)
                    self.requester.request_streams(
                        ap, self.params.get("ATT_RATE_HZ"), now,
                        acceleration=self.config.request_acceleration)
                    self._start_mission_download(now)

    def _start_mission_download(self, now: float) -> None:
        ap = self.peers.autopilot
        if self.config.download_mission and ap is not None and self._system_id is not None:
            self.mission.start((ap.system_id, ap.component_id), now)

    def _deliver_mission(self, mission: Any) -> None:
        if mission is not None:
            self._mission_len = len(mission.items)
            self._call(self.handler.on_mission, mission)
        elif self.mission.last_error and not self.mission.busy:
            self._queue_text(self.mission.last_error, Severity.WARNING)
            self.mission.last_error = ""

    def _on_mission_current(self, msg: Any, now: float) -> None:
        current = mission_current(msg)
        previous = self._mission_current
        self._mission_current = current
        if previous != current:
            self._call(self.handler.on_mission_current, current)
        changed = previous is not None and (
            (current.mission_id != previous.mission_id)
            or (current.total != previous.total)
        )
        if not changed and self._mission_len is not None and current.total:
            # ArduPilot's MISSION_CURRENT.total excludes home (item 0); PX4's does not
            changed = current.total not in (self._mission_len, self._mission_len - 1)
        if changed:
            self._start_mission_download(now)

    # --- bridge-owned commands and params -------------------------------------------------
    def command_limits(self) -> CommandLimits:
        """The ranges a command is checked against now (they follow the parameters)."""
        return self._limits()

    def _limits(self) -> CommandLimits:
        # ARM_THETA_MAX may lower the arm model's θ_max at run time, never raise it: the
        # model the app runs was built with arm.theta_max_deg at start-up
        return CommandLimits(
            theta_max_deg=min(self.params.get("ARM_THETA_MAX"), self.arm.theta_max_deg),
            move_time_max_s=self.params.get("CMD_MOVE_T_MAX"),
            arm_length_m=self.arm.length_m,
        )

    def _bridge_command(self, cmd: CommandIn, now: float) -> Denial | None:
        p = cmd.params
        if cmd.command == MAV_CMD_SET_MESSAGE_INTERVAL:
            if not (math.isfinite(p[0]) and math.isfinite(p[1])):
                return Denial(DenyReason.NOT_A_NUMBER, "SET_MESSAGE_INTERVAL p1, p2 must be finite")
            msg_id, interval = int(p[0]), p[1]
            if msg_id == MSG_ID_HEARTBEAT:
                return Denial(DenyReason.INTERVAL_RANGE, "HEARTBEAT stays at 1 Hz")
            if not streams_for_message(msg_id):
                return Denial(DenyReason.UNKNOWN_MESSAGE, f"message {msg_id} is not ours")
            if interval not in (-1.0, 0.0) and not MIN_INTERVAL_US <= interval <= MAX_INTERVAL_US:
                return Denial(
                    DenyReason.INTERVAL_RANGE,
                    f"interval {interval:g} us outside {MIN_INTERVAL_US}..{MAX_INTERVAL_US}",
                )
            self.scheduler.set_message_interval(msg_id, interval)
            return None
        if cmd.command == MAV_CMD_REQUEST_MESSAGE:
            if not math.isfinite(p[0]):
                return Denial(DenyReason.NOT_A_NUMBER, "REQUEST_MESSAGE p1 must be finite")
            msg_id = int(p[0])
            reply = self._requested_messages(msg_id, p[1])
            if reply is None:
                return Denial(DenyReason.UNKNOWN_MESSAGE, f"message {msg_id} is not ours")
            self.post(lambda: [self._send(m) for m in reply()])  # after the ACK
            return None
        if cmd.command == CMD_ARM_CONTROL:
            if p[0] == 1.0:
                if self.lock.try_take(cmd.sender, now):
                    return None
                return Denial(DenyReason.LOCKED, "another commander holds the arm",
                              CommandResult.TEMPORARILY_REJECTED)
            if p[0] == 0.0:
                if self.lock.release(cmd.sender) or self.lock.holder is None:
                    return None
                return Denial(DenyReason.LOCKED, "the lock is held by another commander")
            return Denial(DenyReason.BAD_ENUM, "ARM_CONTROL p1 must be 0 release or 1 take")
        return Denial(DenyReason.NONE, "unsupported", CommandResult.UNSUPPORTED)

    def _requested_messages(self, msg_id: int, p2: float) -> Callable[[], list[Any]] | None:
        if msg_id == MSG_ID_HEARTBEAT:
            def heartbeat() -> list[Any]:
                snapshot = self._snapshot()
                health = snapshot.health if snapshot is not None else Health.CRITICAL
                return [encode_heartbeat(self.m, int(health))]
            return heartbeat
        if msg_id == self.m.MAVLINK_MSG_ID_COMPONENT_METADATA:
            return lambda: [self.m.MAVLink_component_metadata_message(
                self._time_boot_ms(), self.metadata.general_crc,
                self.metadata.general_uri.encode("ascii"))]
        if msg_id == MSG_ID_MESSAGE_INTERVAL and math.isfinite(p2):
            asked = int(p2)
            if not streams_for_message(asked):
                return None
            return lambda: [self.m.MAVLink_message_interval_message(
                asked, self.scheduler.interval_us(asked))]
        streams = streams_for_message(msg_id)
        if not streams:
            return None

        def stream_messages() -> list[Any]:
            snapshot = self._snapshot()
            if snapshot is None:
                return []
            out: list[Any] = []
            for stream in streams:
                out.extend(encode_stream(self.m, stream, snapshot, self._time_boot_ms(),
                                         self._time_usec()))
            return out
        return stream_messages

    def _on_param_changed(self, name: str, value: float) -> bool:
        try:
            if self.handler.on_param_changed(name, value) is False:
                return False
        except Exception:
            log.exception("on_param_changed(%s) failed; value refused", name)
            return False
        for stream in Stream:
            if stream.param_name == name:
                self.scheduler.set_rate_hz(stream, value)
        if name == "LINK_TIMEOUT":
            self.peers.timeout_s = value
            self.lock.timeout_s = value
        return True


def flatten_config(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"estimator": {"contact_threshold_n": 1}} → {"estimator.contact_threshold_n": 1}, the
    form :class:`ParamStore` takes as ``config_values``."""
    out: dict[str, Any] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten_config(value, name + "."))
        else:
            out[name] = value
    return out

