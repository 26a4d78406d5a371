"""``continuum-payload report LOG_DIR_OR_FILES``: a flight's logs as one self-contained HTML
page (see :mod:`payload_app.flight_report`, its figure :mod:`payload_app.flight_figure`; the
files are read by :mod:`payload_app.flight_log`)."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "report",
        help="a flight's logs as one HTML page (needs the [plot] extra)",
        description="Read a run's logs (a log folder: its newest run; or the files: "
        "continuum-run-*.json, continuum-mavlink-*.tlog, continuum-samples-*.csv, estimates "
        "CSVs of `continuum-payload estimate`) and write one self-contained HTML page: summary, "
        "force with the contact threshold and contacts, θ/δ, perch states, mission items, "
        "failsafes, STATUSTEXTs, attitude and the estimator's 2σ band. A log cut by a crash is "
        "read up to its last good record. Exit 2 for files it cannot use.",
    )
    p.add_argument("logs", nargs="+", metavar="LOG_DIR_OR_FILE",
                   help="a log folder (its newest run) or log files")
    p.add_argument("--out", default="report.html", metavar="FILE.html",
                   help="the page to write (default report.html)")
    p.add_argument("--contact-threshold-n", type=float, default=None, metavar="N",
                   help="the contact threshold to draw (default: the run record's "
                   "estimator.contact_threshold_n, else EST_CONT_THR in the tlog)")
    p.add_argument("--progress", action="store_true",
                   help="show the progress bar even when stderr is not a terminal")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from payload_app.cli import EXIT_FAILURE, EXIT_OK, EXIT_USAGE

    try:
        import matplotlib  # noqa: F401
    except ImportError:
        print("report: needs matplotlib: pip install 'continuum-payload[plot]'", file=sys.stderr)
        return EXIT_USAGE
    thr = args.contact_threshold_n
    if thr is not None and not (math.isfinite(thr) and thr > 0):
        print(f"report: --contact-threshold-n must be a force > 0 N, got {thr:g}",
              file=sys.stderr)
        return EXIT_USAGE
    from payload_app.flight_figure import render_figure_png
    from payload_app.flight_log import FlightLogError, load_flight
    from payload_app.flight_report import contact_threshold_n, render_html

    try:
        with _Progress(args.progress or sys.stderr.isatty(), forced=args.progress) as progress:
            flight = load_flight(args.logs, progress=progress.update)
    except FlightLogError as exc:
        print(f"report: {exc}", file=sys.stderr)
        return EXIT_USAGE
    threshold = contact_threshold_n(flight, thr)
    png = render_figure_png(flight, threshold[0])
    page = render_html(flight, png, threshold, "Flight report")
    out = Path(args.out)
    try:
        tmp = out.with_name(f".{out.name}.tmp")
        tmp.write_text(page, encoding="utf-8")
        os.replace(tmp, out)
    except OSError as exc:
        print(f"report: cannot write {out}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_FAILURE
    for n in flight.files:
        if n.skipped or n.stopped:
            print(f"report: {n.path}: {n.skipped or n.stopped}", file=sys.stderr)
    print(f"wrote {out}", file=sys.stderr)
    return EXIT_OK


class _Progress:
    """A rich progress bar on stderr (bytes read), or nothing; ``forced``: drawn even when
    stderr is not a terminal."""

    def __init__(self, shown: bool, forced: bool = False) -> None:
        self._bar: Any = None
        self._task: Any = None
        if shown:
            from rich.console import Console
            from rich.progress import BarColumn, DownloadColumn, Progress, TimeRemainingColumn

            self._bar = Progress("reading logs", BarColumn(), DownloadColumn(),
                                 TimeRemainingColumn(),
                                 console=Console(stderr=True, force_terminal=forced or None),
                                 transient=True)

    def __enter__(self) -> _Progress:
        if self._bar is not None:
            self._bar.start()
            self._task = self._bar.add_task("read", total=None)
        return self

    def update(self, done: int, total: int) -> None:
        if self._bar is not None:
            self._bar.update(self._task, completed=done, total=total)

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()
