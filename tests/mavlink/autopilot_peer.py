"""A minimal autopilot for the bridge tests: heartbeats, ACKs, mission server, streams."""

from __future__ import annotations

import threading
import time
from typing import Any

from testsupport.peer import PeerEnd, m
from testsupport.wait import wait_until


class MiniAutopilot:
    def __init__(self, system_id: int = 1, mission: list[tuple[int, float]] | None = None
                 ) -> None:
        self.peer = PeerEnd("udpin:127.0.0.1:0", system_id=system_id, component_id=1)
        self.commands: list[Any] = []  # COMMAND_LONGs received
        self.mission = mission if mission is not None else [(16, 0.0), (217, 31010.0)]
        self.drop_requests = 0  # ignore this many mission requests (to test retries)
        self.mission_requests: list[Any] = []
        self.mission_acks: list[Any] = []
        self.heartbeats = True
        self.armed = False
        self.seq = 0
        self.total: int | None = None
        self.refuse_intervals: set[int] = set()  # SET_MESSAGE_INTERVAL ids ACKed DENIED
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._lock = threading.Lock()

    @property
    def port(self) -> int:
        return self.peer.port

    def start(self) -> MiniAutopilot:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.peer.close()

    def send(self, msg: Any) -> None:
        with self._lock:
            self.peer.send(msg)

    def wait_received(self, pred: Any, timeout_s: float = 3.0) -> Any:
        """The first message this autopilot received that matches ``pred``. Only its own
        thread reads the socket (two readers would take each other's messages: the flaky
        heartbeat test); tests look at what it recorded."""
        seen = 0

        def matching() -> Any:
            nonlocal seen
            batch = self.peer.received[seen:]
            seen += len(batch)
            return next((msg for msg in batch if pred(msg)), None)

        return wait_until(matching, timeout_s, "a matching message at the autopilot",
                          poll_s=0.005)

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            # the bridge (udpout) has to speak first: udpin learns its address from it
            if self.heartbeats and now >= next_hb and self.peer.conn.clients:
                next_hb = now + 0.2
                base_mode = 1 | (128 if self.armed else 0)  # custom mode enabled (+ armed)
                self.send(m.MAVLink_heartbeat_message(2, 3, base_mode, 4, 4, 3))
            for msg in self.peer.poll():
                self._handle(msg)
            time.sleep(0.003)

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            self.commands.append(msg)
            refused = msg.command == 511 and int(msg.param1) in self.refuse_intervals
            self.send(m.MAVLink_command_ack_message(msg.command, 2 if refused else 0, 0, 0,
                                                   msg.get_srcSystem(), msg.get_srcComponent()))
            if msg.command == 512 and int(msg.param1) == 42:
                self.send_mission_current()
        elif kind == "MISSION_REQUEST_LIST":
            self.mission_requests.append(msg)
            if self.drop_requests > 0:
                self.drop_requests -= 1
                return
            self.send(m.MAVLink_mission_count_message(msg.get_srcSystem(),
                                                      msg.get_srcComponent(),
                                                      len(self.mission), 0))
        elif kind == "MISSION_REQUEST_INT":
            self.mission_requests.append(msg)
            if self.drop_requests > 0:
                self.drop_requests -= 1
                return
            command, p1 = self.mission[msg.seq]
            self.send(m.MAVLink_mission_item_int_message(
                msg.get_srcSystem(), msg.get_srcComponent(), msg.seq, 3, command, 0, 1,
                p1, 0, 0, 0, 473977000, 85456000, 10.0, 0))
        elif kind == "MISSION_ACK":
            self.mission_acks.append(msg)

    def send_mission_current(self) -> None:
        total = self.total if self.total is not None else len(self.mission)
        self.send(m.MAVLink_mission_current_message(self.seq, total, 2, 0))
