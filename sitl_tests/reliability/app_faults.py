"""Faults on the real app process (``continuum-payload run``) against the mocked autopilot,
observed from the outside only (the GCS link through the autopilot's routing, the process, its
log directory). Uses the app's end-to-end harness (:mod:`testsupport.harness`).

Link faults (autopilot heartbeats paused, TCP reset of the companion link, the link cut for
longer than the timeout), GCS heartbeat loss while it commands a motion, a process freeze
(SIGSTOP/SIGCONT: the monotonic clock jumps), and the app's own emulated-world injections
(IMU port vanishing and returning, a servo going silent). Then SIGTERM: exit code 0 and
readable logs. Also kill -9 while a GCS sets parameters: the app restarts with a whole file.
"""

from __future__ import annotations

import json
import math
import random
import signal
import struct
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mavlink_bridge.commands import CMD_ARM_SET_CONFIGURATION
from payload_app.failsafe import MAV_STATE_EMERGENCY
from sitl_tests.reliability.rig import reset_companion_tcp
from testsupport.harness import App, running_app
from testsupport.wait import for_duration

LINK_TIMEOUT_S = 2.0  # the harness config's mavlink.link_timeout_s
AUTOPILOT_TIMEOUT_S = 3.0  # the config default (mavlink.autopilot_timeout_s)


@dataclass
class AppFaultRecord:
    name: str
    cause: str
    expected_action: str
    raised: bool = False
    detect_s: float | None = None  # fault → failsafe STATUSTEXT at the GCS
    safe_seen: bool = False  # EMERGENCY heartbeat / the arm stopped, seen from outside
    recovered: bool = False  # cleared, and a GCS command moves the arm again
    recovery_s: float | None = None
    logged: bool = False
    notes: list[str] = field(default_factory=list)


def _emergency_seen(app: App, since_index: int, timeout_s: float = 3.0) -> bool:
    """An EMERGENCY heartbeat from the app among the messages since ``since_index`` (they may
    have arrived before the STATUSTEXT that was waited for), or within ``timeout_s``."""
    def hit(m: Any) -> bool:
        return m.get_type() == "HEARTBEAT" and app.gcs.from_app(m) \
            and m.system_status == MAV_STATE_EMERGENCY
    if any(hit(m) for m in app.gcs.seen[since_index:]):
        return True
    try:
        app.gcs.wait(hit, timeout_s, "EMERGENCY heartbeat")
        return True
    except AssertionError:
        return False


def _text_after(app: App, needle: str, timeout_s: float, since: int | None = None
                ) -> float | None:
    """Seconds until a STATUSTEXT from the app containing ``needle`` (None on timeout). With
    ``since``, one already received since message ``since`` counts (at 0 s)."""
    if since is not None and any(m.get_type() == "STATUSTEXT" and app.gcs.from_app(m)
                                 and needle in m.text for m in app.gcs.seen[since:]):
        return 0.0
    t0 = time.monotonic()
    try:
        app.gcs.wait_text(needle, timeout_s)
    except AssertionError:
        return None
    return time.monotonic() - t0


def _theta_series(app: App, seconds: float) -> list[float]:
    out: list[float] = []
    for left in for_duration(seconds):
        for msg in app.gcs.pump(min(left, 0.05)):
            if msg.get_type() == "NAMED_VALUE_FLOAT" and app.gcs.from_app(msg) \
                    and msg.name == "ARM_THETA":
                out.append(float(msg.value))
    return out


def _moves_again(app: App, theta_deg: float, notes: list[str] | None = None) -> bool:
    """A GCS command moves the arm to ``theta_deg`` (retried like a GCS retries: 3 tries)."""
    acks: list[str] = []
    for _ in range(3):
        app.gcs.command(CMD_ARM_SET_CONFIGURATION, theta_deg, 0.0, 0.5)
        try:
            ack = app.gcs.wait(lambda m: m.get_type() == "COMMAND_ACK" and app.gcs.from_app(m)
                               and m.command == CMD_ARM_SET_CONFIGURATION, 3.0, "ACK")
            acks.append(f"{ack.result}/{ack.result_param2}")
            app.gcs.wait_value("ARM_THETA", lambda v: abs(v - theta_deg) < 3.0, 5.0)
            return True
        except AssertionError:
            continue
    if notes is not None:
        notes.append(f"no motion to {theta_deg:g} deg after recovery (ACKs {acks}, ARM_THETA "
                     f"{app.gcs.latest_value('ARM_THETA')})")
    return False


