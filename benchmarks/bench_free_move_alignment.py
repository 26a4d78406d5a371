"""Free moves at top speed on a virtual clock: where the phantom force comes from (issue 12).

The e2e figures (``bench_free_moves.py``) mix every cause with the machine's load. This runs
the product's own parts on a *virtual* clock, so the figures depend on the physics and the
timing only (``testsupport/virtual_rig.py``): the real
:class:`arm.controller.ArmController` (minimum-jerk moves at the tendon speed limit, goals
rate-limited per tick) driving emulated XL430 motors
(:class:`arm.servo_emulator.EmulatedServo`: speed limit, motor time constant, profile) on an
in-memory bus read at the control rate; the arm plant (:class:`arm.plant.ArmPlant`) solved at
the pulley positions of every IMU sample (100 Hz, random phase against the control ticks,
0.05° noise); the service's estimator (``observer``), low-pass and contact detector with the
e2e harness's settings. Random moves (θ ≤ 40°, any δ) at top speed, no contact: the true
force is 0 throughout.

For each reference it prints the largest and p99 reported |F| (low-passed, what ARM_FMAG
shows), the raw estimator |F|, the angle between the tip the IMU sees and the held
configuration, and the contact detections:

- ``before``: the simulation and the service before issue 12's timing fix: the IMU saw the
  plant as the servo emulator last refreshed it (at the control rate), and the estimator the
  reading as read,
- ``as_read``: the held configuration as the servos were last read (before issue 12's fix),
- ``aligned``: the reading brought to the IMU sample's time
  (:func:`arm.controller.held_displacements_at`),
- ``aligned_with_sigma``: the same, with how uncertain that is
  (:func:`payload_app.force_estimate.held_uncertainty_at`: what the service does now),
- ``exact``: the pulley positions at the IMU sample's own time (the floor: what perfect
  timing would leave; IMU noise and the estimator).

It also prints the dynamic terms the quasi-static model leaves out at top speed, from the
plant's trajectory: the tip's acceleration relative to the base, the D'Alembert force a 40 g
tip mass would feel, and the first bending mode's frequency with that mass. And the contact
latency: a 0.5 N step on the tip at rest, from onset to the contact detector's decision (p50 /
p95 over random poses and phases), with the harness's settings (the product's default
debounce) and with a 20 ms debounce.

With ``--stall-ms LO HI`` the control loop stalls once in every move, mid-move, for LO-HI ms
(:meth:`testsupport.virtual_rig.Rig.stall`; ``--stall-kind late``: the tick wakes late,
``read``: it stalls after its read request), the servo reading getting old while the IMU goes
on: what the e2e runs' largest peaks came from (issue 12). The service's channel skips the
samples the service skips (``service_samples_unpaired``).

Usage: ``python benchmarks/bench_free_move_alignment.py [--moves N] [--rate-hz R]
[--tip-mass-g G] [--stall-ms LO HI [--stall-kind late|read]] [--no-latency]``.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from arm import ArmParams
from arm.controller import held_displacements_at
from arm.kinematics import tip_position, tip_rotation
from arm.stiffness import configuration_stiffness
from estimation.contact import ContactDetector, measured_with_sigma
from estimation.estimators import ForceEstimator, ForceSample
from estimation.force import unloaded_configuration_uv
from estimation.selfload import specific_load_base
from payload_app.config import parse_config
from payload_app.force_estimate import (
    PAIRING_HORIZON_PERIODS,
    LowPass3,
    held_uncertainty_at,
    pairing_problem_at,
    reference_at_rest,
)
from payload_app.startup import estimator_options
from testsupport.virtual_rig import IMU_RATE_HZ, Rig

IMU_NOISE_DEG = 0.05
#: the e2e harness's estimator settings (testsupport/harness.py)
HARNESS = {"estimator": {"kind": "observer", "contact_threshold_n": 0.2,
                         "release_threshold_n": 0.1}, "servos": {"pretension_n": 1.0}}


def _w(psi: Any) -> tuple[float, float]:
    return float(psi[0] * math.cos(psi[1])), float(psi[0] * math.sin(psi[1]))


def _psi(w: tuple[float, float]) -> list[float]:
    theta = math.hypot(*w)
    return [theta, math.atan2(w[1], w[0]) if theta > 0.0 else 0.0]


def _noisy(R: Any, rng: np.random.Generator) -> Any:
    from scipy.spatial.transform import Rotation

    return R @ Rotation.from_rotvec(rng.normal(0.0, math.radians(IMU_NOISE_DEG), 3)).as_matrix()


class Channel:
    """One reference strategy: the service's estimator, low-pass and contact detector."""

    def __init__(self, params: ArmParams, cfg: Any) -> None:
        e = cfg.estimator
        self.params = params
        self.est = ForceEstimator.create(e.kind, params, **estimator_options(cfg))
        self.lowpass = LowPass3(e.filter_cutoff_hz)
        self.contact = ContactDetector(e.contact_threshold_n, e.release_threshold_n,
                                       debounce_on_s=e.contact_debounce_s,
                                       debounce_off_s=e.contact_release_debounce_s,
                                       fast_sigma=e.contact_fast_sigma,
                                       fast_debounce_s=e.contact_fast_debounce_s)
        self.fmag: list[float] = []
        # the confident path's lower bound |F| − k·σ (k = contact_fast_sigma)
        self.bound: list[float] = []
        self.raw: list[float] = []
        self.angle_deg: list[float] = []
        self.contact_samples = 0
        self.contact_events = 0

    def update(self, t: float, R_base_tip: Any, q: tuple[float, ...],
               w_true: tuple[float, float], s_tip: Any = None, q_sigma: Any = None,
               at_rest: bool = False) -> bool:
        """One IMU sample; ``s_tip``: the tip accelerometer's reading (a_tip − g, tip frame);
        ``q_sigma``: how uncertain ``q`` is (``ForceSample.q_actuator_sigma_m``);
        ``at_rest``: the controller holds still (the service's gate on the confident path,
        :func:`payload_app.force_estimate.reference_at_rest`)."""
        w_ref = unloaded_configuration_uv(q, self.params)
        self.angle_deg.append(math.degrees(math.hypot(w_true[0] - w_ref[0],
                                                      w_true[1] - w_ref[1])))
        fs = ForceSample(t_s=t, R_world_tip=R_base_tip, psi_ref=np.array(_psi(w_ref)),
                         R_world_base=np.eye(3), tensions_n=None,
                         q_actuator_m=np.asarray(q, dtype=float),
                         accel_world_mps2=np.zeros(3), specific_force_tip_mps2=s_tip,
                         q_actuator_sigma_m=q_sigma)
        est = self.est.update(fs)
        f = est.force_base_n if est.valid else np.zeros(3)
        self.raw.append(float(np.linalg.norm(f)))
        lp = self.lowpass(t, f)
        fmag = math.sqrt(sum(x * x for x in lp))
        self.fmag.append(fmag)
        was = self.contact.in_contact
        confident = est.valid and at_rest and self.est.covariance_trusted(fs)
        fast_n, fast_sigma_n = (measured_with_sigma(est.force_base_n, est.covariance_n2)
                                if confident else (math.nan, math.inf))
        self.bound.append(fast_n - self.contact.fast_sigma * fast_sigma_n if confident
                          else -math.inf)
        self.contact.update_value(t, fmag, est.valid, fast_n=fast_n, fast_sigma_n=fast_sigma_n)
        if self.contact.in_contact:
            self.contact_samples += 1
            self.contact_events += int(not was)
        return self.contact.in_contact

    def figures(self, record: bool = True) -> dict[str, float | int]:
        fm, raw, ang = (np.array(x) for x in (self.fmag, self.raw, self.angle_deg))
        return {"fmag_max_n": round(float(fm.max()), 4),
                "fmag_p99_n": round(float(np.percentile(fm, 99)), 4),
                "raw_max_n": round(float(raw.max()), 4),
                "raw_p99_n": round(float(np.percentile(raw, 99)), 4),
                "angle_max_deg": round(float(ang.max()), 3),
                "angle_p99_deg": round(float(np.percentile(ang, 99)), 3),
                "fast_bound_max_n": round(float(np.max(self.bound)), 4),
                "contact_samples": self.contact_samples,
                "false_contacts": self.contact_events}


