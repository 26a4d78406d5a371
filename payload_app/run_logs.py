"""The run's log files, as ``[log]`` configures them: the run record (start, then the summary on
a clean stop), the MAVLink tlog and the sample CSV, each a
:class:`~payload_app.log_files.RotatingLog` bounded on disk.

Change which files a run writes, or what its run record holds, here; how a file rotates in
:mod:`payload_app.log_files`, a CSV column in :mod:`payload_app.telemetry`.
"""

from __future__ import annotations

import time
from typing import Any

from mavlink_bridge.link import TlogWriter
from payload_app.assembly import StartupError
from payload_app.config import Config, effective_mapping
from payload_app.log_files import RotatingLog, RunRecord
from payload_app.telemetry import csv_line, sample_log_columns

MB = 1024 * 1024


class RunLogs:
    """The run's files (module docstring); none is open until :meth:`open`."""

    def __init__(self) -> None:
        self.tlog: TlogWriter | None = None
        self.samples: RotatingLog | None = None
        self._record: RunRecord | None = None
        self._started: dict[str, Any] = {}

    def open(self, cfg: Config) -> None:
        """Open the files ``cfg.log`` asks for; raises :class:`StartupError` ``"logs: ..."``
        when its directory cannot be written."""
        lc = cfg.log
        try:
            if lc.tlog or lc.samples_csv:
                # first: its name marks where this run's files start (`report` reads it)
                self._record = RunRecord(lc.directory)
                self._started = {"started_unix_s": time.time(),
                                 "started_monotonic_s": time.monotonic(),
                                 "config": effective_mapping(cfg)}
                self._record.write(self._started)
            if lc.tlog:
                self.tlog = TlogWriter(RotatingLog(
                    lc.directory, "mavlink", "tlog", max_file_bytes=int(lc.max_file_mb * MB),
                    max_total_bytes=int(lc.max_total_mb * MB)))
            if lc.samples_csv:
                self.samples = RotatingLog(
                    lc.directory, "samples", "csv", max_file_bytes=int(lc.max_file_mb * MB),
                    max_total_bytes=int(lc.max_total_mb * MB),
                    header=csv_line(sample_log_columns(cfg.arm.n_tendons)))
        except OSError as exc:
            raise StartupError(f"logs: cannot write to {lc.directory}: {exc.strerror}") from None

    def record_summary(self, summary: dict[str, Any]) -> None:
        """The run record again, with the stop time and the run ``summary`` (a clean stop)."""
        if self._record is not None:
            self._record.write({**self._started, "stopped_unix_s": time.time(),
                                "summary": summary})
            self._record.close()