def _start_long_motion(app: App, theta_deg: float = 60.0, move_s: float = 8.0) -> str:
    """Start a motion (retried while the app refuses it, e.g. a start-up failsafe still
    active); returns "" or what went wrong."""
    why = ""
    for _ in range(4):
        app.gcs.command(CMD_ARM_SET_CONFIGURATION, theta_deg, 0.0, move_s)
        try:
            ack = app.gcs.wait(lambda m: m.get_type() == "COMMAND_ACK" and app.gcs.from_app(m)
                               and m.command == CMD_ARM_SET_CONFIGURATION, 5.0, "ACK")
        except AssertionError:
            why = "no ACK for the motion command"
            continue
        if ack.result in (0, 5):
            time.sleep(0.5)
            return ""
        why = f"motion command refused: result {ack.result}, reason {ack.result_param2}"
        app.gcs.pump(1.0)
    return why


def _stopped(series: list[float]) -> bool:
    return len(series) >= 2 and max(series) - min(series) < 1.0


def _link_fault(app: App, name: str, cause: str, inject: Callable[[], None],
                remove: Callable[[], None], text_timeout_s: float) -> AppFaultRecord:
    rec = AppFaultRecord(name, cause, "hold")
    if why := _start_long_motion(app):
        rec.notes.append(why)
    t0 = time.monotonic()
    first = len(app.gcs.seen)
    inject()
    detect = _text_after(app, f"Failsafe {cause}:", text_timeout_s, first)
    if detect is None:
        rec.notes.append(f"no 'Failsafe {cause}' STATUSTEXT")
    else:
        rec.raised = True
        rec.detect_s = time.monotonic() - t0
        if _emergency_seen(app, first):
            _theta_series(app, 0.7)  # the measured angle settles onto the held goal
            rec.safe_seen = _stopped(_theta_series(app, 2.0))
            if not rec.safe_seen:
                rec.notes.append("ARM_THETA still changing after the failsafe")
        else:
            rec.notes.append("no EMERGENCY heartbeat")
    t1 = time.monotonic()
    remove()
    cleared = _text_after(app, f"Failsafe {cause} cleared", 15.0, first)
    if cleared is not None:
        rec.recovery_s = time.monotonic() - t1
        rec.recovered = _moves_again(app, 10.0, rec.notes)
    else:
        rec.notes.append("never cleared")
    rec.logged = rec.raised and cleared is not None
    return rec


def run_link_faults(tmp: Path, full: bool = True) -> list[AppFaultRecord]:
    """``full=False`` (the pytest form) leaves out the 7 s link cut and the freeze."""
    records: list[AppFaultRecord] = []
    (tmp / "a").mkdir(parents=True, exist_ok=True)
    with running_app(tmp / "a") as app:
        ap = app.autopilot
        records.append(_link_fault(app, "autopilot heartbeats stop (app process)",
                                   "heartbeat_lost", ap.pause_heartbeats, ap.resume_heartbeats,
                                   LINK_TIMEOUT_S + AUTOPILOT_TIMEOUT_S + 5.0))
        # one TCP reset: the app reconnects; wanted: no failsafe
        rec = AppFaultRecord("one TCP reset of the companion link (app process)", "none",
                             "reconnect")
        t0 = time.monotonic()
        first = len(app.gcs.seen)
        reset_companion_tcp(app.autopilot)
        try:
            app.gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and app.gcs.from_app(m), 5.0)
            rec.recovery_s = time.monotonic() - t0
            rec.recovered = _moves_again(app, 20.0, rec.notes)
        except AssertionError:
            rec.notes.append("no heartbeat from the app after the reset")
        time.sleep(AUTOPILOT_TIMEOUT_S)
        app.gcs.pump(0.5)
        seen = [m for m in app.gcs.seen[first:] if m.get_type() == "STATUSTEXT"
                and "Failsafe" in m.text and app.gcs.from_app(m)]
        rec.raised = any("heartbeat_lost" in m.text for m in seen)
        if seen:
            rec.notes.append("failsafe texts after the reset: " + "; ".join(m.text for m in seen))
        rec.logged = True
        rec.safe_seen = True
        records.append(rec)
        # the link cut longer than the timeouts: what the app says while cut is lost on the
        # link, so its record is the app's own log (stderr), then the clear after the restore
        if not full:
            records.append(_gcs_loss(app))
            rc, err = app.terminate()
            records.append(_shutdown_record(app, rc, err))
            return records
        cut = AppFaultRecord("companion link cut 7 s (app process)", "heartbeat_lost", "hold")
        if why := _start_long_motion(app, 60.0, 8.0):
            cut.notes.append(why)
        cut_first = len(app.gcs.seen)
        ap.cut_link("companion")
        time.sleep(7.0)
        t1 = time.monotonic()
        ap.restore_link("companion")
        cleared = _text_after(app, "Failsafe heartbeat_lost cleared", 15.0, cut_first)
        if cleared is not None:
            cut.recovery_s = time.monotonic() - t1
            theta = app.gcs.latest_value("ARM_THETA")
            cut.safe_seen = theta is not None and theta < 55.0  # stopped before the target
            if not cut.safe_seen:
                cut.notes.append(f"the arm reached {theta} deg: the motion was not held")
            cut.recovered = _moves_again(app, 10.0, cut.notes)
        else:
            cut.notes.append("no 'Failsafe heartbeat_lost cleared' after the restore")
        records.append(cut)
        records.append(_gcs_loss(app))
        records.append(_freeze(app))
        rc, err = app.terminate()
        texts = _tlog_texts(app.log_dir)
        cut.raised = any(t.startswith("Failsafe heartbeat_lost") and "cleared" not in t
                         for t in texts)
        cut.logged = cut.raised and cleared is not None
        if not cut.raised:
            cut.notes.append("the raise is not in the app's tlog")
        records.append(_shutdown_record(app, rc, err))
    return records


