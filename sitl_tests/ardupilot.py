"""ArduCopter SITL for the tests: start it in a scratch folder, connect a GCS to SERIAL0, and
the mission protocol seen from that GCS (upload, download), usable against the mocked autopilot
too (same messages, so the two can be compared item by item).

The binary comes from ``ARDUPILOT_SITL_BIN`` (nothing of ArduPilot is in this repository);
:func:`sitl_bin_or_skip` skips the calling module with the reason when it is not usable.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest

from payload_app.sitl import (  # the product's launcher, which the demo uses too
    AUTOPILOT,
    HOME,
    SITL_PARAMS,
    Sitl,
    SitlError,
    port_free,
    upload,
    wait_companion_port,
)
from payload_app.sitl import connect_gcs as _connect_gcs
from payload_app.sitl import start_sitl as _start_sitl
from testsupport.harness import start_app, stop_app, write_config
from testsupport.missions import download, sent_by
from testsupport.peer import Peer

__all__ = ["AUTOPILOT", "HOME", "SITL_PARAMS", "Sitl", "SitlApp", "connect_gcs", "download",
           "port_free", "sitl_bin_or_skip", "sitl_with_app", "start_sitl", "upload",
           "wait_heartbeat"]


def sitl_bin_or_skip() -> str:
    path = os.environ.get("ARDUPILOT_SITL_BIN", "")
    if not path:
        pytest.skip("ARDUPILOT_SITL_BIN is not set: no ArduPilot SITL (ArduCopter) binary to "
                    "run against; set it to the path of an arducopter SITL build to run these "
                    "tests", allow_module_level=True)
    if not (Path(path).is_file() and os.access(path, os.X_OK)):
        pytest.skip(f"ARDUPILOT_SITL_BIN={path!r} is not an executable file",
                    allow_module_level=True)
    return str(Path(path).resolve())  # SITL runs in its scratch folder: a relative path breaks


def start_sitl(binary: str, workdir: Path, *, params: str = SITL_PARAMS,
               defaults: Sequence[Path] = (), speedup: float = 1.0) -> Sitl:
    """ArduCopter SITL in ``workdir`` on the first free instance; skips when none is free."""
    try:
        return _start_sitl(binary, workdir, params=params, defaults=defaults, speedup=speedup)
    except SitlError as exc:
        pytest.skip(str(exc))


def connect_gcs(sitl: Sitl, timeout_s: float = 30.0) -> Peer:
    """A GCS (255, 190) on SERIAL0; SITL runs nothing (and opens no other port) before it."""
    return Peer(_connect_gcs(sitl, timeout_s).conn)


def wait_heartbeat(g: Peer, timeout_s: float = 60.0) -> None:
    g.wait(lambda m: m.get_type() == "HEARTBEAT" and sent_by(m, AUTOPILOT), timeout_s,
           "the autopilot's HEARTBEAT on SERIAL0")


@dataclass
class SitlApp:
    """SITL, a GCS on its SERIAL0 and ``continuum-payload run`` on its SERIAL1."""

    sitl: Sitl
    gcs: Peer
    app: subprocess.Popen[str]
    work: Path

    @property
    def log_dir(self) -> Path:
        return self.work / "logs"

    @property
    def app_err(self) -> Path:
        return self.work / "app.err"


@contextmanager
def sitl_with_app(binary: str, work: Path, *, params: str = SITL_PARAMS,
                  defaults: Sequence[Path] = (), app_config: str = "",
                  ready_timeout_s: float = 60.0) -> Iterator[SitlApp]:
    """Start SITL in ``work``, connect the GCS (first: SITL opens SERIAL1 only after a client
    on SERIAL0), start the app (emulated servos and IMU; ``app_config`` overrides the
    harness's config) on SERIAL1 and wait for "Arm ready" at the GCS. The app (SIGTERM, kill
    after 20 s) and SITL are stopped at the end; the app's stderr is ``work/app.err``."""
    sitl = start_sitl(binary, work, params=params, defaults=defaults)
    app: subprocess.Popen[str] | None = None
    try:
        gcs = connect_gcs(sitl)
        wait_heartbeat(gcs)
        wait_companion_port(sitl)
        cfg = write_config(work, f"tcp:127.0.0.1:{sitl.companion_port}", app_config)
        app = start_app(cfg, work)
        gcs.wait_text("Arm ready", ready_timeout_s)
        yield SitlApp(sitl, gcs, app, work)
    finally:
        stop_app(app)
        sitl.stop()
