"""Load campaign on the real service: a COMMAND_LONG flood (mixed valid and invalid) and a
parameter-request storm from the GCS, routed by the mocked autopilot to the service, while the
arm moves.

Figures: commands sent, received by the service and answered (every one it received must get
its COMMAND_ACK), datagrams the kernel dropped on the way (a full receive buffer on a busy
machine: counted apart, never blamed on the service) — to the service at the mock's GCS socket
and the service's own, back at the mock's companion socket and the GCS's —, control-loop
deadline misses (the controller's own counter) during the flood, telemetry that kept flowing
(HEARTBEAT, DEBUG_VECT gaps as the mocked autopilot received them), PARAM_VALUEs answered,
failsafes raised by the load (none wanted). The rate reached is a figure for
``benchmarks/reliability.py``: the sender and the mocked autopilot's router are Python too, in
the service's process, and on a busy machine they cannot keep 1,000/s.
"""

from __future__ import annotations

import itertools
import math
import random
import time
from collections import Counter
from dataclasses import dataclass, field

from mavlink_bridge.api import CommandResult
from mavlink_bridge.commands import (
    CMD_ARM_MODE,
    CMD_ARM_SET_CONFIGURATION,
    CMD_ARM_SET_TIP_POSITION,
    MAV_CMD_REQUEST_MESSAGE,
)
from mavlink_bridge.socket_buffers import udp_kernel_drops
from sitl_tests.reliability.rig import (
    GCS,
    OUR,
    RUNS,
    Rig,
    RigOptions,
    mock_link_socket,
    mock_received,
)
from testsupport.peer import m
from testsupport.wait import for_duration, seconds_until


@dataclass
class LoadResult:
    duration_s: float = 0.0
    commands_sent: int = 0
    commands_per_s: float = 0.0
    valid_sent: int = 0
    acks_received: int = 0
    unanswered: int = 0
    valid_unanswered: int = 0
    param_requests: int = 0
    param_values: int = 0
    param_names: int = 0  # PARAM_VALUEs one PARAM_REQUEST_LIST brings
    app_received: int = 0  # COMMAND_LONGs addressed to us that the service read
    app_answered: int = 0  # of those, the ones it sent a COMMAND_ACK for
    app_kernel_drops: int = 0  # datagrams the kernel dropped on the way to the service
    peer_kernel_drops: int = 0  # the same on the way back (ACKs, telemetry)
    control_ticks: int = 0
    control_ticks_each_s: list[int] = field(default_factory=list)  # per whole second of flood
    deadline_misses: int = 0
    deadline_miss_fraction: float = 0.0
    arm_commands_executed: int = 0  # ARM_SET_CONFIGURATIONs the service started (IN_PROGRESS)
    heartbeat_max_gap_s: float = 0.0
    force_msgs: int = 0
    force_max_gap_s: float = 0.0
    failsafes_raised: list[str] = field(default_factory=list)
    failsafe_after: str = ""  # a failsafe still active well after the flood ("" = none)
    malformed_sent: int = 0  # malformed commands sent one by one after the flood
    malformed_unanswered: int = 0
    malformed_not_denied: int = 0  # answered ACCEPTED or IN_PROGRESS
    malformed_moved: int = 0
    notes: list[str] = field(default_factory=list)


def _max_gap(times: list[float], start: float, end: float) -> float:
    ts = [start, *sorted(t for t in times if start <= t <= end), end]
    return max(b - a for a, b in itertools.pairwise(ts))