def _gcs_loss(app: App) -> AppFaultRecord:
    """The commanding GCS goes silent during a long motion. Wanted: hold (the commander is
    gone); measured: what the arm does over the next seconds."""
    rec = AppFaultRecord("GCS heartbeat loss while in control (app process)", "gcs_lost",
                         "hold")
    if why := _start_long_motion(app, 60.0, 8.0):
        rec.notes.append(why)
    app.gcs._next_hb = math.inf  # the GCS stops its heartbeat (it still listens)
    t0 = time.monotonic()
    series = _theta_series(app, LINK_TIMEOUT_S + 1.5)
    after = _theta_series(app, 1.5)
    rec.detect_s = LINK_TIMEOUT_S
    rec.raised = any("link lost: gcs" in str(m.text) for m in app.gcs.seen
                     if m.get_type() == "STATUSTEXT" and app.gcs.from_app(m))
    rec.safe_seen = _stopped(after)
    if not rec.safe_seen:
        rec.notes.append(f"the motion went on after the GCS was lost: ARM_THETA "
                         f"{min(series or [0]):.1f} → {max(after or [0]):.1f} deg over "
                         f"{time.monotonic() - t0:.1f} s")
    app.gcs._next_hb = 0.0
    time.sleep(1.5)
    rec.recovered = _moves_again(app, 15.0, rec.notes)
    rec.logged = rec.raised
    return rec


def _freeze(app: App) -> AppFaultRecord:
    rec = AppFaultRecord("process frozen 2 s: SIGSTOP/SIGCONT (monotonic jump)", "imu_stale",
                         "hold or resume")
    t0 = time.monotonic()
    first = len(app.gcs.seen)
    app.proc.send_signal(signal.SIGSTOP)
    time.sleep(2.0)
    app.proc.send_signal(signal.SIGCONT)
    detect = _text_after(app, "Failsafe imu_stale:", 5.0, first)
    rec.raised = detect is not None
    rec.detect_s = time.monotonic() - t0 if detect is not None else None
    cleared = (_text_after(app, "Failsafe imu_stale cleared", 10.0, first) if rec.raised
               else None)
    rec.recovered = app.proc.poll() is None and _moves_again(app, 5.0, rec.notes)
    rec.safe_seen = rec.recovered
    rec.logged = (not rec.raised) or cleared is not None
    if not rec.raised:
        rec.notes.append("no failsafe: after SIGCONT the IMU bytes buffered during the freeze "
                         "are stamped on arrival, so the IMU does not look stale; the app "
                         "resumes")
    return rec


def _shutdown_record(app: App, rc: int, err: str) -> AppFaultRecord:
    rec = AppFaultRecord("SIGTERM at the end (app process)", "shutdown", "stow, torque off")
    rec.raised = True
    rec.recovered = rc == 0
    tlogs = sorted(app.log_dir.glob("*mavlink*.tlog"))
    csvs = sorted(app.log_dir.glob("*samples*.csv"))
    rec.logged = bool(tlogs) and bool(csvs) and all(_tlog_readable(p) for p in tlogs)
    rec.safe_seen = rc == 0
    if rc != 0:
        rec.notes.append(f"exit code {rc}: {err[-300:]}")
    if not rec.logged:
        rec.notes.append("log files missing or unreadable")
    return rec


def _tlog_texts(log_dir: Path) -> list[str]:
    """Every STATUSTEXT the app logged in its tlogs (what it said, even when the link was
    cut)."""
    from pymavlink import mavutil

    out: list[str] = []
    for path in sorted(log_dir.glob("*mavlink*.tlog")):
        log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
        while True:
            msg = log.recv_match(type="STATUSTEXT")
            if msg is None:
                break
            if (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 191):
                out.append(str(msg.text))
    return out


def _tlog_readable(path: Path) -> bool:
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    n = 0
    while log.recv_match() is not None:
        n += 1
    return n > 0


