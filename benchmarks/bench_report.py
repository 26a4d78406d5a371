"""Cost of `continuum-payload report` on a long flight: reading the logs (tlog through
pymavlink, the sample log through numpy) and drawing the page. Prints JSON.

The flight is the tests' synthetic one (testsupport/flight_logs.py: the product's writers and
codec) idling on to ``--duration-s`` (default 600 s: 30 000 sample rows at 50 Hz, ~40 000
MAVLink messages). CPU seconds, so a busy machine does not inflate them much.

Run: ``python benchmarks/bench_report.py [--duration-s S]`` (package installed, or
``PYTHONPATH=.``).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from payload_app.flight_figure import render_figure_png
from payload_app.flight_log import load_flight
from payload_app.flight_report import contact_threshold_n, render_html
from testsupport.flight_logs import write_flight


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration-s", type=float, default=600.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        files = write_flight(Path(tmp), duration_s=args.duration_s)
        sizes = {k: p.stat().st_size for k, p in files.items()}
        t = time.process_time()
        flight = load_flight([tmp])
        read_s = time.process_time() - t
        t = time.process_time()
        threshold = contact_threshold_n(flight, None)
        page = render_html(flight, render_figure_png(flight, threshold[0]), threshold, "bench")
        draw_s = time.process_time() - t
    messages = next(n.records for n in flight.files if n.kind == "tlog")
    rows = next(n.records for n in flight.files if n.kind == "sample log")
    print(json.dumps({
        "flight_s": args.duration_s, "tlog_bytes": sizes["tlog"],
        "samples_bytes": sizes["samples"], "tlog_messages": messages, "sample_rows": rows,
        "read_cpu_s": round(read_s, 3), "draw_cpu_s": round(draw_s, 3),
        "read_us_per_tlog_message_and_row": round(1e6 * read_s / (messages + rows), 1),
        "page_bytes": len(page)}, indent=1))


if __name__ == "__main__":
    main()
