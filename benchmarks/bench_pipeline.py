"""Pipeline benchmark: IMU frame → force estimate → DEBUG_VECT on UDP; CPU; deadline misses.

The app runs as it does on a companion computer: ``continuum-payload run --config FILE`` in its
own process, with its real drivers (Dynamixel Protocol 2.0 through ``dynamixel-sdk``, BNO08x
UART-RVC through ``pyserial``) on pseudo-terminals. This process is the rig
(:class:`payload_app.sim.rig.EmulatedRig`): emulated servos with the arm plant, the RVC
emulator, the perch bar, and the mocked ArduPilot (the app's TCP link like SITL's SERIAL1; the
"GCS" here listens on one of its UDP links). Prints JSON:

- ``latency``: telemetry at the IMU rate (``mavlink.force_on_sample``: one DEBUG_VECT ARM_FORCE
  per IMU sample). From the rig writing an RVC frame's last byte into the pty to the DEBUG_VECT
  with that sample's estimate arriving at the GCS's UDP socket (through the autopilot's
  routing, as a GCS sees it): p50/p99/max in ms. ARM_FORCE's ``time_usec`` is the IMU sample's
  time on the host's clock (CLOCK_MONOTONIC, shared by both processes), so each DEBUG_VECT is
  matched to the frame written nearest that time (among those written before the DEBUG_VECT
  arrived). ``summary.app_read_to_sent_p50_ms``/``_p99_ms`` are the app's own part, from its
  run summary (``imu_read_to_published_ms``: the frame's bytes read from the pty to its
  DEBUG_VECT sent); the rest is the app's wake-up, the autopilot's routing and the GCS. The
  two stages are reported apart: ``frame_to_sample`` (the sample's time
  minus the frame's write) and ``sample_to_gcs`` (estimate, telemetry, autopilot routing,
  UDP). The app stamps a sample with when the sensor sent it (``RvcParser``'s frame clock:
  the frame grid at the earliest arrival seen), which is before most frames' writes (the
  rig's writer wakes a little late each period): ``frame_to_sample`` is then negative, a few
  tenths of a ms. (Matched to the last frame written *before* the stamp, as until
  2026-12-24, such a sample took the frame before its own, and the latency read 10 ms high.)
- ``nominal``: the configured rates (ARM_FORCE at 10 Hz, IMU 100 Hz, control 50 Hz).
- ``ardupilot_routing``: the ``latency`` scenario with a real ArduCopter SITL
  (``ARDUPILOT_SITL_BIN``) instead of the mocked autopilot: the app on SITL's SERIAL1 (TCP
  5762 + 10·I), the GCS on SERIAL0 (5760 + 10·I), so the DEBUG_VECT crosses ArduPilot's
  routing (its main loop, two TCP links). The rig's vehicle attitude is the ATTITUDE_QUATERNION
  the GCS gets from SITL. Without the variable: ``{"skipped": reason}``. One SITL per run.
- ``contention`` (only with ``--only contention``): the ``nominal`` scenario on a busy
  computer, one busy loop per core (``python -c "while True: pass"``, at the benchmark's own
  niceness) running from before the launch to the stop; once with the config's ``[realtime]``
  left as started, once with ``sched_policy = "fifo"`` (needs CAP_SYS_NICE, e.g. root; the
  app's warning is reported otherwise). The rig stands for hardware, which a busy computer
  does not slow down: where permitted it runs at SCHED_FIFO above the app for this scenario.
  Reports the loops' deadline misses in % of their periods since "Arm ready" and the failsafes
  raised after it (none is expected: nothing is wrong with the rig).
- All: the app process's CPU use in % of one core (user + system from ``/proc/<pid>/stat``,
  over the measured window only; start-up excluded), and by thread (``cpu_percent_by_thread``,
  by the OS names the service gives its threads: ``imu-loop``, ``arm-controller``,
  ``mavlink-io``, ``supervisor``, ``log-writer``), its peak RSS, launch → the app's first
  HEARTBEAT and launch → "Arm ready" at the GCS, the loop accounting (iterations, deadline
  misses, jitter) the app logs on a clean stop, and failsafes raised after "Arm ready".
  ``summary.targets`` puts the issue-13 targets next to the medians.

Usage: ``python benchmarks/bench_pipeline.py [--duration S] [--repeat N] [--only SCENARIO]``
(default 15 s per scenario, each scenario but ``contention`` run 3 times). ``summary`` gives
the median and the range over the runs: on a shared virtual machine the same code measures
±15 % apart from one minute to the next, so one run says little. Numbers depend on the
machine and its load; ``met`` compares a median with its target, the exit status does not.
"""

