"""Per-sample cost (CPU time) of the estimators, beside a straightforward numpy transcription
of the paper's equations (np.linalg.pinv per sample) measured in the same run. Prints JSON.

Run: ``python benchmarks/bench_estimation.py`` (package installed, or ``PYTHONPATH=.``).
"""

from __future__ import annotations

import io
import json
import math
import time

import numpy as np

from arm import ArmParams
from estimation import ForceEstimator, ForceSample
from estimation.force import (
    estimate_force_paper,
    estimate_force_paper_scalar,
    tip_rotation_uv,
)
from estimation.replay import SampleLogWriter, read_log_arrays, replay_paper_batch

P = ArmParams()


def baseline_paper(R: np.ndarray, psi_ref: np.ndarray) -> np.ndarray:
    """The paper's equations, transcribed directly with numpy (sign-corrected K_ψ)."""
    theta_bar = np.arccos(np.clip(R[2, 2], -1.0, 1.0))
    delta_bar = np.arctan2(R[1, 2], R[0, 2])
    d_psi = np.array([theta_bar, delta_bar]) - psi_ref
    th, de = psi_ref
    L, r = P.length_m, P.pitch_radius_m
    k = P.tendon_stiffness_n_per_m
    beta = P.tendon_spacing_rad
    Jq = np.array([[r * np.cos(de + i * beta), -r * np.sin(de + i * beta) * th]
                   for i in range(P.n_tendons)])
    H = np.diag([P.bending_stiffness_nm_per_rad, 0.0])
    K = H + Jq.T @ (k * np.eye(P.n_tendons)) @ Jq
    Fs = K @ d_psi
    A = (th * np.sin(th) + np.cos(th) - 1) / th**2
    C = (1 - np.cos(th)) / th
    Jv = L * np.array([
        [np.cos(de) * A, -np.sin(de) * C],
        [np.sin(de) * A, np.cos(de) * C],
        [(th * np.cos(th) - np.sin(th)) / th**2, 0.0],
    ])
    return np.linalg.pinv(Jv.T) @ Fs


def per_sample_us(fn, items, repeat: int = 5) -> float:
    """Best of ``repeat`` runs, CPU time of this process (time.process_time), so other jobs
    on a shared machine inflate it less than wall time would."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.process_time()
        for it in items:
            fn(it)
        best = min(best, (time.process_time() - t0) / len(items))
    return best * 1e6


def main() -> None:
    rng = np.random.default_rng(0)
    n = 2000
    psi_ref = np.column_stack([rng.uniform(0.2, 1.2, n), rng.uniform(-3, 3, n)])
    w_ref = np.column_stack([psi_ref[:, 0] * np.cos(psi_ref[:, 1]),
                             psi_ref[:, 0] * np.sin(psi_ref[:, 1])])
    R = tip_rotation_uv(w_ref + rng.normal(scale=0.02, size=(n, 2)))
    pairs = [(R[i], psi_ref[i]) for i in range(n)]
    Rl = [R[i].tolist() for i in range(n)]
    out: dict[str, float | int | str] = {}
    out["baseline_numpy_pinv_us"] = per_sample_us(lambda p: baseline_paper(*p), pairs)
    out["paper_scalar_us"] = per_sample_us(
        lambda i: estimate_force_paper_scalar(Rl[i], psi_ref[i, 0], psi_ref[i, 1], P), range(n))
    out["paper_api_single_us"] = per_sample_us(lambda p: estimate_force_paper(*p, P), pairs)
    out["paper_speedup_vs_baseline"] = out["baseline_numpy_pinv_us"] / out["paper_scalar_us"]
    # Estimator objects (update() with ForceSample in, ForceEstimate out); fixed psi_ref.
    psi0 = np.array([0.6, 0.3])
    w0 = np.array([0.6 * math.cos(0.3), 0.6 * math.sin(0.3)])
    Rs = tip_rotation_uv(w0 + rng.normal(scale=0.01, size=(n, 2)))
    samples = [ForceSample(0.01 * i, Rs[i], psi0, tensions_n=np.array([8.0, 6.0, 5.0, 5.0]))
               for i in range(n)]
    samples_dir = [ForceSample(0.01 * i, Rs[i], psi0, direction_base=np.array([1.0, 0, 0]))
                   for i in range(n)]
    for name, ss in (("paper", samples), ("directional", samples_dir),
                     ("observer", samples)):
        est = ForceEstimator.create(name, P)
        out[f"{name}_update_us"] = per_sample_us(est.update, ss)
    est = ForceEstimator.create("observer", P, use_tensions=False)
    out["observer_no_tensions_update_us"] = per_sample_us(est.update, samples)
    # Batch replay: vectorised paper over a large array, and the full CSV path.
    nb = 1_000_000
    idx = rng.integers(0, n, nb)
    Rb, pb = R[idx], psi_ref[idx]
    t0 = time.process_time()
    estimate_force_paper(Rb, pb, P)
    out["batch_paper_samples_per_s"] = nb / (time.process_time() - t0)
    buf = io.StringIO()
    n_log = 20 * n
    with SampleLogWriter(buf) as wr:
        for i in range(n_log):
            wr.write(samples[i % n])
    text = buf.getvalue()
    t0 = time.process_time()
    arr = read_log_arrays(io.StringIO(text))
    replay_paper_batch(arr, P)
    out["csv_parse_and_batch_replay_samples_per_s"] = n_log / (time.process_time() - t0)
    out["samples"] = n
    print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v)
                      for k, v in out.items()}, indent=2))


if __name__ == "__main__":
    main()
