"""Benchmark of the arm model: per-call time for one configuration and the batch rate, each
beside a straightforward numpy transcription of the paper's formulas timed in the same run.

Prints JSON. Run: ``python benchmarks/bench_model.py [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import timeit

import numpy as np

from arm import ArmParams
from arm import kinematics as kin
from arm.model import evaluate
from arm.stiffness import configuration_stiffness

P = ArmParams()


# --- the transcription: the paper's equations as printed (with the tendon-term sign fixed),
# numpy per call, no care for θ = 0 -----------------------------------------------------------
def rotz(a):
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


def roty(a):
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1.0, 0], [-np.sin(a), 0, np.cos(a)]])


def naive_transform(psi):
    theta, delta = psi
    length = P.length_m
    t1 = np.eye(4)
    t1[:3, :3] = rotz(delta)
    te = np.eye(4)
    te[:3, :3] = roty(theta)
    te[:3, 3] = (length / theta) * np.array([1 - np.cos(theta), 0, np.sin(theta)])
    tg = np.eye(4)
    tg[:3, :3] = rotz(-delta)
    return t1 @ te @ tg


def naive_jq(psi):
    theta, delta = psi
    r, beta = P.pitch_radius_m, math.pi / 2
    i = np.arange(4)
    return np.column_stack([r * np.cos(delta + i * beta), -r * np.sin(delta + i * beta) * theta])


def naive_jv(psi):
    theta, delta = psi
    length = P.length_m
    f1 = (theta * np.sin(theta) + np.cos(theta) - 1) / theta**2
    f2 = (theta * np.cos(theta) - np.sin(theta)) / theta**2
    g = (1 - np.cos(theta)) / theta
    return length * np.array(
        [[np.cos(delta) * f1, -np.sin(delta) * g], [np.sin(delta) * f1, np.cos(delta) * g],
         [f2, 0.0]]
    )  # fmt: skip


def naive_kpsi(psi):
    jq = naive_jq(psi)
    h = np.diag([P.backbone_modulus_pa * P.backbone_inertia_m4 / P.length_m, 0.0])
    kq = np.diag(np.full(4, P.tendon_stiffness_n_per_m))
    return h + jq.T @ kq @ jq


def naive_full(psi):
    return naive_transform(psi), naive_jq(psi), naive_jv(psi), naive_kpsi(psi)


def per_call_us(fn, arg, number):
    best = min(timeit.repeat(lambda: fn(arg), number=number, repeat=5))
    return best / number * 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (for CI smoke runs)")
    args = ap.parse_args()
    number = 2_000 if args.quick else 20_000
    psi = np.array([math.radians(40.0), math.radians(25.0)])
    ours_full = evaluate(psi, P)
    ref_full = naive_full(psi)
    for a, b in zip(ours_full, ref_full, strict=True):
        assert np.allclose(a, b, atol=1e-12), "transcription and model disagree"
    single = {
        "tip_transform_us": per_call_us(lambda x: kin.tip_transform(x, P), psi, number),
        "jacobian_v_us": per_call_us(lambda x: kin.jacobian_v(x, P), psi, number),
        "configuration_stiffness_us": per_call_us(
            lambda x: configuration_stiffness(x, P), psi, number
        ),
        "full_set_evaluate_us": per_call_us(lambda x: evaluate(x, P), psi, number),
        "full_set_four_calls_us": per_call_us(
            lambda x: (
                kin.tip_transform(x, P),
                kin.jacobian_q(x, P),
                kin.jacobian_v(x, P),
                configuration_stiffness(x, P),
            ),
            psi,
            number,
        ),
    }
    baseline = {
        "tip_transform_us": per_call_us(naive_transform, psi, number),
        "jacobian_v_us": per_call_us(naive_jv, psi, number),
        "configuration_stiffness_us": per_call_us(naive_kpsi, psi, number),
        "full_set_us": per_call_us(naive_full, psi, number),
    }
    n_batch = 100_000
    rng = np.random.default_rng(0)
    batch = np.column_stack([rng.uniform(0, P.theta_max_rad, n_batch), rng.uniform(-3, 3, n_batch)])
    reps = 3 if args.quick else 10
    t_batch = min(timeit.repeat(lambda: evaluate(batch, P), number=1, repeat=reps))
    n_naive = 2_000
    t_naive = min(
        timeit.repeat(lambda: [naive_full(b) for b in batch[:n_naive]], number=1, repeat=3)
    )
    out = {
        "benchmark": "arm model",
        "machine": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "processor": platform.machine(),
        },
        "single_psi": single,
        "single_psi_transcription": baseline,
        "speedup_full_set": baseline["full_set_us"] / single["full_set_evaluate_us"],
        "batch": {
            "n": n_batch,
            "full_set_psi_per_s": n_batch / t_batch,
            "transcription_loop_psi_per_s": n_naive / t_naive,
        },
        "targets": {"full_set_single_us_max": 10.0, "batch_psi_per_s_min": 1_000_000},
    }
    out["targets_met"] = {
        "full_set_single": single["full_set_evaluate_us"] <= 10.0,
        "batch": out["batch"]["full_set_psi_per_s"] >= 1_000_000,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
