"""The ``[realtime]`` settings: scheduling policy, CPU affinity and niceness for ``run``.

Applied once, from the main thread at the start of ``continuum-payload run`` and before the
service starts any thread: on Linux the policy, the affinity and the niceness belong to each
thread, and a new thread inherits them from the thread that creates it, so every thread of the
service gets them. The whole process and not only the control and IMU loops: the loops share
the interpreter's lock with the MAVLink I/O and log threads, and a loop at real-time priority
still waits whenever a thread at normal priority holds that lock and has been preempted by the
computer's other work. The kernel's real-time throttling (``sched_rt_runtime_us``, 95 % of
each second by default) keeps a runaway service from locking up the machine.

The interpreter's switch interval is set too (``switch_interval_ms``, 1 ms; Python's own is
5 ms): a loop woken by its IMU frame or its period waits for that lock at most this long
while another thread of the service runs Python code, where 5 ms is half an IMU period.

What the process may not do (SCHED_FIFO/RR or a negative nice without ``CAP_SYS_NICE``, a CPU
it may not use) is logged as a warning that says how to get it, and the service runs on as it
was started: it still flies, only less protected against a busy computer.
"""

from __future__ import annotations

import logging
import os
import sys
from dataclasses import dataclass, field

from payload_app.config import RealtimeConfig

log = logging.getLogger("payload_app")

POLICIES: dict[str, int] = {
    "other": os.SCHED_OTHER,
    "fifo": os.SCHED_FIFO,
    "rr": os.SCHED_RR,
}
POLICY_NAMES = {v: k for k, v in POLICIES.items()}
HOW_TO_GET_IT = ("run it as root, through the systemd unit (deploy/continuum-payload.service: "
                 "CPUSchedulingPolicy=, CPUSchedulingPriority=, Nice=), or with "
                 "AmbientCapabilities=CAP_SYS_NICE")


@dataclass(frozen=True)
class Applied:
    """What the calling thread runs with after :func:`apply`, and what could not be had."""

    policy: str
    priority: int
    cpus: tuple[int, ...]
    nice: int
    warnings: tuple[str, ...] = field(default=())
    switch_interval_ms: float = field(default_factory=lambda: 1000.0 * sys.getswitchinterval())

    def as_dict(self) -> dict[str, object]:
        return {"sched_policy": self.policy, "sched_priority": self.priority,
                "cpu_affinity": list(self.cpus), "nice": self.nice,
                "switch_interval_ms": self.switch_interval_ms,
                "warnings": list(self.warnings)}


def current(tid: int = 0) -> Applied:
    """The scheduling of thread ``tid`` (0: the calling thread) now."""
    policy = os.sched_getscheduler(tid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
    return Applied(policy=POLICY_NAMES.get(policy, str(policy)),
                   priority=os.sched_getparam(tid).sched_priority,
                   cpus=tuple(sorted(os.sched_getaffinity(tid))),
                   nice=os.getpriority(os.PRIO_PROCESS, tid))


def apply(cfg: RealtimeConfig) -> Applied:
    """Apply ``cfg`` to the calling thread (and so to the threads it starts afterwards);
    log and return what it runs with. Never raises for want of privilege: warns instead."""
    warnings: list[str] = []
    sys.setswitchinterval(cfg.switch_interval_ms / 1000.0)  # the process's, not per thread
    if cfg.cpu_affinity:
        warnings += _set_affinity(cfg.cpu_affinity)
    if cfg.nice != 0:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, cfg.nice)
        except PermissionError:
            warnings.append(f"realtime.nice = {cfg.nice}: not permitted (a negative nice needs "
                            f"CAP_SYS_NICE); {HOW_TO_GET_IT}; running at nice "
                            f"{os.getpriority(os.PRIO_PROCESS, 0)}")
    if cfg.sched_policy != "inherit":
        policy = POLICIES[cfg.sched_policy]
        priority = cfg.sched_priority if policy != os.SCHED_OTHER else 0
        try:
            os.sched_setscheduler(0, policy, os.sched_param(priority))
        except PermissionError:
            warnings.append(f"realtime.sched_policy = {cfg.sched_policy!r} (priority "
                            f"{priority}): not permitted (real-time scheduling needs "
                            f"CAP_SYS_NICE); {HOW_TO_GET_IT}; running with "
                            f"{current().policy!r}")
    for text in warnings:
        log.warning("%s", text)
    now = current()
    result = Applied(now.policy, now.priority, now.cpus, now.nice, tuple(warnings))
    if cfg != RealtimeConfig():
        log.info("realtime: policy %s, priority %d, CPUs %s, nice %d", result.policy,
                 result.priority, ",".join(map(str, result.cpus)), result.nice)
    return result


def _set_affinity(cpus: tuple[int, ...]) -> list[str]:
    allowed = os.sched_getaffinity(0)
    usable = sorted(set(cpus) & allowed)
    missing = sorted(set(cpus) - allowed)
    out: list[str] = []
    if missing:
        out.append(f"realtime.cpu_affinity: CPU(s) {', '.join(map(str, missing))} not "
                   f"available to this process (it may use {', '.join(map(str, sorted(allowed)))})"
                   + ("; using the others" if usable else "; affinity left as started"))
    if usable:
        try:
            os.sched_setaffinity(0, usable)
        except OSError as exc:
            out.append(f"realtime.cpu_affinity = {list(cpus)}: {exc.strerror}; affinity left "
                       "as started")
    return out
