"""The flight report: one self-contained HTML page (its figure embedded as a base64 PNG) of a
:class:`~payload_app.flight_log.FlightLog`.

The page: a summary table (contacts, peak force, perch outcome, failsafes, deadline misses,
link statistics), which logs were read and where each stopped, one figure whose panels share
the time axis (a timeline of perch states, mission items, failsafes and STATUSTEXTs; |F| with
the contact threshold and the contact intervals shaded; the force vector with the estimator's
2σ band; θ and δ commanded against measured; the vehicle attitude), and the events table.

The numbers (:func:`summary_rows`, :func:`intervals`, ...) are pure functions of the flight,
and the page is :func:`render_html`; the figure is drawn by
:func:`payload_app.flight_figure.render_figure_png` (matplotlib, the ``[plot]`` extra, imported
only then).
"""

from __future__ import annotations

import base64
import html
import math
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from payload_app.flight_log import MAV_COMP_ID_AUTOPILOT1, MAV_STATE_EMERGENCY, FlightLog, Track
from payload_app.perch import PerchState

# failsafe.py's STATUSTEXTs: "Failsafe <cause>: <action>; <detail>", "Failsafe <cause> cleared"
FAILSAFE_TEXT_RE = re.compile(r"^Failsafe (?P<cause>\w+)(?P<cleared> cleared)?")


@dataclass(frozen=True, slots=True)
class Interval:
    t0_s: float
    t1_s: float
    label: str


def intervals(track: Track | None, value_of: Any = None) -> list[Interval]:
    """Runs of equal values of a track as intervals (each ends where the next starts, the last
    at the track's end); ``value_of(v) -> label or None`` (None: not an interval)."""
    if track is None or not len(track):
        return []
    v = np.asarray(track.v, dtype=float)
    t = track.t_s
    change = np.flatnonzero(np.diff(v) != 0) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(v) - 1]])
    out = []
    for a, b in zip(starts, ends, strict=True):
        label = value_of(v[a]) if value_of is not None else (None if v[a] == 0 else str(v[a]))
        if label is not None:
            out.append(Interval(float(t[a]), float(t[b]), label))
    return out


def contact_intervals(flight: FlightLog) -> list[Interval]:
    return intervals(flight.contact, lambda v: "contact" if v >= 0.5 else None)


def perch_intervals(flight: FlightLog) -> list[Interval]:
    return intervals(flight.perch_state, _state_name)


def _state_name(v: float) -> str | None:
    try:
        return PerchState(round(v)).name
    except ValueError:
        return f"state {v:g}"


def mission_intervals(flight: FlightLog) -> list[Interval]:
    names = _enum_names("MAV_CMD")

    def label(seq: float) -> str:
        cmd = flight.mission_items.get(int(seq))
        name = names.get(cmd, str(cmd)) if cmd is not None else "?"
        return f"{int(seq)} {name.removeprefix('MAV_CMD_')}"
    return intervals(flight.mission_current, label)


def failsafe_intervals(flight: FlightLog, end_s: float) -> list[Interval]:
    """Failsafes from our STATUSTEXTs (raised → cleared, or the end of the log)."""
    open_: dict[str, float] = {}
    out = []
    for m in flight.texts:
        if flight.component is not None and m.source != flight.component:
            continue
        hit = FAILSAFE_TEXT_RE.match(m.text)
        if hit is None:
            continue
        cause = hit["cause"]
        if hit["cleared"]:
            if cause in open_:
                out.append(Interval(open_.pop(cause), m.t_s, cause))
        else:
            open_.setdefault(cause, m.t_s)
    out += [Interval(t0, end_s, f"{cause} (not cleared)") for cause, t0 in open_.items()]
    return sorted(out, key=lambda i: i.t0_s)


def contact_threshold_n(flight: FlightLog, given: float | None) -> tuple[float | None, str]:
    """The ARM_CONT threshold (estimator.contact_threshold_n = EST_CONT_THR) and its source."""
    from mavlink_bridge.params import PARAM_DEFS

    if given is not None:
        return given, "--contact-threshold-n"
    key = "estimator.contact_threshold_n"
    value = flight.run_value("config", *key.split("."))
    if isinstance(value, (int, float)) and math.isfinite(value):
        return float(value), "the run record's config"
    param = next(d.name for d in PARAM_DEFS if d.config_key == key)
    if param in flight.params:
        return flight.params[param], f"{param} in the tlog"
    return None, ""