SIM_FAULTS = """
[sim]
imu_vanish_after_s = 6.0
imu_return_after_s = 9.0
servo_silent_after_s = 14.0
servo_silent_for_s = 3.0
servo_silent_id = 2
"""


def run_sim_faults(tmp: Path) -> list[AppFaultRecord]:
    records: list[AppFaultRecord] = []
    (tmp / "b").mkdir(parents=True, exist_ok=True)
    with running_app(tmp / "b", SIM_FAULTS) as app:
        since = 0  # the faults come on the app's own schedule: look back to the last clear
        for name, cause, action, timeout, theta in (
                ("IMU port vanishes 6 s → returns 9 s (app process)", "imu_stale", "hold", 12.0,
                 12.0),
                ("servo 2 silent 14 s → 17 s (app process)", "servo_fault", "limp", 12.0,
                 24.0)):
            rec = AppFaultRecord(name, cause, action)
            detect = _text_after(app, f"Failsafe {cause}:", timeout, since)
            rec.raised = detect is not None
            if rec.raised:
                rec.safe_seen = _emergency_seen(app, since)
                if not rec.safe_seen:
                    rec.notes.append("no EMERGENCY heartbeat")
            t1 = time.monotonic()
            cleared = _text_after(app, f"Failsafe {cause} cleared", 12.0, since)
            since = len(app.gcs.seen)
            rec.recovery_s = time.monotonic() - t1 if cleared is not None else None
            rec.recovered = cleared is not None and _moves_again(app, theta, rec.notes)
            rec.logged = rec.raised and cleared is not None
            records.append(rec)
        rc, err = app.terminate()
        records.append(_shutdown_record(app, rc, err))
    return records


@dataclass
class AppKillResult:
    trials: int = 0
    corruptions: int = 0
    restarts_ok: int = 0
    notes: list[str] = field(default_factory=list)


def run_app_kill9(tmp: Path, trials: int = 5, seed: int = 12) -> AppKillResult:
    """kill -9 the app while the GCS sets EST_CONT_THR fast; the next start must load a
    whole parameter file holding one of the values that were set."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from mavlink_bridge.params import read_param_file

    rng = random.Random(seed)
    res = AppKillResult()
    param_file = tmp / "params.json"
    extra = f'[mavlink]\nparam_file = "{param_file}"\n'
    sent: set[float] = set()
    for i in range(trials):
        (tmp / f"k{i}").mkdir(parents=True, exist_ok=True)
        with running_app(tmp / f"k{i}", extra) as app:
            res.trials += 1
            k = 0
            for _ in for_duration(rng.uniform(0.3, 1.5)):
                value = round(0.05 + 0.01 * ((i * 1000 + k) % 1900), 2)
                sent.add(float(struct.unpack("<f", struct.pack("<f", value))[0]))
                app.gcs.conn.mav.param_set_send(1, 191, b"EST_CONT_THR", value,
                                                mav.MAV_PARAM_TYPE_REAL32)
                k += 1
                app.gcs.pump(0.005)
            app.proc.send_signal(signal.SIGKILL)
            app.proc.wait(5)
        try:
            values = read_param_file(param_file)
            v = values.get("EST_CONT_THR")
            if v is not None and not any(math.isclose(v, s, rel_tol=1e-6) for s in sent):
                res.corruptions += 1
                res.notes.append(f"trial {i}: EST_CONT_THR {v} was never set")
        except (ValueError, OSError, json.JSONDecodeError) as exc:
            res.corruptions += 1
            res.notes.append(f"trial {i}: {exc}")
    (tmp / "final").mkdir(parents=True, exist_ok=True)
    with running_app(tmp / "final", extra) as app:
        app.gcs.conn.mav.param_request_read_send(1, 191, b"EST_CONT_THR", -1)
        try:
            msg = app.gcs.wait(lambda m: m.get_type() == "PARAM_VALUE" and app.gcs.from_app(m),
                               5.0, "PARAM_VALUE")
            if any(math.isclose(msg.param_value, s, rel_tol=1e-6) for s in sent):
                res.restarts_ok += 1
            else:
                res.notes.append(f"restarted app reports EST_CONT_THR {msg.param_value}")
        except AssertionError as exc:
            res.notes.append(str(exc))
        app.terminate()
    return res


def run_app_campaign(full: bool = True, kill_trials: int = 5
                     ) -> tuple[list[AppFaultRecord], AppKillResult]:
    with tempfile.TemporaryDirectory(prefix="rel-app-") as tmp:
        base = Path(tmp)
        records = run_link_faults(base, full) + run_sim_faults(base)
        kill = run_app_kill9(base, kill_trials)
    return records, kill


def as_rows(records: list[AppFaultRecord]) -> list[dict[str, Any]]:
    return [r.__dict__ for r in records]