from __future__ import annotations

import argparse
import bisect
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import testsupport  # noqa: E402, F401  (MAVLink 2 for pymavlink, before it is imported)

# isort: split
import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from payload_app import sitl as ap  # noqa: E402
from payload_app.cmd_demo import DEMO_CONFIG  # noqa: E402
from payload_app.sim.rig import EmulatedRig  # noqa: E402
from testsupport.peer import Peer  # noqa: E402
from testsupport.wait import wait_until  # noqa: E402

SCENARIOS = ("latency", "nominal", "ardupilot_routing", "contention")
DEFAULT_SCENARIOS = ("latency", "nominal", "ardupilot_routing")
#: issue 13's targets for the figures in ``summary.targets`` (upper bounds)
TARGETS = {"peak_rss_mb": 90.0, "launch_to_first_heartbeat_s": 1.0,
           "launch_to_arm_ready_s": 4.0, "cpu_percent_nominal": 6.0, "latency_p99_ms": 2.0,
           "contention_deadline_miss_percent": 1.0, "contention_failsafes": 0}
RT_SETTINGS = {"sched_policy": "fifo", "sched_priority": 10}
RIG_RT_PRIORITY = 20  # the rig above the app: it stands for hardware
FAILSAFE_RAISED = re.compile(r"^Failsafe (\w+): ")
CLK_TCK = os.sysconf("SC_CLK_TCK")
SETTLE_S = 2.0  # after "Arm ready": let start-up work (tare, first mission check) finish
ESTIMATOR_KIND: str | None = None  # --estimator: in place of the demo config's


def process_cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def threads_cpu_s(pid: int) -> dict[str, float]:
    """CPU seconds (user + system) of each of the process's threads by their OS name (the
    service names its threads by their job: ``continuum_payload.threads``); threads of one
    name are summed, a thread gone meanwhile is left out."""
    out: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (task / "comm").read_text().strip()
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / CLK_TCK
    return out


def peak_rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def app_config(telemetry_at_imu_rate: bool,
               realtime: dict[str, Any] | None = None) -> dict[str, dict[str, Any]]:
    data = {k: dict(v) for k, v in DEMO_CONFIG.items()}
    data["sim"] = {"bar": False}  # hover in free air: no scenario, the app just runs
    if ESTIMATOR_KIND is not None:
        data["estimator"]["kind"] = ESTIMATOR_KIND
    if telemetry_at_imu_rate:
        data["mavlink"]["force_on_sample"] = True
        data["mavlink"]["force_rate_hz"] = 0.0
    if realtime:
        data["realtime"] = dict(realtime)
    return data