# ------------------------------------------------------------------------------------------
# Summary
# ------------------------------------------------------------------------------------------
def _fmt_t(t: float, t0: float) -> str:
    return f"{t - t0:.1f} s"


def summary_rows(flight: FlightLog, threshold: tuple[float | None, str]) -> list[tuple[str, str]]:
    t0, t1 = flight.span_s()
    rows: list[tuple[str, str]] = []
    start = ""
    if flight.unix_minus_mono_s is not None and flight.unix_minus_mono_s > 1e8:
        start = time.strftime("%Y-%m-%d %H:%M:%S UTC",
                              time.gmtime(t0 + flight.unix_minus_mono_s)) + ", "
    rows.append(("Flight", f"{start}{t1 - t0:.1f} s of log"))
    cut = [n for n in flight.files if n.stopped and n.t_end_s is not None]
    if cut:
        rows.append(("Logs cut", "; ".join(f"{n.kind} {n.path.name} ends at "
                                           f"{_fmt_t(n.t_end_s, t0)}"  # type: ignore[arg-type]
                                           for n in cut) + " (what follows it is not known)"))
    contacts = contact_intervals(flight)
    if flight.contact is None:
        rows.append(("Contacts", "not in the logs"))
    elif not contacts:
        rows.append(("Contacts", "none"))
    else:
        longest = max(c.t1_s - c.t0_s for c in contacts)
        rows.append(("Contacts", f"{len(contacts)}: first at {_fmt_t(contacts[0].t0_s, t0)}, "
                                 f"longest {longest:.1f} s"))
    thr, src = threshold
    rows.append(("Contact threshold", f"{thr:.3g} N (from {src})" if thr is not None
                 else "unknown (not in the logs; give --contact-threshold-n)"))
    rows.append(("Peak force", _peak_text(flight, contacts, t0)))
    rows.append(("Perch outcome", perch_outcome(flight)))
    fs = failsafe_intervals(flight, t1)
    tlog_cut = [n for n in cut if n.kind == "tlog"]
    until = (f" (up to {_fmt_t(tlog_cut[-1].t_end_s, t0)}, where the tlog ends)"  # type: ignore[arg-type]
             if tlog_cut else "")
    rows.append(("Failsafes", ("none" + until if flight.sources else "not in the logs (no tlog)")
                 if not fs else "; ".join(
        f"{i.label} at {_fmt_t(i.t0_s, t0)} for {i.t1_s - i.t0_s:.1f} s" for i in fs) + until))
    rows.append(("Deadline misses", deadline_text(flight)))
    rows.extend(link_rows(flight))
    return rows


def _peak_text(flight: FlightLog, contacts: Sequence[Interval], t0: float) -> str:
    if flight.fmag is None or not len(flight.fmag):
        r = flight.replayed
        if r is None:
            return "no force in the logs"
        f = np.linalg.norm(r.force_base_n, axis=1)
        i = int(np.argmax(np.where(np.isfinite(f), f, -np.inf)))
        return f"{f[i]:.2f} N at {_fmt_t(float(r.t_s[i]), t0)} (replayed; no on-line estimate)"
    f = np.where(np.isfinite(flight.fmag.v), flight.fmag.v, -np.inf)
    if not np.isfinite(f).any():
        return "no valid force estimate in the logs"
    i = int(np.argmax(f))
    text = f"{f[i]:.2f} N at {_fmt_t(float(flight.fmag.t_s[i]), t0)}"
    if contacts:
        t = flight.fmag.t_s
        inside = np.zeros(len(t), dtype=bool)
        for c in contacts:
            inside |= (t >= c.t0_s) & (t <= c.t1_s)
        if inside.any():
            text += f"; {float(np.max(f[inside])):.2f} N while in contact"
    return text


