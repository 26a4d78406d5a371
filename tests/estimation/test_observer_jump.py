"""The observer's force jump test: a contact is followed in the sample after it starts, while
the IMU's noise and a reference the sample says is uncertain read as no jump (issue 12's
contact latency)."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from arm import ArmParams
from estimation import ForceEstimator, ForceSample
from estimation.force import tip_rotation_uv
from tests.estimation.cc_helpers import cc_equilibrium

P = ArmParams()
PRE = 1.0
PSI = np.array([math.radians(25.0), math.radians(40.0)])
#: a contact against the bending direction, in the bending plane (as the contact pushes)
PUSH = -0.5 * np.array([math.cos(PSI[1]), math.sin(PSI[1]), 0.0])


def _samples(F, t0: float, n: int, rng: np.random.Generator, noise_deg: float,
             **extra: object) -> list[ForceSample]:
    w, tau, q_a = cc_equilibrium(PSI, np.asarray(F, dtype=float), P, PRE)
    R = tip_rotation_uv(w)
    out = []
    for i in range(n):
        dR = Rotation.from_rotvec(rng.normal(0.0, math.radians(noise_deg), 3)).as_matrix()
        out.append(ForceSample.make(t0 + 0.01 * i, R @ dR, PSI, tensions_n=tau,
                                    q_actuator_m=q_a, **extra))  # type: ignore[arg-type]
    return out


def _step(jump_chi2: float | None, loaded: int):
    """The observer's estimates through 100 samples at rest, then ``loaded`` under PUSH."""
    rng = np.random.default_rng(5)
    opts = {} if jump_chi2 is None else {"jump_chi2": jump_chi2}
    est = ForceEstimator.create("observer", P, pretension_n=PRE, **opts)
    path = _samples([0, 0, 0], 0.0, 100, rng, 0.05) + _samples(PUSH, 1.0, loaded, rng, 0.05)
    return est, [e.force_base_n for e in est.run(path)[100:]]


def test_a_contact_is_followed_in_the_sample_after_it_starts() -> None:
    _, settled = _step(0.0, 400)  # the slow walk's own fixed point, long after
    target = settled[-1]
    est, jumped = _step(None, 3)
    assert est.jumps >= 1
    # the first sample linearises at the unloaded pose; the next has the force
    assert np.linalg.norm(jumped[1] - target) < 0.03
    _, walked = _step(0.0, 3)
    assert np.linalg.norm(walked[1] - target) > 0.1  # the walk alone: still far behind


def test_the_imus_noise_alone_is_no_jump() -> None:
    rng = np.random.default_rng(11)
    est = ForceEstimator.create("observer", P, pretension_n=PRE)  # imu_sigma_deg 0.1
    est.run(_samples([0, 0, 0], 0.0, 3000, rng, 0.1))
    # χ²(2) over 20: e^-10 per sample, ≈ 0.14 expected in 3000
    assert est.jumps <= 1


def test_a_reference_the_sample_says_is_uncertain_is_no_jump() -> None:
    rng = np.random.default_rng(3)
    at_rest = _samples([0, 0, 0], 0.0, 100, rng, 0.05)
    last = at_rest[-1]
    misread = last.q_actuator_m.copy()  # type: ignore[union-attr]
    misread[0] += 1.0e-3  # a reading 1 mm off (a stalled control loop's)
    for sigma, jumps in ((None, 1), (np.full(4, 1.0e-3), 0)):
        est = ForceEstimator.create("observer", P, pretension_n=PRE)
        est.run(at_rest)
        est.update(ForceSample.make(last.t_s + 0.01, last.R_world_tip, PSI,
                                    tensions_n=last.tensions_n, q_actuator_m=misread,
                                    q_actuator_sigma_m=sigma))
        assert est.jumps == jumps


def test_no_jump_is_tested_where_the_arms_mass_is_not_measured() -> None:
    """A tip mass read without its accelerometer, or a massive arm without the base's
    acceleration: that load is in the reported covariance only, not the filter's, so a
    ringing tip or a gust would read as jumps."""
    massive = ArmParams(tip_mass_kg=0.04)

    def jumps(accel: bool, tip_accelerometer: bool) -> int:
        rng = np.random.default_rng(5)
        est = ForceEstimator.create("observer", massive, pretension_n=PRE)
        for s in _samples([0, 0, 0], 0.0, 100, rng, 0.05) + _samples(PUSH, 1.0, 3, rng, 0.05):
            R = s.R_world_tip
            est.update(ForceSample.make(
                s.t_s, R, PSI, tensions_n=s.tensions_n, q_actuator_m=s.q_actuator_m,
                accel_world_mps2=np.zeros(3) if accel else None,
                specific_force_tip_mps2=(R.T @ np.array([0.0, 0.0, -9.80665])
                                         if tip_accelerometer else None)))
        return est.jumps

    assert jumps(accel=True, tip_accelerometer=True) >= 1
    assert jumps(accel=True, tip_accelerometer=False) == 0
    assert jumps(accel=False, tip_accelerometer=True) == 0