def run_load(duration_s: float = 10.0, rate_hz: float = 1000.0, param_list_hz: float = 10.0,
             param_read_hz: float = 200.0, seed: int = 9, options: RigOptions | None = None
             ) -> LoadResult:
    rng = random.Random(seed)
    res = LoadResult()
    with Rig(options, record=400_000) as rig:
        if not rig.wait_ready(10.0):
            res.notes.append(f"rig not ready: {rig.service.failsafe.describe()}")
        ap, gcs, bridge = rig.autopilot, rig.gcs, rig.service.bridge
        assert bridge is not None
        ap_in, ap_out = mock_link_socket(ap, "gcs"), mock_link_socket(ap, "companion")

        def app_drops() -> int:  # on the way to the service: the mock's GCS socket, the app's
            return (udp_kernel_drops(ap_in) or 0) + bridge.link.kernel_drops(max_age_s=0.0)

        def peer_drops() -> int:  # on the way back: the mock's companion socket, the GCS's
            return (udp_kernel_drops(ap_out) or 0) + (udp_kernel_drops(gcs.peer.conn.port) or 0)

        snap0 = rig.controller.snapshot()
        stats = bridge.commands.stats
        received0, answered0 = stats.received, stats.answered
        app_drops0, peer_drops0 = app_drops(), peer_drops()
        sent: Counter[int] = Counter()
        valid: Counter[int] = Counter()
        slot_s = 0.005
        per_slot = rate_hz * slot_s
        owed = 0.0
        list_owed = read_owed = 0.0
        names = [s.name.encode() for s in bridge.params.table]
        t0 = time.monotonic()
        next_slot = t0
        next_second, ticks_at = t0 + 1.0, snap0.ticks
        for _ in for_duration(duration_s):
            if time.monotonic() >= next_second:
                ticks = rig.controller.snapshot().ticks
                res.control_ticks_each_s.append(ticks - ticks_at)
                next_second, ticks_at = next_second + 1.0, ticks
            owed += per_slot
            while owed >= 1.0:
                owed -= 1.0
                r = rng.random()
                if r < 0.35:
                    cmd = CMD_ARM_SET_CONFIGURATION
                    p = [rng.uniform(0, 60), rng.uniform(-180, 180), 0.5]
                    valid[cmd] += 1
                elif r < 0.5:
                    cmd, p = MAV_CMD_REQUEST_MESSAGE, [250.0]  # DEBUG_VECT
                    valid[cmd] += 1
                elif r < 0.75:
                    cmd = CMD_ARM_SET_CONFIGURATION
                    p = [rng.choice((math.nan, 200.0, -5.0)), 0.0, 1.0]
                elif r < 0.9:
                    cmd, p = rng.randrange(40000, 40100), [1.0]
                else:
                    cmd, p = CMD_ARM_MODE, [rng.choice((7.0, 0.5, math.inf))]
                p = [*p, *[0.0] * (7 - len(p))]
                gcs.send(m.MAVLink_command_long_message(*OUR, cmd, 0, *p))
                sent[cmd] += 1
            list_owed += param_list_hz * slot_s
            read_owed += param_read_hz * slot_s
            while list_owed >= 1.0:
                list_owed -= 1.0
                gcs.send(m.MAVLink_param_request_list_message(*OUR))
                res.param_requests += len(names)
            while read_owed >= 1.0:
                read_owed -= 1.0
                gcs.send(m.MAVLink_param_request_read_message(*OUR, rng.choice(names),
                                                                     -1))
                res.param_requests += 1
            next_slot += slot_s
            delay = next_slot - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        t_end = time.monotonic()
        snap1 = rig.controller.snapshot()
        # the backlog drains: every command sent is read by the app (or counted dropped by the
        # kernel) and answered, and the answers stop arriving. On a busy machine this takes
        # seconds (a fixed 1.5 s left 204 of 3,995 commands unread in the socket, not lost)
        total_sent = sum(sent.values())

        def drained() -> bool:
            got = stats.received - received0
            drops = app_drops() - app_drops0
            return got + drops >= total_sent and stats.answered == stats.received

        rig.wait(drained, 30.0, 0.05)
        last = [-1, time.monotonic()]  # the count of answers, since when it is that

        def quiet_for_1_s() -> bool:
            count = len(gcs.messages("COMMAND_ACK", t0)) + len(gcs.messages("PARAM_VALUE", t0))
            if count != last[0]:
                last[:] = [count, time.monotonic()]
            return time.monotonic() - last[1] >= 1.0

        seconds_until(quiet_for_1_s, max(0.0, 45.0 - (time.monotonic() - t_end)), poll_s=0.1)
        res.duration_s = t_end - t0
        res.commands_sent = sum(sent.values())
        res.commands_per_s = res.commands_sent / res.duration_s
        res.valid_sent = sum(valid.values())
        acks: Counter[int] = Counter()
        executed = 0
        for _t, msg in gcs.messages("COMMAND_ACK", t0):
            if (msg.target_system, msg.target_component) == GCS:
                acks[msg.command] += 1
                executed += (msg.command == CMD_ARM_SET_CONFIGURATION
                             and msg.result == CommandResult.IN_PROGRESS)
        res.acks_received = sum(acks.values())
        res.unanswered = sum(max(0, n - acks[c]) for c, n in sent.items())
        # every command of a kind gets an ACK; a valid one is unanswered only if ACKs are
        # missing for its kind
        res.valid_unanswered = sum(min(valid[c], max(0, sent[c] - acks[c])) for c in valid)
        res.param_values = len(gcs.messages("PARAM_VALUE", t0))
        res.param_names = len(names)
        res.app_received = stats.received - received0
        res.app_answered = stats.answered - answered0
        res.app_kernel_drops = app_drops() - app_drops0
        res.peer_kernel_drops = peer_drops() - peer_drops0
        res.control_ticks = snap1.ticks - snap0.ticks
        res.deadline_misses = snap1.deadline_misses - snap0.deadline_misses
        res.deadline_miss_fraction = res.deadline_misses / max(1, res.control_ticks
                                                                + res.deadline_misses)
        res.arm_commands_executed = executed
        from_us = [(r.time_s, r.msg.get_type()) for r in mock_received(ap)
                   if r.link == "companion" and r.time_s >= t0
                   and (r.msg.get_srcSystem(), r.msg.get_srcComponent()) == OUR]
        hb = [t for t, kind in from_us if kind == "HEARTBEAT"]
        res.heartbeat_max_gap_s = _max_gap(hb, t0, t_end)
        force = [t for t, kind in from_us if kind == "DEBUG_VECT"]
        res.force_msgs = len(force)
        res.force_max_gap_s = _max_gap(force, t0, t_end)
        res.failsafes_raised = [e.text for e in rig.events_since(t0, "raised")]
        # a flood on a starved machine may delay heartbeats past the timeout: the service
        # must then recover by itself once the flood is over
        rig.wait(rig.failsafe_idle, 15.0, 0.05)
        res.failsafe_after = rig.service.failsafe.describe() if not rig.failsafe_idle() else ""
        _malformed_one_by_one(rig, res)
    return res


