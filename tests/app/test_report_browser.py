"""The flight report in a real browser: headless Chromium loads the page and takes a screenshot,
in which the embedded figure shows (its perch band's green, its contact shading's orange)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from payload_app.cli import main
from payload_app.flight_figure import _STATE_COLOURS
from payload_app.perch import PerchState
from testsupport.flight_logs import write_flight

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
WIDTH, HEIGHT = 1280, 2000


def _pixels_of(image: np.ndarray, hex_colour: str, tolerance: float = 0.02) -> int:
    rgb = np.array([int(hex_colour[i:i + 2], 16) / 255 for i in (1, 3, 5)])
    return int((np.abs(image[:, :, :3] - rgb) <= tolerance).all(axis=2).sum())


@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (Debian: apt-get "
                    "install chromium); the page is checked in a browser only where it is")
def test_chromium_renders_the_report_with_its_figure(tmp_path: Path) -> None:
    import matplotlib.image

    write_flight(tmp_path / "logs")
    page = tmp_path / "report.html"
    assert main(["report", str(tmp_path / "logs"), "--out", str(page)]) == 0
    shot = tmp_path / "shot.png"
    done = subprocess.run(
        [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
         f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={shot}",
         f"--window-size={WIDTH},{HEIGHT}", page.as_uri()],
        capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and shot.exists(), done.stderr[-2000:]
    image = matplotlib.image.imread(shot)
    assert image.shape[:2] == (HEIGHT, WIDTH)
    # the figure rendered: the PERCHED band (2 s of 10 s across ~1000 px, a row high) and
    # the perch bands' other colours are there; a page without its image has none of them
    assert _pixels_of(image, _STATE_COLOURS[PerchState.PERCHED]) > 2000
    assert _pixels_of(image, _STATE_COLOURS[PerchState.CONTACT]) > 200
    # and the summary table's text is there: plenty of dark pixels above the figure
    top = image[:400, :, :3]
    assert (top.mean(axis=2) < 0.3).sum() > 3000