class GcsRecorder:
    """The tests' GCS (:class:`testsupport.harness.Peer`: heartbeats at 1 Hz while it pumps) on
    a link of the autopilot (``url``), pumped by a thread, recording as each message arrives:
    ARM_FORCE, the app's texts and first HEARTBEAT, the autopilot's latest
    ATTITUDE_QUATERNION."""

    def __init__(self, url: str) -> None:
        self.gcs = Peer(mavutil.mavlink_connection(url, source_system=255, source_component=190,
                                                  dialect="ardupilotmega"))
        self.gcs.listeners.append(self._record)
        self.forces: list[tuple[float, float]] = []  # (received at, sample time), monotonic s
        self.texts: list[str] = []
        self.text_times: list[float] = []  # monotonic s each of ``texts`` arrived
        self.first_app_heartbeat: float | None = None  # monotonic s
        self.autopilot_heard = threading.Event()
        self.q_ned_body: np.ndarray | None = None
        self.recording = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-gcs", daemon=True)
        self._thread.start()

    @property
    def conn(self) -> Any:
        return self.gcs.conn

    def _run(self) -> None:
        while not self._stop.is_set():
            self.gcs.pump(0.05)
            self.gcs.seen.clear()  # everything is recorded as it arrives

    def _record(self, m: Any) -> None:
        now = time.monotonic()
        kind = m.get_type()
        if m.get_srcComponent() == 1:  # the autopilot
            self.autopilot_heard.set()
            if kind == "ATTITUDE_QUATERNION":
                self.q_ned_body = np.array([m.q1, m.q2, m.q3, m.q4])
            return
        if m.get_srcComponent() != 191:
            return
        if kind == "HEARTBEAT":
            if self.first_app_heartbeat is None:
                self.first_app_heartbeat = now
        elif kind == "STATUSTEXT":
            self.text_times.append(now)
            self.texts.append(m.text)
        elif kind == "DEBUG_VECT" and self.recording:
            self.forces.append((now, m.time_usec * 1e-6))

    def text_time(self, text: str) -> float | None:
        """When the first text containing ``text`` arrived (monotonic s), or None."""
        return next((t for t, x in zip(self.text_times, self.texts, strict=True) if text in x),
                    None)

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.gcs.close()


def run(duration_s: float, telemetry_at_imu_rate: bool,
        realtime: dict[str, Any] | None = None, busy_loops: int = 0) -> dict[str, Any]:
    frames: list[float] = []
    log_dir = tempfile.mkdtemp(prefix="bench-pipeline-")
    with EmulatedRig(app_config(telemetry_at_imu_rate, realtime),
                     frame_hook=frames.append) as rig:
        assert rig.autopilot is not None
        gcs = GcsRecorder(f"udpout:127.0.0.1:{rig.autopilot.link_port('gcs')}")
        # the rig settles (its autopilot streams) before the app is launched
        if not gcs.autopilot_heard.wait(30.0):
            raise RuntimeError("the rig's mocked autopilot never reached the GCS")
        with BusyLoops(busy_loops):
            result = measure(rig, gcs, log_dir, frames, duration_s)
    return finish(result, frames, gcs, telemetry_at_imu_rate)


class BusyLoops:
    """``n`` processes spinning at this process's niceness (the computer's other work)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.procs: list[subprocess.Popen[bytes]] = []

    def __enter__(self) -> BusyLoops:
        for _ in range(self.n):
            self.procs.append(subprocess.Popen(  # normal policy, even from a real-time rig
                [sys.executable, "-c", "import os; os.sched_setscheduler(0, os.SCHED_OTHER, "
                 "os.sched_param(0))\nwhile True: pass"]))
        return self

    def __exit__(self, *exc: object) -> None:
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait()


def run_ardupilot(duration_s: float, binary: str) -> dict[str, Any]:
    """The latency scenario through ArduCopter SITL's routing (see the module docstring)."""
    frames: list[float] = []
    work = Path(tempfile.mkdtemp(prefix="bench-pipeline-sitl-"))
    try:
        sitl = ap.start_sitl(binary, work)
    except ap.SitlError as exc:  # no free instance
        return {"skipped": str(exc)}
    gcs: GcsRecorder | None = None
    try:
        wait_until(lambda: sitl.proc.poll() is not None or not ap.port_free(sitl.gcs_port),
                   30.0, f"SITL to listen on {sitl.gcs_port}; see {sitl.output}", poll_s=0.1)
        if sitl.proc.poll() is not None:
            raise RuntimeError(f"SITL ended before listening on {sitl.gcs_port}; see "
                               f"{sitl.output}")
        gcs = GcsRecorder(f"tcp:127.0.0.1:{sitl.gcs_port}")  # first: SERIAL1 opens after it
        if not gcs.autopilot_heard.wait(60.0):
            raise RuntimeError(f"no heartbeat from SITL; see {work / 'sitl.out'}")
        gcs.conn.mav.command_long_send(*ap.AUTOPILOT, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                       0, mavutil.mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                                       20_000, 0, 0, 0, 0, 0)  # for the rig's vehicle attitude
        ap.wait_companion_port(sitl)
        g = gcs
        with EmulatedRig(app_config(True), frame_hook=frames.append,
                         autopilot_url=f"tcp:127.0.0.1:{sitl.companion_port}",
                         attitude=lambda: g.q_ned_body) as rig:
            result = measure(rig, gcs, str(work / "logs"), frames, duration_s)
    finally:
        if gcs is not None:
            gcs.close()
        sitl.stop()
    shutil.rmtree(work, ignore_errors=True)  # kept only after a failure (sitl.out, logs)
    result["sitl_instance"] = sitl.instance
    return finish(result, frames, gcs, True)


