"""A sample the app takes late, older than the newest servo reading (a backlog of IMU frames
after a stall, stamped on the IMU's own clock), is paired with where the pulleys were then:
between the previous reading and this one, with how far from that they can be. Extrapolated
back from a reading at rest on the goal, a sample from before the end of a move read the
last step of the move as force (issue 12: 0.41 N and a false contact in 200 tilted moves
through the app)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arm import ArmParams
from arm.controller import ControllerSnapshot, Mode, held_displacements_at
from arm.tendon_mapping import TendonMapping, actuator_displacements
from estimation.estimators import ForceEstimator, ForceSample
from estimation.force import tip_rotation_uv, unloaded_configuration_uv
from payload_app.force_estimate import held_uncertainty_at

MAPPING = TendonMapping()
P = ArmParams()
PRE = 1.0
HORIZON_S = 0.05
T_READ, T_PREV = 10.0, 9.98  # the reading at rest on the goal, the one before it (moving)


def _snap(q: tuple[float, ...], prev: tuple[float, ...] | None) -> ControllerSnapshot:
    """A reading at rest on its goal (no velocity), with the reading before it, if any."""
    return ControllerSnapshot(
        time_s=T_READ, mode=Mode.HOLD, commanded_psi=(0.0, 0.0), measured_psi=(0.0, 0.0),
        measured_residual_m=0.0, commanded_tendon_displacements_m=q,
        tendon_displacements_m=q, tendon_velocities_m_s=(0.0,) * 4, reading_time_s=T_READ,
        goal_tendon_displacements_m=q, tensions_n=None, servo_health={}, motion=None,
        deadline_misses=0, ticks=1, last_tick_s=0.0, faults=(),
        previous_reading_time_s=None if prev is None else T_PREV,
        previous_tendon_displacements_m=prev)


def _q(theta_deg: float, delta_deg: float) -> tuple[float, ...]:
    psi = np.array([math.radians(theta_deg), math.radians(delta_deg)])
    return tuple(float(x) for x in actuator_displacements(psi, P, pretension_n=PRE))


# the last control period of a move at top speed: the largest tendon step ≈ 0.8 of the
# motors' reach in 20 ms
Q_PREV, Q_END = _q(24.0, 30.0), _q(22.0, 30.0)


def test_the_steps_are_a_periods_worth_of_top_speed() -> None:
    step = np.abs(np.subtract(Q_END, Q_PREV)).max()
    assert 0.3 < step / (MAPPING.max_tendon_speed_m_s * (T_READ - T_PREV)) < 1.0


def test_a_sample_older_than_the_reading_is_brought_between_it_and_the_one_before() -> None:
    snap = _snap(Q_END, Q_PREV)
    mid = held_displacements_at(snap, 9.99, HORIZON_S)
    assert mid == pytest.approx([0.5 * (a + b) for a, b in zip(Q_PREV, Q_END, strict=True)])
    assert held_displacements_at(snap, 9.97, HORIZON_S) == pytest.approx(Q_PREV)  # before both
    sigma = held_uncertainty_at(snap, 9.99, HORIZON_S, MAPPING)
    assert sigma is not None
    step = np.abs(np.subtract(Q_END, Q_PREV))
    moved = step >= 2.0 * MAPPING.metres_per_tick
    assert moved.any()
    # between the readings and within the motors' reach back from the newer one: at most
    # the farther end of that interval from the midpoint
    reach = MAPPING.max_tendon_speed_m_s * 0.01
    want = np.where(moved, np.maximum(0.5 * step, np.minimum(step, reach) - 0.5 * step), 0.0)
    assert sigma.tolist() == pytest.approx(want.tolist())
    # at and after the reading, and without a previous reading, as before: exact at rest
    assert held_displacements_at(snap, 10.01, HORIZON_S) == Q_END
    assert held_uncertainty_at(snap, 10.01, HORIZON_S, MAPPING) is None
    assert held_displacements_at(_snap(Q_END, None), 9.99, HORIZON_S) == Q_END
    assert held_uncertainty_at(_snap(Q_END, None), 9.99, HORIZON_S, MAPPING) is None
    # long at rest (the previous reading the same): exact for an older sample too
    assert held_displacements_at(_snap(Q_END, Q_END), 9.99, HORIZON_S) == pytest.approx(Q_END)
    assert held_uncertainty_at(_snap(Q_END, Q_END), 9.99, HORIZON_S, MAPPING) is None


def _observed_force(snap: ControllerSnapshot, seen: float) -> float:
    """|F| the observer reads from one late sample at 9.985 s (a quarter of the way between the
    readings), the tip where the pulleys were ``seen`` of the way: the servo's path is not
    linear in time. Before it, 50 samples at rest before the move's last step."""
    est = ForceEstimator.create("observer", P, pretension_n=PRE)

    def sample(t: float, q_ref: tuple[float, ...], q_tip: tuple[float, ...],
               sigma: object = None) -> ForceSample:
        w_ref = unloaded_configuration_uv(q_ref, P)
        th = math.hypot(*w_ref)
        return ForceSample(t_s=t, R_world_tip=tip_rotation_uv(unloaded_configuration_uv(q_tip, P)),
                           psi_ref=np.array([th, math.atan2(w_ref[1], w_ref[0])]),
                           R_world_base=np.eye(3), tensions_n=None,
                           q_actuator_m=np.asarray(q_ref), q_actuator_sigma_m=sigma)  # type: ignore[arg-type]

    for i in range(50):
        est.update(sample(9.4 + 0.01 * i, Q_PREV, Q_PREV))
    q_tip = tuple(a + seen * (b - a) for a, b in zip(Q_PREV, Q_END, strict=True))
    q_ref = held_displacements_at(snap, 9.985, HORIZON_S)
    assert q_ref is not None
    out = est.update(sample(9.985, q_ref, q_tip,
                            held_uncertainty_at(snap, 9.985, HORIZON_S, MAPPING)))
    assert out.valid
    return float(np.linalg.norm(out.force_base_n))


def test_a_late_sample_from_before_the_end_of_a_move_reads_no_force() -> None:
    # the pulleys taken at rest on the goal: the step's last 0.8 reads as force at once (the
    # reference is exact at rest, so the force jump test follows it), 0.22 N
    before = _observed_force(_snap(Q_END, None), seen=0.2)
    after = _observed_force(_snap(Q_END, Q_PREV), seen=0.2)
    assert before > 0.15  # half the default contact threshold
    assert after < 0.01
