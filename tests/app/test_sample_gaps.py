"""A gap in the IMU samples the service takes (the app stalled for 50 ms mid-move, the arm
going on) does not read as force: after it the observer's update is linearised where the
IMU says the arm is, not where the stale prediction put it (issue 12: the peaks through the
app came right after such gaps).

On a virtual clock (testsupport.virtual_rig): the product's controller, emulated XL430s and
the arm plant with the 40 g tip and its accelerometer, the service's pairing, reference,
uncertainty, observer and low-pass; no contact. Correctness only: nothing here is timed."""

from __future__ import annotations

import math

import numpy as np

from arm.controller import held_displacements_at
from arm.kinematics import tip_rotation
from estimation.estimators import ForceEstimator, ForceSample
from estimation.force import unloaded_configuration_uv
from estimation.selfload import specific_load_base
from payload_app.config import parse_config
from payload_app.force_estimate import (
    PAIRING_HORIZON_PERIODS,
    LowPass3,
    held_uncertainty_at,
    pairing_problem_at,
)
from payload_app.startup import estimator_options
from testsupport.virtual_rig import Rig

RATE_HZ = 50.0
CFG = parse_config({"estimator": {"kind": "observer"}, "servos": {"pretension_n": 1.0},
                    "arm": {"tip_mass_kg": 0.04}})
#: through the straight pose to a bend at top speed, the gap from 78 % of the second move to
#: past its end (one of 60 random moves on this rig: 0.20 N after the gap, linearised at the
#: stale prediction; 0.036 N at the IMU's)
MOVES = ((4.6, -95.4), (14.5, 4.1))


def _fly(gap_s: float) -> tuple[float, int]:
    """The moves at top speed, the service taking no sample for ``gap_s`` in each one's
    middle; returns the largest low-passed |F| and the samples skipped."""
    rig = Rig(RATE_HZ, CFG, seed=12)
    est = ForceEstimator.create("observer", rig.params, **estimator_options(CFG))
    lowpass = LowPass3(CFG.estimator.filter_cutoff_hz)
    horizon = PAIRING_HORIZON_PERIODS * rig.period
    gaps: list[tuple[float, float]] = []
    fmag: list[float] = []
    skipped = [0]

    def on_imu(t: float) -> None:
        if any(g0 <= t < g1 for g0, g1 in gaps):
            skipped[0] += 1
            return
        snap = rig.snap
        if pairing_problem_at(snap, t, horizon, rig.period) is not None:
            return
        q = held_displacements_at(snap, t, horizon)
        assert q is not None
        psi = rig.plant.configuration()
        R_base_tip = np.asarray(tip_rotation(psi, rig.params))
        # the tip accelerometer: a_tip − g in the tip frame, the base level and at rest
        f_tip = np.array(specific_load_base(np.eye(3))) - rig.plant.tip_accel_base_mps2()
        w_ref = unloaded_configuration_uv(q, rig.params)
        theta = math.hypot(*w_ref)
        psi_ref = np.array([theta, math.atan2(w_ref[1], w_ref[0]) if theta > 0.0 else 0.0])
        e = est.update(ForceSample(
            t_s=t, R_world_tip=R_base_tip, psi_ref=psi_ref, R_world_base=np.eye(3),
            tensions_n=None, q_actuator_m=np.asarray(q), accel_world_mps2=np.zeros(3),
            specific_force_tip_mps2=-R_base_tip.T @ f_tip,
            q_actuator_sigma_m=held_uncertainty_at(snap, t, horizon, rig.mapping)))
        f = e.force_base_n if e.valid else np.zeros(3)
        fmag.append(math.hypot(*lowpass(t, f)))

    rig.run_until(1.0, on_imu)
    fmag.clear()
    for theta_deg, delta_deg in MOVES:
        status = rig.ctrl.set_configuration(math.radians(theta_deg), math.radians(delta_deg),
                                            0.05)  # at top speed
        if gap_s > 0.0 and (theta_deg, delta_deg) == MOVES[-1]:
            g0 = rig.t + 0.78 * status.duration_s  # across the arrival
            gaps.append((g0, g0 + gap_s))
        rig.run_until(rig.t + status.duration_s + 0.3, on_imu)
    return max(fmag), skipped[0]


def test_a_gap_in_the_samples_mid_move_does_not_read_as_force() -> None:
    steady, _ = _fly(0.0)
    after_gaps, skipped = _fly(0.05)
    assert skipped >= 4  # the gap was there
    assert after_gaps < max(0.1, 1.5 * steady)