def measure(rig: EmulatedRig, gcs: GcsRecorder, log_dir: str, frames: list[float],
            duration_s: float) -> dict[str, Any]:
    """Run the app against ``rig``, record ``duration_s`` after it is ready, stop it."""
    config_path = rig.write_app_config(log_dir)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    launched = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "payload_app", "run", "--config", str(config_path),
         "--log-level", "INFO"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        text=True, env=env, cwd=REPO)
    try:
        try:
            ready = wait_until(lambda: gcs.text_time("Arm ready"), 30.0, "the app's Arm ready",
                               poll_s=0.05)
        except AssertionError:
            proc.kill()
            err = proc.communicate()[1][-2000:]
            raise RuntimeError(f"the app never became ready: {err}") from None
        time.sleep(SETTLE_S)
        gcs.recording = True
        cpu0, wall0 = process_cpu_s(proc.pid), time.monotonic()
        threads0 = threads_cpu_s(proc.pid)
        time.sleep(duration_s)
        cpu1, wall1 = process_cpu_s(proc.pid), time.monotonic()
        threads1 = threads_cpu_s(proc.pid)
        gcs.recording = False
        rss = peak_rss_mb(proc.pid)
    finally:
        stopped = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        try:
            _out, err = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            _out, err = proc.communicate()
        gcs.close()
    summary = next((json.loads(line.split("run summary: ", 1)[1])
                    for line in err.splitlines() if "run summary: " in line), None)
    wall = wall1 - wall0
    assert ready is not None
    hb = gcs.first_app_heartbeat
    after_ready = [x for t, x in zip(gcs.text_times, gcs.texts, strict=True) if t >= ready]
    return {
        "duration_s": round(wall, 2),
        "app_exit_code": proc.returncode,
        "cpu_percent_of_one_core": round(100.0 * (cpu1 - cpu0) / wall, 2),
        "cpu_percent_by_thread": dict(sorted(
            ((name, round(100.0 * (t1 - threads0.get(name, 0.0)) / wall, 2))
             for name, t1 in threads1.items()), key=lambda kv: -kv[1])),
        "peak_rss_mb": round(rss, 1),
        "launch_to_first_heartbeat_s": None if hb is None else round(hb - launched, 3),
        "launch_to_arm_ready_s": round(ready - launched, 3),
        "failsafes_after_ready": [m.group(1) for m in map(FAILSAFE_RAISED.match, after_ready)
                                  if m],
        "deadline_miss_percent_since_ready": miss_percent(summary, rig.cfg, stopped - ready),
        "realtime_warnings": [line.split("WARNING payload_app: ", 1)[1]
                              for line in err.splitlines()
                              if "WARNING payload_app: realtime." in line],
        "frames_written": len(frames),
        "app_run_summary": summary,
    }