def tip_accelerometer(rig: Rig, psi: Any) -> Any:
    """What the tip IMU's accelerometer reads (a_tip − g, tip frame): the plant's tip
    acceleration relative to the level base, and gravity."""
    f_tip = np.array(specific_load_base(np.eye(3))) - rig.plant.tip_accel_base_mps2()
    return -np.asarray(tip_rotation(psi, rig.params), dtype=float).T @ f_tip


def free_moves(n_moves: int, rate_hz: float, seed: int, theta_max_deg: float,
               tip_mass_kg: float = 0.0, stall_ms: tuple[float, float] | None = None,
               stall_kind: str = "late") -> dict[str, Any]:
    cfg = parse_config({**HARNESS, "arm": {"tip_mass_kg": tip_mass_kg}})
    rig = Rig(rate_hz, cfg, seed)
    names = ("before", "as_read", "aligned", "aligned_with_sigma", "exact") + (
        ("aligned_no_accelerometer",) if tip_mass_kg > 0.0 else ())
    channels = {name: Channel(rig.params, cfg) for name in names}
    horizon = 2.0 * rig.period
    horizon_service = PAIRING_HORIZON_PERIODS * rig.period  # ForceEstimation's
    unpaired = [0]
    stall_rng = random.Random(seed + 1)
    tip_acc: list[float] = []
    hist: deque[tuple[float, np.ndarray]] = deque(maxlen=3)

    def on_imu(t: float) -> None:
        psi = rig.plant.configuration()
        R = _noisy(tip_rotation(psi, rig.params), rig.np_rng)
        w_true = _w(psi)
        snap = rig.snap
        q_read = snap.tendon_displacements_m
        assert q_read is not None
        q_aligned = held_displacements_at(snap, t, horizon)
        assert q_aligned is not None
        q_exact = tuple(float(x) for x in rig.mapping.displacements_m(rig.bus.positions()))
        s_tip = tip_accelerometer(rig, psi) if tip_mass_kg > 0.0 else None
        rest = reference_at_rest(snap)
        for name, q in (("as_read", q_read), ("aligned", q_aligned), ("exact", q_exact)):
            channels[name].update(t, R, q, w_true, s_tip, at_rest=rest)
        if pairing_problem_at(snap, t, horizon_service, rig.period) is None:
            # the service's path, which skips a sample no reading can stand for
            q_service = held_displacements_at(snap, t, horizon_service)
            assert q_service is not None
            channels["aligned_with_sigma"].update(
                t, R, q_service, w_true, s_tip,
                held_uncertainty_at(snap, t, horizon_service, rig.mapping), rest)
        else:
            unpaired[0] += 1
        if tip_mass_kg > 0.0:
            channels["aligned_no_accelerometer"].update(t, R, q_aligned, w_true, at_rest=rest)
        # the simulation before issue 12's fix: the IMU saw the plant as the servo emulator
        # last refreshed it (at the control rate), the estimator the reading as read
        psi_old = rig.psi_refreshed
        channels["before"].update(t, _noisy(tip_rotation(psi_old, rig.params), rig.np_rng),
                                  q_read, _w(psi_old), at_rest=rest)
        hist.append((t, np.asarray(tip_position(psi, rig.params), dtype=float)))
        if len(hist) >= 3:
            (t0, p0), (_t1, p1), (t2, p2) = hist
            h = 0.5 * (t2 - t0)
            tip_acc.append(float(np.linalg.norm(p2 - 2.0 * p1 + p0)) / (h * h))

    rig.run_until(1.0, on_imu)
    for name in channels:  # start-up transients out of the figures
        channels[name] = Channel(rig.params, cfg)
    unpaired[0] = 0
    durations: list[float] = []
    for _ in range(n_moves):
        theta = math.radians(rig.rng.uniform(0.0, theta_max_deg))
        delta = math.radians(rig.rng.uniform(-180.0, 180.0))
        status = rig.ctrl.set_configuration(theta, delta, 0.05)
        durations.append(status.duration_s)
        if stall_ms is not None:  # one stall mid-move (its own draws: the same moves)
            rig.stall(rig.t + stall_rng.uniform(0.2, 0.8) * status.duration_s,
                      1e-3 * stall_rng.uniform(*stall_ms), stall_kind)
        rig.run_until(rig.t + status.duration_s + 0.3, on_imu)
    # the first bending mode with the demo's 40 g tip mass, in the bending plane at θ = 30°:
    # with no tendon taut (a lower bound), one and all four (the pretension keeps 1–2 taut)
    modes = {}
    lever = rig.params.length_m / 2.0  # ∂p_tip/∂θ at small θ
    m_gen = 0.04 * lever**2
    for name, taut in (("no_tendon_taut", [False] * 4), ("one_taut", [True, False, False, False]),
                       ("all_taut", [True] * 4)):
        k = np.asarray(configuration_stiffness([math.radians(30.0), 0.0], rig.params,
                                               taut=taut))
        modes[name] = round(math.sqrt(float(k[0, 0]) / m_gen) / (2.0 * math.pi), 2)
    acc = np.array(tip_acc[2:])
    return {"moves": n_moves, "control_rate_hz": rate_hz, "imu_rate_hz": IMU_RATE_HZ,
            "move_time_s_p50": round(float(np.median(durations)), 3),
            "service_samples_unpaired": unpaired[0],
            **{name: ch.figures() for name, ch in channels.items()},
            "tip_accel_max_mps2": round(float(acc.max()), 2),
            "tip_accel_p99_mps2": round(float(np.percentile(acc, 99)), 2),
            "tip_inertia_40g_max_n": round(0.04 * float(acc.max()), 3),
            "first_mode_40g_hz": modes}


