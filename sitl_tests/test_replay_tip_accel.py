"""End to end: a flight's sample log records the tip accelerometer, and a replay of it
estimates what the flight estimated (issue 12: the tip's inertia in free moves).

The app flies free moves at top speed on its emulated rig with a 40 g tip (the UART-RVC IMU
emulator sends the plant's tip specific force with every orientation); the test replays its
sample log through the product's reader, estimator and low-pass, and compares with the rows
the service logged. A log without the tip columns (an older one) still replays: the
estimators then take the base's load for the tip and say so in the covariance.
"""

from __future__ import annotations

import csv
import json
import signal
from pathlib import Path
from typing import Any

import numpy as np

from estimation import ForceEstimator
from estimation.replay import read_sample_log
from payload_app.config import load_config
from payload_app.force_estimate import LowPass3
from payload_app.startup import estimator_options
from testsupport.free_moves import (
    FREE_MOVE_CONFIG,
    REALTIME_CONFIG,
    TIP_MASS_CONFIG,
    fly_free_moves,
)
from testsupport.harness import running_app

N_MOVES = 6
TIP_COLUMNS = ("specific_force_tip_x_mps2", "specific_force_tip_y_mps2",
               "specific_force_tip_z_mps2")
#: replayed vs on-line force, N: the same inputs through the same code, the tares where the
#: service applied them (its run record says which rows and from when); what is left is the
#: log's 9 digits
AGREEMENT_N = 0.02


def _tares(app: Any) -> list[dict[str, Any]]:
    """The tares the service applied, from its run record (see ``run_summary``)."""
    (record,) = sorted(app.log_dir.glob("continuum-run-*.json"))
    tares = json.loads(record.read_text())["summary"]["tares"]
    assert tares, "the service never tared"
    return list(tares)


def _replayed(log: Path, config: Path, tares: list[dict[str, Any]]
              ) -> tuple[np.ndarray, np.ndarray]:
    """(low-passed force (N, 3), sigma (N, 3)) of the log replayed as the service ran it:
    untared until its first tare, each tare from the rows it took, applied (and the low-pass
    restarted) at the row the service applied it."""
    cfg = load_config(config)
    samples = read_sample_log(log)
    est = ForceEstimator.create(cfg.estimator.kind, cfg.arm, **estimator_options(cfg))
    lowpass = LowPass3(cfg.estimator.filter_cutoff_hz)
    pending = sorted(tares, key=lambda t: t["applied_t_s"])
    forces, sigmas = [], []
    for s in samples:
        while pending and s.t_s >= pending[0]["applied_t_s"] - 1e-6:
            tare = pending.pop(0)
            taken = [x for x in samples
                     if tare["from_t_s"] - 1e-6 <= x.t_s <= tare["to_t_s"] + 1e-6]
            assert len(taken) == tare["samples"], (len(taken), tare)
            est.tare(taken)
            lowpass.reset()
        e = est.update(s)
        forces.append(lowpass(s.t_s, e.force_base_n) if e.valid else (np.nan,) * 3)
        sigmas.append(e.sigma_n() if e.valid else (np.nan,) * 3)
    assert not pending, f"tares after the log's last row: {pending}"
    return np.asarray(forces, dtype=float), np.asarray(sigmas, dtype=float)


def _fly(tmp_path: Path, config: str, moves: int, *, seed: int
         ) -> tuple[Any, Path, list[dict[str, str]]]:
    """The app flown through ``moves`` free moves and stopped: the app, its sample log and
    the log's rows."""
    with running_app(tmp_path, config) as app:
        fig = fly_free_moves(app, moves, seed=seed)
        code, err = app.terminate(signal.SIGTERM)
    assert fig.moves_done == moves, fig.results
    assert code == 0, err[-2000:]
    logs = sorted(app.log_dir.glob("continuum-samples-*.csv"))
    assert logs
    with logs[0].open() as f:
        rows = list(csv.DictReader(f))
    return app, logs[0], rows


def test_a_replayed_flight_estimates_what_the_flight_estimated(tmp_path: Path) -> None:
    app, log, rows = _fly(tmp_path, FREE_MOVE_CONFIG + TIP_MASS_CONFIG + REALTIME_CONFIG,
                          N_MOVES, seed=77)
    tip = np.array([[float(r[c]) for c in TIP_COLUMNS] for r in rows])
    assert np.isfinite(tip).all(), "a row without the tip accelerometer's reading"
    # the reading is the accelerometer's: |a − g| ≈ g at rest, more in the moves
    tip_norm = np.linalg.norm(tip, axis=1)
    assert abs(np.median(tip_norm) - 9.81) < 0.5, np.median(tip_norm)
    assert np.ptp(tip_norm) > 2.0, "the moves never moved the tip"
    online = np.array([[float(r["fx_n"]), float(r["fy_n"]), float(r["fz_n"])] for r in rows])
    valid = np.array([r["valid"] == "1" for r in rows])
    tares = _tares(app)
    forces, sigmas = _replayed(log, app.config_path, tares)
    both = valid & np.isfinite(forces).all(axis=1)  # every row, before the tare too
    assert both.sum() > 0.9 * valid.sum()
    diff = np.linalg.norm(forces[both] - online[both], axis=1)
    assert diff.max() < AGREEMENT_N, (diff.max(), np.percentile(diff, 99))

    # An older log, without the tip columns, replays with the fallback model: the base's
    # load for the tip and, while the arm moves, a covariance that says the tip's inertia is
    # unknown (m_t · 30 m/s², 1.2 N 1σ for 40 g), never a silent zero.
    old = tmp_path / "old-samples.csv"
    with log.open() as f, old.open("w", newline="") as g:
        reader = csv.DictReader(f)
        keep = [c for c in reader.fieldnames or () if c not in TIP_COLUMNS]
        w = csv.DictWriter(g, keep, extrasaction="ignore")
        w.writeheader()
        w.writerows(reader)
    old_forces, old_sigmas = _replayed(old, app.config_path, tares)
    assert len(old_forces) == len(rows)
    assert np.isfinite(old_forces[both]).all()
    # (and it is the column that made the replay agree: without it the tip's inertia in the
    # moves is missing from the estimate)
    old_diff = np.linalg.norm(old_forces[both] - online[both], axis=1)
    assert old_diff.max() > 5 * AGREEMENT_N, old_diff.max()
    widened = np.linalg.norm(old_sigmas[both], axis=1) - np.linalg.norm(sigmas[both], axis=1)
    # never narrower without the reading (to the filter's rounding: its covariance follows
    # its path, and the two paths differ; -1.5e-6 N was seen on the rows before the tare)
    assert widened.min() > -1e-5
    assert widened.max() > 0.5  # and wider while the arm moved


def test_the_sh2_path_gives_the_estimator_the_tip_accelerometer_too(tmp_path: Path) -> None:
    """The same rig with the BNO08x in SH-2 mode (the emulator on a pty, the real driver):
    the accelerometer report pairs with the rotation one, so the logged rows carry the tip's
    specific force as with UART-RVC."""
    extra = FREE_MOVE_CONFIG + TIP_MASS_CONFIG + REALTIME_CONFIG + """
[imu]
emulated_protocol = "shtp"
"""
    _app, _log, rows = _fly(tmp_path, extra, 2, seed=78)
    tip = np.array([[float(r[c]) for c in TIP_COLUMNS] for r in rows])
    paired = np.isfinite(tip).all(axis=1)
    assert paired.sum() >= 0.95 * len(rows), (paired.sum(), len(rows))
    assert abs(np.median(np.linalg.norm(tip[paired], axis=1)) - 9.81) < 0.5