def perch_outcome(flight: FlightLog) -> str:
    runs = perch_intervals(flight)
    if flight.perch_state is None:
        return "not in the logs"
    path = [r.label for r in runs]
    if set(path) <= {"IDLE"}:
        return "no perch"
    perched = [r for r in runs if r.label == "PERCHED"]
    parts = []
    if perched:
        held = sum(r.t1_s - r.t0_s for r in perched)
        parts.append(f"perched, held {held:.1f} s")
        if "RELEASE" in path[path.index("PERCHED"):]:
            parts.append("released")
        if "STOW" in path[path.index("PERCHED"):]:
            parts.append("stowed")
    else:
        parts.append("never perched")
    if "ABORT" in path:
        parts.append("aborted")
    parts.append(f"ended in {path[-1]}")
    seq = " → ".join(p for p in path if p != "IDLE") or "IDLE"
    return f"{', '.join(parts)} ({seq})"


def deadline_text(flight: FlightLog) -> str:
    summary = flight.run_value("summary")
    if not isinstance(summary, dict):
        why = ("the run record has no summary: the run did not stop cleanly"
               if flight.run is not None else "no run record given")
        return f"not recorded ({why})"
    loops = flight.run_value("summary", "loops")
    parts = []
    for name, loop in (loops.items() if isinstance(loops, dict) else ()):
        if not isinstance(loop, dict):
            continue
        text = f"{name} {loop.get('deadline_misses', '?')}"
        if "deadline_misses_since_ready" in loop:
            text += f" ({loop['deadline_misses_since_ready']} since ready)"
        parts.append(text)
    return ", ".join(parts) or "none recorded"


def link_rows(flight: FlightLog) -> list[tuple[str, str]]:
    rows = []
    for src, s in sorted(flight.sources.items()):
        dur = s.last_t_s - s.first_t_s
        rate = f", {s.messages / dur:.0f}/s" if dur > 0 else ""
        if src == flight.component:
            who, lost = "payload (sent)", ""
        else:
            who = "autopilot" if src[1] == MAV_COMP_ID_AUTOPILOT1 else "peer"
            lost = f", {s.lost} lost (sequence gaps)"
        hb = (f", longest heartbeat gap {s.max_heartbeat_gap_s:.2f} s" if s.heartbeats > 1
              else "")
        rows.append((f"Link: {who} {src[0]}/{src[1]}",
                     f"{s.messages} message{'s' if s.messages != 1 else ''}{rate}{lost}{hb}"))
    link = flight.run_value("summary", "link")
    if isinstance(link, dict) and link:
        keys = ("messages_in", "messages_out", "bytes_in", "bytes_out", "parse_errors",
                "drops", "reconnects", "rejected_signature", "kernel_drops")
        rows.append(("Link counters (run summary)",
                     ", ".join(f"{k} {link[k]}" for k in keys if k in link)))
    return rows


def _enum_names(enum: str) -> dict[int, str]:
    """Names of a MAVLink enum: ArduPilot's (NAV_SCRIPT_TIME...), then ours and common's."""
    from pymavlink.dialects.v20 import ardupilotmega

    from mavlink_bridge import dialect

    names = {k: v.name for k, v in ardupilotmega.enums.get(enum, {}).items()}
    names.update({k: v.name for k, v in dialect.load().enums.get(enum, {}).items()})
    return names


# ------------------------------------------------------------------------------------------
# Page
# ------------------------------------------------------------------------------------------
_CSS = """body{font-family:sans-serif;margin:20px;max-width:1240px;color:#222}
table{border-collapse:collapse;margin:8px 0 18px}td,th{border:1px solid #ccc;padding:3px 8px;
text-align:left;vertical-align:top;font-size:14px}th{background:#f3f3f3}
.warn{color:#b30000}img{max-width:100%}h1{font-size:22px}h2{font-size:18px;margin-top:24px}"""


def _until_final(results: list[int]) -> list[int]:
    """A command's answers up to its final one (IN_PROGRESS ones come before it)."""
    from mavlink_bridge.api import CommandResult

    out = []
    for r in results:
        out.append(r)
        if r != CommandResult.IN_PROGRESS:
            break
    return out


