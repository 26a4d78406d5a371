import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arm import ArmParams
from estimation import ForceEstimator, ForceSample
from estimation.contact import ContactDetector
from estimation.force import jacobian_v_psi, jacobian_v_uv, tip_rotation_uv
from estimation.force_errors import InvalidSampleError, UnknownEstimatorError
from estimation.twin import rot_y, rot_z
from tests.estimation.cc_helpers import cc_equilibrium

P = ArmParams()
PRE = 5.0
PSI = np.array([math.radians(40), math.radians(25)])


def seen_projector(psi):
    J = jacobian_v_uv([psi[0] * math.cos(psi[1]), psi[0] * math.sin(psi[1])], P)
    Q, _ = np.linalg.qr(J)
    return Q @ Q.T


def samples_for(F, psi=PSI, n=60, direction=None, tensions=True):
    w, tau, q_a = cc_equilibrium(psi, np.asarray(F, dtype=float), P, PRE)
    R = tip_rotation_uv(w)
    return [ForceSample.make(0.01 * i, R, psi, tensions_n=tau if tensions else None,
                             q_actuator_m=q_a, direction_base=direction) for i in range(n)]


F_TEST = np.array([0.3, -0.1, -0.2])


def test_factory_knows_the_three_estimators_and_rejects_others():
    assert ForceEstimator.names() == ("directional", "observer", "paper")
    with pytest.raises(UnknownEstimatorError, match="choose one of"):
        ForceEstimator.create("magic", P)


def test_paper_recovers_the_in_plane_seen_part_of_a_small_force():
    # Along J_vθ the paper's K_θθ is right (both in-plane tendons taut, active term zero in
    # θθ); along J_vδ it misses the active term (τ = 0 in the paper), so only J_vθ is checked.
    F = 0.05 * F_TEST
    est = ForceEstimator.create("paper", P).run(samples_for(F))[-1]
    jt = jacobian_v_psi(PSI, P)[:, 0]
    jt /= np.linalg.norm(jt)
    assert jt @ est.force_base_n == pytest.approx(jt @ F, rel=0.03)


def test_directional_recovers_the_full_force_exactly_on_the_cc_model():
    d = F_TEST / np.linalg.norm(F_TEST)
    est = ForceEstimator.create("directional", P).run(samples_for(F_TEST, direction=d))[-1]
    assert est.valid
    # to the fixed point's tolerance: the across-plane column depends on the force too (the
    # rod's loaded shape), so f converges linearly, to 4e-9 N here
    assert est.force_base_n == pytest.approx(F_TEST, abs=1e-8)


def test_directional_without_a_direction_is_invalid_not_guessing():
    est = ForceEstimator.create("directional", P).update(samples_for(F_TEST, n=1)[0])
    assert not est.valid and "direction" in est.reason


def test_directional_gravity_prior_reports_the_hanging_mass():
    m = 0.05
    F = np.array([0.0, 0.0, m * 9.80665])  # base z = world down (NED), arm hanging
    est = ForceEstimator.create("directional", P, prior="gravity").run(samples_for(F))[-1]
    assert est.load_mass_kg == pytest.approx(m, rel=1e-6)


def test_observer_with_direction_recovers_the_full_force():
    d = F_TEST / np.linalg.norm(F_TEST)
    est = ForceEstimator.create("observer", P, pretension_n=PRE).run(
        samples_for(F_TEST, direction=d, n=150))[-1]
    assert est.force_base_n == pytest.approx(F_TEST, abs=0.01)


def test_observer_without_prior_recovers_the_seen_part_and_admits_the_unseen_one():
    est = ForceEstimator.create("observer", P).run(samples_for(F_TEST, n=150))[-1]
    Ps = seen_projector(PSI)
    # Without a prior the rod's shape and its across-plane column are taken under the known
    # self-load only (here none): the unseen in-plane part of F (a 0.2 N compression) bends
    # the truth's rod and softens it across the plane, which the seen part carries (0.011 N)
    assert Ps @ est.force_base_n == pytest.approx(Ps @ F_TEST, abs=0.015)
    n = np.linalg.svd(Ps)[0][:, -1]  # the unseen direction
    assert n @ est.covariance_n2 @ n > 1.0  # N², i.e. σ ≥ 1 N: honestly unknown
    err = est.force_base_n - F_TEST
    assert np.all(np.abs(err) <= 2 * est.sigma_n())


def test_observer_uses_tensions_alone_when_the_imu_is_frozen_wrong():
    # IMU says "unloaded", tensions say "loaded": with tiny tension noise the filter follows them.
    _w, tau, q_a = cc_equilibrium(PSI, F_TEST, P, PRE)
    R_unloaded = tip_rotation_uv([PSI[0] * math.cos(PSI[1]), PSI[0] * math.sin(PSI[1])])
    est_t = ForceEstimator.create("observer", P, imu_sigma_deg=50.0, tension_sigma_n=0.01)
    samples = [ForceSample.make(0.01 * i, R_unloaded, PSI, tensions_n=tau, q_actuator_m=q_a)
               for i in range(150)]
    last = est_t.run(samples)[-1]
    Ps = seen_projector(PSI)
    assert Ps @ last.force_base_n == pytest.approx(Ps @ F_TEST, abs=0.02)


@pytest.mark.parametrize("name", ["paper", "directional", "observer"])
def test_straight_pose_gives_finite_output(name):
    psi0 = np.array([0.0, 0.0])
    R = tip_rotation_uv([0.01, 0.0])
    est = ForceEstimator.create(name, P, prior=("base", [1, 0, 0])) if name != "paper" else \
        ForceEstimator.create(name, P)
    out = [est.update(ForceSample.make(0.01 * i, R, psi0)) for i in range(5)][-1]
    assert np.isfinite(out.force_base_n).all() and np.isfinite(out.covariance_n2).all()