def miss_percent(summary: dict[str, Any] | None, cfg: Any, since_ready_s: float
                 ) -> dict[str, float]:
    """Each loop's deadline misses since "Arm ready" in % of its periods in that time."""
    rates = {"controller": cfg.servos.control_rate_hz, "supervisor": cfg.servos.control_rate_hz,
             "imu": cfg.imu.rate_hz}
    loops = (summary or {}).get("loops", {})
    return {name: round(100.0 * loop["deadline_misses_since_ready"]
                        / max(1.0, rates[name] * since_ready_s), 2)
            for name, loop in loops.items()
            if name in rates and "deadline_misses_since_ready" in loop}


def finish(result: dict[str, Any], frames: list[float], gcs: GcsRecorder,
           telemetry_at_imu_rate: bool) -> dict[str, Any]:
    if telemetry_at_imu_rate:
        result["latency_ms"] = latency(frames, gcs.forces)
    else:
        result["arm_force_received"] = len(gcs.forces)
    return result


def frame_of(frames: list[float], t_sample: float, t_recv: float) -> int:
    """Index of the frame (write times, ascending) written nearest the sample's time
    ``t_sample`` and before its DEBUG_VECT arrived at ``t_recv``; -1 if none."""
    last = bisect.bisect_right(frames, t_recv) - 1  # frames written before the receipt
    k = min(bisect.bisect_right(frames, t_sample), last)
    if k < 0:
        return -1
    if k > 0 and abs(frames[k - 1] - t_sample) <= abs(frames[k] - t_sample):
        return k - 1
    return k


def latency(frames: list[float], forces: list[tuple[float, float]]) -> dict[str, Any]:
    """Frame write → DEBUG_VECT receipt (see the module docstring), with the two stages."""
    total, read, send = [], [], []
    for t_recv, t_sample in forces:
        k = frame_of(frames, t_sample, t_recv)
        if k < 0:
            continue
        total.append(t_recv - frames[k])
        read.append(t_sample - frames[k])
        send.append(t_recv - t_sample)
    if not total:
        return {"matched": 0}

    def pct(values: list[float]) -> dict[str, float]:
        a = np.array(values) * 1e3
        return {"p50": round(float(np.percentile(a, 50)), 3),
                "p99": round(float(np.percentile(a, 99)), 3), "max": round(float(a.max()), 3)}

    return {"matched": len(total), **pct(total), "target_p99": TARGETS["latency_p99_ms"],
            "frame_to_sample": pct(read), "sample_to_gcs": pct(send)}


def stat(values: list[float]) -> dict[str, float] | None:
    """Median and range (None without values: the scenario did not run)."""
    if not values:
        return None
    return {"median": round(float(np.median(values)), 3), "min": round(min(values), 3),
            "max": round(max(values), 3)}


def summary(latency_runs: list[dict[str, Any]], nominal_runs: list[dict[str, Any]]
            ) -> dict[str, Any]:
    """Median and range over the runs of the figures the targets are about."""
    def misses(r: dict[str, Any]) -> dict[str, Any]:
        loops = (r.get("app_run_summary") or {}).get("loops", {})
        return {k: v.get("deadline_misses_since_ready") for k, v in loops.items()}

    all_runs = latency_runs + nominal_runs
    return {
        "targets": targets(all_runs, latency_runs, nominal_runs),
        "runs": max(len(latency_runs), len(nominal_runs)),
        "latency_p50_ms": stat([r["latency_ms"]["p50"] for r in latency_runs]),
        "latency_p99_ms": stat([r["latency_ms"]["p99"] for r in latency_runs]),
        "latency_target_p99_ms": TARGETS["latency_p99_ms"],
        # the app's own part (its run summary): the RVC frame's bytes read -> ARM_FORCE sent
        "app_read_to_sent_p50_ms": stat([p50 for r in latency_runs
                                         if (p50 := _app_latency(r, "p50")) is not None]),
        "app_read_to_sent_p99_ms": stat([p99 for r in latency_runs
                                         if (p99 := _app_latency(r, "p99")) is not None]),
        "cpu_percent_nominal": stat([r["cpu_percent_of_one_core"] for r in nominal_runs]),
        "cpu_percent_by_thread_nominal": {  # medians over the runs: where the CPU goes
            name: round(float(np.median([r.get("cpu_percent_by_thread", {}).get(name, 0.0)
                                         for r in nominal_runs])), 2)
            for name in dict.fromkeys(n for r in nominal_runs
                                      for n in r.get("cpu_percent_by_thread", {}))},
        "cpu_percent_telemetry_at_imu_rate": stat(
            [r["cpu_percent_of_one_core"] for r in latency_runs]),
        "cpu_target_percent": TARGETS["cpu_percent_nominal"],
        "deadline_misses_since_ready_nominal": [misses(r) for r in nominal_runs],
    }