def contact_latency(n_trials: int, rate_hz: float, seed: int, force_n: float = 0.5,
                    debounce_s: float | None = None,
                    fast_sigma: float | None = None) -> dict[str, Any]:
    """A ``force_n`` step on the tip of the arm at rest, onset to detection (aligned), with
    the harness's contact settings (or another ``debounce_s``, ``contact_fast_sigma``)."""
    settings = {k: dict(v) for k, v in HARNESS.items()}
    if debounce_s is not None:
        settings["estimator"]["contact_debounce_s"] = debounce_s
    if fast_sigma is not None:
        settings["estimator"]["contact_fast_sigma"] = fast_sigma
    cfg = parse_config(settings)
    latencies: list[float] = []
    missed = 0
    for k in range(n_trials):
        rig = Rig(rate_hz, cfg, seed + k)
        ch = Channel(rig.params, cfg)
        theta = math.radians(rig.rng.uniform(10.0, 40.0))
        delta = math.radians(rig.rng.uniform(-180.0, 180.0))
        status = rig.ctrl.set_configuration(theta, delta, 0.05)
        state = {"detected": None}
        onset = status.duration_s + 1.0 + rig.rng.uniform(0.0, 0.02)

        def on_imu(t: float, ch: Channel = ch, rig: Rig = rig, state: dict = state,
                   onset: float = onset) -> None:
            psi = rig.plant.configuration()
            R = _noisy(tip_rotation(psi, rig.params), rig.np_rng)
            horizon = PAIRING_HORIZON_PERIODS * rig.period  # the service's path
            q = held_displacements_at(rig.snap, t, horizon)
            assert q is not None
            q_sigma = held_uncertainty_at(rig.snap, t, horizon, rig.mapping)
            if ch.update(t, R, q, _w(psi), q_sigma=q_sigma, at_rest=reference_at_rest(rig.snap)) \
                    and t >= onset and state["detected"] is None:
                state["detected"] = t

        rig.run_until(onset, on_imu)
        ch.contact.reset()
        # a push against the bending direction, in the bending plane
        c, s = math.cos(delta), math.sin(delta)
        rig.plant.set_tip_force([-force_n * c, -force_n * s, 0.0])
        rig.run_until(onset + 1.0, on_imu)
        if state["detected"] is None:
            missed += 1
        else:
            latencies.append(state["detected"] - onset)
    lat = np.array(latencies) * 1e3
    return {"contact_force_n": force_n, "trials": n_trials, "missed": missed,
            "debounce_s": cfg.estimator.contact_debounce_s,
            "fast_sigma": cfg.estimator.contact_fast_sigma,
            "filter_cutoff_hz": cfg.estimator.filter_cutoff_hz,
            "latency_p50_ms": round(float(np.percentile(lat, 50)), 1) if len(lat) else None,
            "latency_p95_ms": round(float(np.percentile(lat, 95)), 1) if len(lat) else None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--moves", type=int, default=200)
    ap.add_argument("--rate-hz", type=float, default=50.0, help="control rate (harness: 50)")
    ap.add_argument("--seed", type=int, default=12)
    ap.add_argument("--theta-max-deg", type=float, default=40.0)
    ap.add_argument("--latency-trials", type=int, default=40)
    ap.add_argument("--tip-mass-g", type=float, default=0.0,
                    help="a tip mass (the demo's: 40): the plant loads it with its inertia, "
                         "the estimator reads the tip accelerometer")
    ap.add_argument("--stall-ms", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                    help="one control-loop stall per move, mid-move, of LO-HI ms")
    ap.add_argument("--stall-kind", choices=("late", "read"), default="late",
                    help="late: the tick wakes late; read: it stalls after its read request")
    ap.add_argument("--no-latency", action="store_true", help="free moves only")
    args = ap.parse_args()
    out: dict[str, Any] = {
        "benchmark": "free_move_alignment", "seed": args.seed, "tip_mass_g": args.tip_mass_g,
        "stall_ms": args.stall_ms, "stall_kind": args.stall_kind if args.stall_ms else None,
        "free_moves": free_moves(args.moves, args.rate_hz, args.seed, args.theta_max_deg,
                                 args.tip_mass_g * 1e-3, args.stall_ms, args.stall_kind)}
    if args.no_latency:
        print(json.dumps(out, indent=2))
        return
    out |= {
        "contact_latency": contact_latency(args.latency_trials, args.rate_hz, args.seed),
        "contact_latency_debounce_20ms": contact_latency(args.latency_trials, args.rate_hz,
                                                         args.seed, debounce_s=0.02),
        "contact_latency_no_fast_path": contact_latency(args.latency_trials, args.rate_hz,
                                                        args.seed, fast_sigma=0.0)}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
