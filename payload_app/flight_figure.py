"""The flight report's figure (:func:`render_figure_png`): panels that share the time axis — a
timeline of perch states, mission items, failsafes and STATUSTEXTs; |F| with the contact
threshold and the contact intervals shaded; the force vector with the estimator's 2σ band; θ
and δ commanded against measured; the vehicle attitude. matplotlib (the ``[plot]`` extra) is
imported only when a figure is drawn.

Change a panel here; the numbers and the page in :mod:`payload_app.flight_report`.
"""

from __future__ import annotations

import io
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from payload_app.flight_log import FlightLog, Track
from payload_app.flight_report import (
    FAILSAFE_TEXT_RE,
    Interval,
    contact_intervals,
    failsafe_intervals,
    mission_intervals,
    perch_intervals,
)
from payload_app.perch import PerchState

_MAX_PLOT_POINTS = 4000
_DELTA_MIN_THETA_DEG = 2.0  # below it δ is undefined (a straight arm has no bending plane)
_STATE_COLOURS = {
    PerchState.IDLE: "#eeeeee", PerchState.DEPLOY: "#9ecae1", PerchState.APPROACH: "#6baed6",
    PerchState.CONTACT: "#fd8d3c", PerchState.PERCHED: "#31a354", PerchState.RELEASE: "#bcbddc",
    PerchState.STOW: "#969696", PerchState.ABORT: "#de2d26"}


def decimate(t: NDArray[np.float64], y: NDArray[np.float64],
             n_max: int = _MAX_PLOT_POINTS) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """At most about ``n_max`` points of a (N,) or (N, k) series, keeping each bucket's minimum
    and maximum (peaks survive)."""
    n = len(t)
    if n <= n_max:
        return t, y
    size = math.ceil(2 * n / n_max)
    m = n // size
    idx = np.arange(m * size).reshape(m, size)
    yy = y if y.ndim == 2 else y[:, None]
    keep = set()
    for k in range(yy.shape[1]):
        block = np.where(np.isfinite(yy[:, k]), yy[:, k], 0.0)[idx]
        keep.update((idx[np.arange(m), np.argmin(block, axis=1)]).tolist())
        keep.update((idx[np.arange(m), np.argmax(block, axis=1)]).tolist())
    keep.update(range(m * size, n))
    sel = np.array(sorted(keep))
    return t[sel], y[sel]