#: Malformed commands sent one at a time after the flood, while the arm holds: each must be
#: answered, refused (not ACCEPTED / IN_PROGRESS), and move nothing.
MALFORMED: tuple[tuple[int, tuple[float, ...]], ...] = (
    (CMD_ARM_SET_CONFIGURATION, (math.nan, 0.0, 1.0)),
    (CMD_ARM_SET_CONFIGURATION, (500.0, 0.0, 1.0)),
    (CMD_ARM_SET_CONFIGURATION, (30.0, 0.0, -1.0)),
    (CMD_ARM_SET_CONFIGURATION, (30.0, math.inf, 1.0)),
    (CMD_ARM_SET_TIP_POSITION, (math.nan, 0.0, 100.0, 1.0)),  # x, y, z mm, s
    (CMD_ARM_MODE, (7.0,)),
    (CMD_ARM_MODE, (math.inf,)),
    (40042, (1.0,)),  # not a command of ours
)


def _malformed_one_by_one(rig: Rig, res: LoadResult) -> None:
    for command, params in MALFORMED:
        what = f"{command} {params}"
        for attempt in range(3):  # again if a failsafe came or went meanwhile (it moves)
            rig.wait(lambda: rig.failsafe_idle() and not rig.motion_active(), 10.0)
            before = rig.controller.snapshot().commanded_psi
            t = time.monotonic()
            rig.gcs.command(command, *params)
            ack = rig.ack_after(t, command, 10.0)  # bounded; a busy machine may be slow
            time.sleep(0.2)
            snap = rig.controller.snapshot()
            if rig.events_since(t, "raised") or rig.events_since(t, "cleared"):
                if attempt < 2:
                    continue
                res.notes.append(f"malformed {what}: a failsafe came or went each time")
            res.malformed_sent += 1
            if ack is None:
                res.malformed_unanswered += 1
                res.notes.append(f"malformed {what}: no ACK")
            elif ack.result in RUNS:
                res.malformed_not_denied += 1
                res.notes.append(f"malformed {what}: ACK result {ack.result}")
            if snap.motion_active or snap.commanded_psi != before:
                res.malformed_moved += 1
                res.notes.append(f"malformed {what} moved the arm ({before} → "
                                 f"{snap.commanded_psi}, ACK "
                                 f"{None if ack is None else ack.result})")
            break