def _app_latency(run: dict[str, Any], which: str) -> float | None:
    """The app's own ``imu_read_to_published_ms`` figure ``which`` of a run, if it said."""
    figures = (run.get("app_run_summary") or {}).get("imu_read_to_published_ms") or {}
    value = figures.get(which)
    return None if value is None or not figures.get("n") else float(value)


def target(value: dict[str, float] | None, limit: float) -> dict[str, Any]:
    """A figure's median and range next to its target (an upper bound)."""
    return {"measured": value, "target_max": limit,
            "met": None if value is None else value["median"] <= limit}


def targets(all_runs: list[dict[str, Any]], latency_runs: list[dict[str, Any]],
            nominal_runs: list[dict[str, Any]]) -> dict[str, Any]:
    hb = [r["launch_to_first_heartbeat_s"] for r in all_runs
          if r.get("launch_to_first_heartbeat_s") is not None]
    return {
        "peak_rss_mb": target(stat([r["peak_rss_mb"] for r in all_runs]),
                              TARGETS["peak_rss_mb"]),
        "launch_to_first_heartbeat_s": target(stat(hb), TARGETS["launch_to_first_heartbeat_s"]),
        "launch_to_arm_ready_s": target(stat([r["launch_to_arm_ready_s"] for r in all_runs]),
                                        TARGETS["launch_to_arm_ready_s"]),
        "cpu_percent_nominal": target(stat([r["cpu_percent_of_one_core"] for r in nominal_runs]),
                                      TARGETS["cpu_percent_nominal"]),
        "latency_p99_ms": target(stat([r["latency_ms"]["p99"] for r in latency_runs
                                       if r["latency_ms"].get("matched")]),
                                 TARGETS["latency_p99_ms"]),
    }


def run_contention(duration_s: float) -> dict[str, Any]:
    """``nominal`` with a busy loop per core, without and with real-time scheduling."""
    busy = os.cpu_count() or 1
    rig_rt = True
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(RIG_RT_PRIORITY))
    except PermissionError:
        rig_rt = False
    out: dict[str, Any] = {"busy_loops": busy, "rig_sched_fifo": rig_rt}
    try:
        # "other" resets what the app would inherit from a real-time rig
        for name, settings in (("without_realtime", {"sched_policy": "other"}),
                               ("with_realtime", RT_SETTINGS)):
            try:
                r = run(duration_s, telemetry_at_imu_rate=False, realtime=settings,
                        busy_loops=busy)
            except RuntimeError as exc:  # e.g. never ready on the busy computer
                out[name] = {"realtime": settings, "error": str(exc)[-1500:]}
                continue
            misses = r["deadline_miss_percent_since_ready"]
            worst = max((misses.get(k, 0.0) for k in ("controller", "imu")), default=None)
            out[name] = {
                "realtime": settings,
                "deadline_miss_percent_since_ready": misses,
                "failsafes_after_ready": r["failsafes_after_ready"],
                "targets": {
                    "control_and_imu_deadline_miss_percent": {
                        "measured": worst,
                        "target_max": TARGETS["contention_deadline_miss_percent"],
                        "met": None if worst is None
                        else worst <= TARGETS["contention_deadline_miss_percent"]},
                    "failsafes": {"measured": len(r["failsafes_after_ready"]),
                                  "target_max": TARGETS["contention_failsafes"],
                                  "met": not r["failsafes_after_ready"]},
                },
                "run": r,
            }
    finally:
        if rig_rt:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return out