def render_figure_png(flight: FlightLog, threshold_n: float | None) -> bytes:
    """The figure as PNG bytes (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0, t1 = flight.span_s()
    fig, axes = plt.subplots(
        6, 1, figsize=(12, 15), sharex=True,
        gridspec_kw={"height_ratios": [1.5, 2.2, 2.2, 1.4, 1.4, 1.6]})
    try:
        _timeline(axes[0], flight, t0, t1)
        _force_magnitude(axes[1], flight, t0, threshold_n)
        _force_vector(axes[2], flight, t0)
        theta, delta = flight.theta_deg, flight.delta_deg
        if theta is None and flight.replayed is not None:  # the replay's measured ones
            theta = Track(flight.replayed.t_s, flight.replayed.theta_deg)
            delta = Track(flight.replayed.t_s, flight.replayed.delta_deg)
        _angle(axes[3], flight.theta_ref_deg, theta, t0, "θ (deg)", None)
        _angle(axes[4], flight.delta_ref_deg, delta, t0, "δ (deg)",
               (flight.theta_ref_deg, theta))
        _attitude(axes[5], flight, t0)
        for c in contact_intervals(flight):
            for ax in axes[1:3]:
                ax.axvspan(c.t0_s - t0, c.t1_s - t0, color="#fdae6b", alpha=0.3, lw=0)
        axes[-1].set_xlabel("time since the log starts (s)")
        axes[-1].set_xlim(0.0, max(t1 - t0, 1e-3))
        for ax in axes:
            ax.grid(True, alpha=0.3)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100)
        return buf.getvalue()
    finally:
        plt.close(fig)


def _no_data(ax: Any, what: str) -> None:
    ax.text(0.5, 0.5, f"{what}: not in the logs", transform=ax.transAxes, ha="center",
            va="center", color="#777777")


def _timeline(ax: Any, flight: FlightLog, t0: float, t1: float) -> None:
    rows = [("perch", perch_intervals(flight), None), ("mission", mission_intervals(flight), None),
            ("failsafe", failsafe_intervals(flight, t1), "#de2d26")]
    tlog = bool(flight.sources)
    for y, (name, ivs, colour) in enumerate(reversed(rows), start=1):
        if not ivs:
            known = flight.perch_state is not None if name == "perch" else tlog
            _empty_row(ax, y, "none" if known else "not in the logs")
        for iv in ivs:
            c = colour or _STATE_COLOURS.get(_state_enum(iv.label), "#c6dbef")
            ax.broken_barh([(iv.t0_s - t0, max(iv.t1_s - iv.t0_s, 1e-3))], (y - 0.4, 0.8),
                           facecolors=c, edgecolors="white", linewidth=0.5)
            label = _fitting_label(iv, t1 - t0)
            if label and iv.label != "IDLE":
                ax.text((iv.t0_s + iv.t1_s) / 2 - t0, y, label, ha="center", va="center",
                        fontsize=7, clip_on=True)
    if not flight.texts:
        _empty_row(ax, 0, "none" if tlog else "not in the logs")
    for m in flight.texts:
        failsafe = FAILSAFE_TEXT_RE.match(m.text) is not None
        colour = "#de2d26" if failsafe else "#fd8d3c" if m.severity <= 4 else "#555555"
        ax.plot([m.t_s - t0], [0], marker="v", color=colour, ms=6 if failsafe else 4)
    ax.set_yticks([0, 1, 2, 3], ["STATUSTEXT", "failsafe", "mission", "perch"])
    ax.set_ylim(-0.6, 3.6)
    ax.set_title("Timeline: perch states, mission items, failsafes, STATUSTEXTs (▼; red = "
                 "failsafe, orange = warning or worse)", fontsize=9, loc="left")


def _empty_row(ax: Any, y: float, text: str) -> None:
    ax.text(0.005, y, text, transform=ax.get_yaxis_transform(), va="center", fontsize=8,
            color="#777777")


def _fitting_label(iv: Interval, span_s: float) -> str:
    """The band's label, or its first word (a mission item's number), or its first three
    letters (CON for CONTACT), or "" if none fits (a 7-pt capital takes about 0.6 % of the
    axes' width)."""
    width = (iv.t1_s - iv.t0_s) / max(span_s, 1e-3)
    for label in (iv.label, iv.label.split(" ")[0], iv.label[:3]):
        if (len(label) + 1) * 0.006 <= width:
            return label
    return ""


def _state_enum(label: str) -> PerchState | None:
    try:
        return PerchState[label]
    except KeyError:
        return None


def _force_magnitude(ax: Any, flight: FlightLog, t0: float, threshold_n: float | None) -> None:
    if flight.fmag is None and flight.replayed is None:
        _no_data(ax, "force")
        return
    if flight.fmag is not None:
        t, y = decimate(flight.fmag.t_s, flight.fmag.v)
        ax.plot(t - t0, y, color="black", lw=1.2, label="|F| estimated (on-line)")
    if flight.true_force is not None:
        ax.plot(flight.true_force.t_s - t0, flight.true_force.v, color="#31a354", lw=1, ls=":",
                label="|F| true (simulated plant, SIM_FTRU)")
    if flight.replayed is not None:
        r = flight.replayed
        tt, yy = decimate(r.t_s, np.linalg.norm(r.force_base_n, axis=1))
        ax.plot(tt - t0, yy, color="#756bb1", lw=0.8, label="|F| replayed (estimate CSV)")
    if threshold_n is not None:
        ax.axhline(threshold_n, color="#e6550d", ls="--", lw=1,
                   label=f"contact threshold {threshold_n:.3g} N")
    if flight.contact is not None:
        ax.plot([], [], color="#fdae6b", alpha=0.5, lw=8, label="in contact (ARM_CONT)")
    ax.set_ylabel("|F| (N)")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title("Tip force magnitude", fontsize=9, loc="left")


def _force_vector(ax: Any, flight: FlightLog, t0: float) -> None:
    force, sigma, what = flight.force, flight.sigma, "on-line"
    if (sigma is None or not np.isfinite(sigma.v).any()) and flight.replayed is not None:
        r = flight.replayed
        force, sigma, what = Track(r.t_s, r.force_base_n), Track(r.t_s, r.sigma_n), "replayed"
    if force is None:
        _no_data(ax, "force vector")
        return
    t, F = decimate(force.t_s, force.v)
    colours = ("#d62728", "#2ca02c", "#1f77b4")
    finite = F[np.isfinite(F)]
    span = float(np.max(np.abs(finite))) if finite.size else 1.0
    for k, (name, c) in enumerate(zip("xyz", colours, strict=True)):
        ax.plot(t - t0, F[:, k], color=c, lw=1, label=f"F{name}")
    lim = max(span * 1.3, 0.05)
    if sigma is not None and np.isfinite(sigma.v).any():
        ts, S = decimate(sigma.t_s, sigma.v)
        Fs = np.stack([np.interp(ts, force.t_s, force.v[:, k]) for k in range(3)], axis=1)
        for k, c in enumerate(colours):
            seen = np.isfinite(S[:, k]) & (2 * S[:, k] <= lim)
            ax.fill_between(ts - t0, Fs[:, k] - 2 * S[:, k], Fs[:, k] + 2 * S[:, k], color=c,
                            alpha=0.2, lw=0, where=seen)
        ax.plot([], [], color="#888888", alpha=0.4, lw=8, label=f"±2σ ({what} estimator)")
    ax.set_ylim(-lim, lim)
    ax.set_ylabel("F (N), arm base frame")
    ax.legend(loc="upper right", fontsize=8, ncol=4)
    ax.set_title(f"Tip force vector ({what} estimate), base frame, with the estimator's 2σ "
                 "band (none where 2σ exceeds the plot: a component the arm cannot sense there)",
                 fontsize=9, loc="left")


def _angle(ax: Any, ref: Track | None, meas: Track | None, t0: float, label: str,
           thetas: tuple[Track | None, Track | None] | None) -> None:
    """θ or δ, commanded against measured; for δ (``thetas`` = the θ of each) only where the
    arm is bent enough to have a bending plane."""
    if ref is None and meas is None:
        _no_data(ax, label)
        return
    for track, theta, style in ((ref, thetas[0] if thetas else None,
                                 dict(color="#1f77b4", lw=1.2, ls="--",
                                      label="commanded (held reference)")),
                                (meas, thetas[1] if thetas else None,
                                 dict(color="black", lw=1, label="measured (tip IMU)"))):
        if track is None:
            continue
        y = np.asarray(track.v, dtype=float)
        if theta is not None:
            th = np.interp(track.t_s, theta.t_s, theta.v)
            y = np.where(th >= _DELTA_MIN_THETA_DEG, y, np.nan)
        t, y = decimate(track.t_s, y)
        ax.plot(t - t0, y, **style)
    if ref is None:
        ax.plot([], [], color="#1f77b4", ls="--", label="commanded: not in these logs (the "
                "sample log has it)")
    ax.set_ylabel(label)
    ax.legend(loc="upper right", fontsize=8)
    if thetas is not None:
        ax.set_title(f"δ commanded vs measured (shown where θ ≥ {_DELTA_MIN_THETA_DEG:g}°: "
                     "a straight arm has no bending plane)", fontsize=9, loc="left")
    else:
        ax.set_title("θ commanded vs measured", fontsize=9, loc="left")


def _attitude(ax: Any, flight: FlightLog, t0: float) -> None:
    att = flight.attitude_deg
    if att is None:
        _no_data(ax, "attitude")
        return
    t, A = decimate(att.t_s, att.v)
    ax.plot(t - t0, A[:, 0], lw=1, label="roll")
    ax.plot(t - t0, A[:, 1], lw=1, label="pitch")
    ax.set_ylabel("roll, pitch (deg)")
    ax2 = ax.twinx()
    ax2.plot(t - t0, A[:, 2], lw=0.8, color="#7f7f7f", label="yaw (right axis)")
    ax2.set_ylabel("yaw (deg)")
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], loc="upper right", fontsize=8)
    ax.set_title(f"Attitude: {flight.attitude_source}", fontsize=9, loc="left")

