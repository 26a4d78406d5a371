"""The observer's blind direction (the force J_v cannot see at the current pose) holds no
estimate: whatever the arm saw while bent, nothing stays behind once it is straight again."""

from __future__ import annotations

import math

import numpy as np

from arm import ArmParams
from estimation import ForceEstimator, ForceSample
from estimation.force import tip_rotation_uv
from tests.estimation.cc_helpers import cc_equilibrium

P = ArmParams()
PRE = 5.0


def _samples(psi, F, t0: float, n: int) -> list[ForceSample]:
    w, tau, q_a = cc_equilibrium(np.asarray(psi), np.asarray(F, dtype=float), P, PRE)
    R = tip_rotation_uv(w)
    return [ForceSample.make(t0 + 0.01 * i, R, psi, tensions_n=tau, q_actuator_m=q_a)
            for i in range(n)]


def test_a_perch_and_stow_leaves_no_force_behind() -> None:
    # deploy (bent, no load) -> contact (bent, a force in and out of the plane) -> release
    # -> stow (straight, no load): the demo's perch, where |F| used to stay at 0.077 N axial
    est = ForceEstimator.create("observer", P, pretension_n=PRE)
    t = 0.0
    path = []
    for k in range(1, 11):  # deploy in steps to 40°
        path += _samples([math.radians(4.0 * k), math.radians(25)], [0, 0, 0], t, 10)
        t += 0.1
    path += _samples([math.radians(40), math.radians(25)], [0.4, -0.3, -0.5], t, 150)
    t += 1.5
    for k in range(10, -1, -1):  # release and stow, unloaded
        path += _samples([math.radians(4.0 * k), math.radians(25)], [0, 0, 0], t, 10)
        t += 0.1
    path += _samples([0.0, 0.0], [0, 0, 0], t, 100)
    last = est.run(path)[-1]
    assert np.linalg.norm(last.force_base_n) < 1e-3  # was 0.012 N here before the fix