def test_observer_axial_force_is_unseen_at_the_straight_pose():
    est = ForceEstimator.create("observer", P)
    out = [est.update(ForceSample.make(0.01 * i, np.eye(3), [0.0, 0.0])) for i in range(50)][-1]
    assert out.covariance_n2[2, 2] > 1.0
    assert out.covariance_n2[0, 0] < 1e-3


@pytest.mark.parametrize("name", ["paper", "observer"])
def test_moving_base_with_an_unloaded_tip_reports_no_contact(name):
    rng = np.random.default_rng(5)
    est = ForceEstimator.create(name, P)
    det = ContactDetector(0.3, 0.15)
    R_base_tip = tip_rotation_uv([PSI[0] * math.cos(PSI[1]), PSI[0] * math.sin(PSI[1])])
    for i in range(300):
        t = 0.01 * i
        R_wb = rot_z(0.8 * math.sin(t)) @ rot_y(0.4 * math.sin(2 * t)) @ rot_z(0.2 * t)
        noise = rot_z(rng.normal(scale=1e-3)) @ rot_y(rng.normal(scale=1e-3))
        s = ForceSample.make(t, R_wb @ R_base_tip @ noise, PSI, R_world_base=R_wb)
        out = est.update(s)
        assert det.update(out) is None
        assert out.magnitude_n < 0.1
    assert not det.in_contact


def test_tare_removes_a_constant_imu_mounting_bias():
    F = np.array([0.2, 0.0, -0.1])
    samples0 = samples_for([0.0, 0.0, 0.0], n=10)
    samples1 = samples_for(F, n=10)
    B = rot_y(math.radians(2.0)) @ rot_z(math.radians(1.0))

    def biased(ss):
        return [ForceSample.make(s.t_s, s.R_world_tip @ B, s.psi_ref,
                                 q_actuator_m=s.q_actuator_m) for s in ss]

    est = ForceEstimator.create("directional", P, prior=("base", F / np.linalg.norm(F)))
    assert est.run(biased(samples1))[-1].force_base_n != pytest.approx(F, abs=0.05)
    est.tare(biased(samples0))
    assert est.run(biased(samples1))[-1].force_base_n == pytest.approx(F, abs=1e-6)


def test_malformed_samples_raise_specific_errors():
    with pytest.raises(InvalidSampleError, match="rotation"):
        ForceSample.make(0.0, 2 * np.eye(3), [0.1, 0.0])
    with pytest.raises(InvalidSampleError, match="psi_ref"):
        ForceSample.make(0.0, np.eye(3), [0.1])
    with pytest.raises(InvalidSampleError, match="direction"):
        ForceSample.make(0.0, np.eye(3), [0.1, 0.0], direction_base=[0, 0, 0])


def test_estimator_is_built_from_the_config_section():
    from estimation.estimators import estimator_from_config

    est = estimator_from_config({"kind": "directional", "prior_base": [1, 0, 0],
                                 "average_n": 2, "contact_on_threshold_n": 0.5}, P)
    assert est.name == "directional" and est.average_n == 2


@pytest.mark.parametrize("section, match", [
    ({"kind": "nope"}, r"estimator\.kind"),
    ({"kind": "paper", "prior": "gravity"}, r"estimator\.prior"),
    ({"kind": "observer", "tension_sigma_n": -1.0}, "tension_sigma_n"),
])
def test_bad_estimator_config_names_the_key(section, match):
    from estimation.estimators import estimator_from_config

    with pytest.raises(ValueError, match=match):
        estimator_from_config(section, P)


def test_observer_axial_uncertainty_grows_as_the_arm_straightens():
    sig_z = []
    for theta in (0.6, 0.2, 0.05, 0.0):
        psi = np.array([theta, 0.0])
        R = tip_rotation_uv([theta, 0.0])
        est = ForceEstimator.create("observer", P)
        out = est.run([ForceSample.make(0.01 * i, R, psi) for i in range(30)])[-1]
        sig_z.append(out.sigma_n()[2])
    assert all(a < b for a, b in itertools.pairwise(sig_z))
    assert sig_z[-1] > 1.0


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-np.pi, np.pi), st.floats(-np.pi, np.pi),
                          st.floats(-np.pi, np.pi)), min_size=1, max_size=8),
       st.floats(0.0, 1.5), st.floats(-np.pi, np.pi), st.booleans())
def test_observer_output_is_finite_for_any_orientation_sequence(rvs, theta, delta, tensions):
    est = ForceEstimator.create("observer", P)
    for i, (a, b, c) in enumerate(rvs):
        R = rot_z(a) @ rot_y(b) @ rot_z(c)
        out = est.update(ForceSample.make(0.01 * i, R, [theta, delta],
                                          tensions_n=[5.0, 0.0, 30.0, 2.0] if tensions
                                          else None))
        assert np.isfinite(out.force_base_n).all()
        assert np.isfinite(out.covariance_n2).all()


def test_sample_from_a_base_frame_orientation_equals_the_world_form():
    R_wb = rot_z(0.7) @ rot_y(0.2)
    R_bt = tip_rotation_uv([0.3, 0.1])
    a = ForceSample.make(0.0, R_wb @ R_bt, PSI, R_world_base=R_wb)
    b = ForceSample.from_base(0.0, R_bt, PSI)
    assert a.R_base_tip == pytest.approx(b.R_base_tip, abs=1e-12)