def routing_summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The latency through ArduPilot: median and range of p50/p99 and of their stages."""
    done = [r for r in runs if "latency_ms" in r and r["latency_ms"].get("matched")]
    lat = [r["latency_ms"] for r in done]
    return {
        "runs": len(done),
        "skipped_runs": [r["skipped"] for r in runs if "skipped" in r],
        "latency_p50_ms": stat([x["p50"] for x in lat]),
        "latency_p99_ms": stat([x["p99"] for x in lat]),
        "sample_to_gcs_p99_ms": stat([x["sample_to_gcs"]["p99"] for x in lat]),
        "frame_to_sample_p99_ms": stat([x["frame_to_sample"]["p99"] for x in lat]),
        "cpu_percent_telemetry_at_imu_rate": stat(
            [r["cpu_percent_of_one_core"] for r in done]),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=15.0, help="seconds per scenario run")
    parser.add_argument("--repeat", type=int, default=3, help="runs of each scenario")
    parser.add_argument("--only", choices=SCENARIOS, action="append",
                        help="run only this scenario (repeatable); default all but "
                        "contention")
    parser.add_argument("--estimator", choices=("paper", "directional", "observer"),
                        help="the app's estimator.kind (default: the demo config's, "
                        f"{DEMO_CONFIG['estimator']['kind']!r}): what the estimate costs")
    args = parser.parse_args()
    # The rig stands for hardware and an autopilot, which share no interpreter lock with
    # anything: its threads (the IMU writer, the autopilot's routing, the GCS) hand the lock
    # over as often as the app's do ([realtime] switch_interval_ms), not every 5 ms.
    sys.setswitchinterval(0.001)
    global ESTIMATOR_KIND
    ESTIMATOR_KIND = args.estimator
    chosen = set(args.only or DEFAULT_SCENARIOS)
    binary = os.environ.get("ARDUPILOT_SITL_BIN", "")
    skip_sitl = ("ARDUPILOT_SITL_BIN is not set: no ArduCopter SITL to route through" if not
                 binary else f"ARDUPILOT_SITL_BIN={binary!r} is not an executable file"
                 if not (Path(binary).is_file() and os.access(binary, os.X_OK)) else "")
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name in SCENARIOS}
    for _ in range(max(1, args.repeat)):  # interleaved: slow spells of the host hit all
        if "latency" in chosen:
            runs["latency"].append(run(args.duration, telemetry_at_imu_rate=True))
        if "nominal" in chosen:
            runs["nominal"].append(run(args.duration, telemetry_at_imu_rate=False))
        if "ardupilot_routing" in chosen and not skip_sitl:
            runs["ardupilot_routing"].append(
                run_ardupilot(args.duration, str(Path(binary).resolve())))
    out: dict[str, Any] = {
        "benchmark": "pipeline",
        "estimator_kind": ESTIMATOR_KIND or DEMO_CONFIG["estimator"]["kind"],
        "summary": summary(runs["latency"], runs["nominal"]),
        "latency": runs["latency"],
        "nominal": runs["nominal"],
        "ardupilot_routing": ({"skipped": skip_sitl} if skip_sitl else
                              {"summary": routing_summary(runs["ardupilot_routing"]),
                               "runs": runs["ardupilot_routing"]}),
        "contention": (run_contention(args.duration) if "contention" in chosen
                       else {"skipped": "run with --only contention"}),
        "cpu_count": os.cpu_count(),
        "load_average": os.getloadavg(),
    }
    json.dump(out, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