def render_html(flight: FlightLog, png: bytes, threshold: tuple[float | None, str],
                title: str) -> str:
    e = html.escape
    t0, _t1 = flight.span_s()
    out = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{e(title)}</title>"
           f"<style>{_CSS}</style></head><body>", f"<h1>{e(title)}</h1>"]
    dirs = sorted({str(n.path.parent.resolve()) for n in flight.files})
    out.append(f"<p>Logs in {e(', '.join(dirs))}: " + ", ".join(
        e(n.path.name) for n in flight.files if not n.skipped) + "</p>")
    cut = [n for n in flight.files if n.stopped or n.skipped]
    if cut:
        out.append("<p class='warn'><b>Incomplete logs:</b> " + "; ".join(
            e(f"{n.path.name}: {n.skipped or n.stopped}") for n in cut) + "</p>")
    out.append("<h2>Summary</h2><table>")
    out += [f"<tr><th>{e(k)}</th><td>{e(v)}</td></tr>" for k, v in summary_rows(flight,
                                                                                 threshold)]
    out.append("</table>")
    b64 = base64.b64encode(png).decode("ascii")
    out.append(f"<h2>Flight</h2><img alt='flight figure' src='data:image/png;base64,{b64}'>")
    out.append("<h2>Events</h2><table><tr><th>t (s)</th><th>from</th><th>severity</th>"
               "<th>text</th></tr>")
    sev = _enum_names("MAV_SEVERITY")
    if not flight.texts:
        out.append("<tr><td colspan='4'>" + ("none" if flight.sources else
                                             "not in the logs (no tlog)") + "</td></tr>")
    for m in flight.texts:
        who = "payload" if m.source == flight.component else f"{m.source[0]}/{m.source[1]}"
        cls = " class='warn'" if m.severity <= 4 else ""
        out.append(f"<tr{cls}><td>{m.t_s - t0:.2f}</td><td>{e(who)}</td><td>"
                   f"{e(sev.get(m.severity, str(m.severity)).removeprefix('MAV_SEVERITY_'))}"
                   f"</td><td>{e(m.text)}</td></tr>")
    out.append("</table>")
    if flight.commands:
        from mavlink_bridge.commands import COMMAND_NAMES

        cmd = {**_enum_names("MAV_CMD"), **COMMAND_NAMES}
        res = _enum_names("MAV_RESULT")
        out.append("<h2>Commands to the payload</h2><table><tr><th>t (s)</th><th>from</th>"
                   "<th>command</th><th>params</th><th>answers</th></tr>")
        for c in flight.commands:
            acks = [r for t, k, r in flight.acks if k == c.command and 0 <= t - c.t_s < 120]
            answers = " → ".join(res.get(r, str(r)).removeprefix("MAV_RESULT_")
                                 for r in _until_final(acks))
            out.append(f"<tr><td>{c.t_s - t0:.2f}</td><td>{c.source[0]}/{c.source[1]}</td>"
                       f"<td>{e(cmd.get(c.command, str(c.command)))}</td>"
                       f"<td>{e(', '.join(f'{p:g}' for p in c.params))}</td>"
                       f"<td>{e(answers)}</td></tr>")
        out.append("</table>")
    out.append("<h2>Logs read</h2><table><tr><th>file</th><th>kind</th><th>records</th>"
               "<th>read to</th></tr>")
    for n in flight.files:
        status = (n.skipped and f"skipped: {n.skipped}") or n.stopped or "the end"
        out.append(f"<tr><td>{e(str(n.path))}</td><td>{e(n.kind)}</td><td>{n.records}</td>"
                   f"<td>{e(status)}</td></tr>")
    out.append("</table>")
    if flight.clock_note:
        out.append(f"<p>Note: {e(flight.clock_note)}.</p>")
    health = flight.health
    if health is not None and (np.asarray(health.v) == MAV_STATE_EMERGENCY).any():
        out.append("<p class='warn'>The payload reported EMERGENCY (failsafe) in its "
                   "heartbeat.</p>")
    out.append("</body></html>\n")
    return "\n".join(out)
