"""Load campaign: a COMMAND_LONG flood (mixed valid and invalid) and a parameter-request storm
through the autopilot link while the arm moves, on the component-level rig.

Figures: commands sent, received by the app and answered (every one it received must get its
COMMAND_ACK), datagrams the kernel dropped on either socket (a full receive buffer on a busy
machine: counted apart, never blamed on the app), control-loop deadline misses (the
controller's own counter) during the flood, telemetry that kept flowing (HEARTBEAT, DEBUG_VECT
gaps at the autopilot), PARAM_VALUEs answered, failsafes raised by the load (none wanted).
The rate reached is a figure for ``benchmarks/reliability.py``: the sender is Python too, and
on a busy machine it cannot keep 1,000/s.
"""

from __future__ import annotations

import itertools
import math
import random
import time
from collections import Counter
from dataclasses import dataclass, field

from mavlink_bridge.socket_buffers import udp_kernel_drops
from sitl_tests.reliability.peer import m
from sitl_tests.reliability.rig import GCS, Rig, RigOptions

OUR = (1, 191)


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
    app_received: int = 0  # COMMAND_LONGs addressed to us that the app read
    app_answered: int = 0  # of those, the ones it sent a COMMAND_ACK for
    app_kernel_drops: int = 0  # datagrams the kernel dropped before the app could read them
    peer_kernel_drops: int = 0  # the same at the autopilot's socket (ACKs, telemetry)
    control_ticks: int = 0
    control_ticks_each_s: list[int] = field(default_factory=list)  # per whole second of flood
    deadline_misses: int = 0
    deadline_miss_fraction: float = 0.0
    arm_commands_executed: int = 0
    heartbeat_max_gap_s: float = 0.0
    force_msgs: int = 0
    force_max_gap_s: float = 0.0
    failsafes_raised: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def _max_gap(times: list[float], start: float, end: float) -> float:
    ts = [start, *sorted(t for t in times if start <= t <= end), end]
    return max(b - a for a, b in itertools.pairwise(ts))


def run_load(duration_s: float = 10.0, rate_hz: float = 1000.0, param_list_hz: float = 10.0,
             param_read_hz: float = 200.0, seed: int = 9,
             imu_stale_s: float = RigOptions.imu_stale_s,
             servo_drop_after_failures: int = RigOptions.servo_drop_after_failures
             ) -> LoadResult:
    rng = random.Random(seed)
    res = LoadResult()
    with Rig(RigOptions(transport="udp", imu_stale_s=imu_stale_s,
                        servo_drop_after_failures=servo_drop_after_failures)) as rig:
        if not rig.wait_ready(8.0):
            res.notes.append(f"rig not ready: {rig.failsafe.describe()}")
        ap = rig.autopilot
        snap0 = rig.controller.snapshot()
        executed0 = rig.commands_executed
        stats = rig.bridge.commands.stats
        received0, answered0 = stats.received, stats.answered
        app_drops0 = rig.bridge.link.kernel_drops(max_age_s=0.0)
        peer_drops0 = udp_kernel_drops(ap.sock) or 0
        sent: Counter[int] = Counter()
        valid: Counter[int] = Counter()
        slot_s = 0.005
        per_slot = rate_hz * slot_s
        owed = 0.0
        list_owed = read_owed = 0.0
        names = [s.name.encode() for s in rig.store.table]
        t0 = time.monotonic()
        next_slot = t0
        next_second, ticks_at = t0 + 1.0, snap0.ticks
        while time.monotonic() - t0 < duration_s:
            if time.monotonic() >= next_second:
                ticks = rig.controller.snapshot().ticks
                res.control_ticks_each_s.append(ticks - ticks_at)
                next_second, ticks_at = next_second + 1.0, ticks
            owed += per_slot
            while owed >= 1.0:
                owed -= 1.0
                r = rng.random()
                if r < 0.35:
                    cmd, p = 31010, [rng.uniform(0, 60), rng.uniform(-180, 180), 0.5]
                    valid[cmd] += 1
                elif r < 0.5:
                    cmd, p = 512, [250.0]  # REQUEST_MESSAGE DEBUG_VECT
                    valid[cmd] += 1
                elif r < 0.75:
                    cmd, p = 31010, [rng.choice((math.nan, 200.0, -5.0)), 0.0, 1.0]
                elif r < 0.9:
                    cmd, p = rng.randrange(40000, 40100), [1.0]
                else:
                    cmd, p = 31014, [rng.choice((7.0, 0.5, math.inf))]
                p = [*p, *[0.0] * (7 - len(p))]
                ap.send(ap.gcs, m.MAVLink_command_long_message(*OUR, cmd, 0, *p))
                sent[cmd] += 1
            list_owed += param_list_hz * slot_s
            read_owed += param_read_hz * slot_s
            while list_owed >= 1.0:
                list_owed -= 1.0
                ap.send(ap.gcs, m.MAVLink_param_request_list_message(*OUR))
                res.param_requests += len(names)
            while read_owed >= 1.0:
                read_owed -= 1.0
                ap.send(ap.gcs, m.MAVLink_param_request_read_message(*OUR, rng.choice(names),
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
            drops = rig.bridge.link.kernel_drops(max_age_s=0.0) - app_drops0
            return got + drops >= total_sent and stats.answered == stats.received

        rig.wait(drained, 30.0, 0.05)
        settled_at, last = time.monotonic(), -1
        while time.monotonic() - settled_at < 1.0 and time.monotonic() - t_end < 45.0:
            now_count = len(ap.messages("COMMAND_ACK", t0)) + len(ap.messages("PARAM_VALUE", t0))
            if now_count != last:
                settled_at, last = time.monotonic(), now_count
            time.sleep(0.1)
        res.duration_s = t_end - t0
        res.commands_sent = sum(sent.values())
        res.commands_per_s = res.commands_sent / res.duration_s
        res.valid_sent = sum(valid.values())
        acks: Counter[int] = Counter()
        for _t, msg in ap.messages("COMMAND_ACK", t0):
            if (msg.target_system, msg.target_component) == GCS:
                acks[msg.command] += 1
        res.acks_received = sum(acks.values())
        res.unanswered = sum(max(0, n - acks[c]) for c, n in sent.items())
        # every command of a kind gets an ACK; a valid one is unanswered only if ACKs are
        # missing for its kind
        res.valid_unanswered = sum(min(valid[c], max(0, sent[c] - acks[c])) for c in valid)
        res.param_values = len(ap.messages("PARAM_VALUE", t0))
        res.param_names = len(names)
        res.app_received = stats.received - received0
        res.app_answered = stats.answered - answered0
        res.app_kernel_drops = rig.bridge.link.kernel_drops(max_age_s=0.0) - app_drops0
        res.peer_kernel_drops = (udp_kernel_drops(ap.sock) or 0) - peer_drops0
        res.control_ticks = snap1.ticks - snap0.ticks
        res.deadline_misses = snap1.deadline_misses - snap0.deadline_misses
        res.deadline_miss_fraction = res.deadline_misses / max(1, res.control_ticks
                                                                + res.deadline_misses)
        res.arm_commands_executed = rig.commands_executed - executed0
        hb = [t for t, msg in ap.messages("HEARTBEAT", t0)
              if (msg.get_srcSystem(), msg.get_srcComponent()) == OUR]
        res.heartbeat_max_gap_s = _max_gap(hb, t0, t_end)
        force = [t for t, msg in ap.messages("DEBUG_VECT", t0)]
        res.force_msgs = len(force)
        res.force_max_gap_s = _max_gap(force, t0, t_end)
        res.failsafes_raised = [e.text for e in rig.events_since(t0, "raised")]
    return res
