import numpy as np
import pytest

from estimation.contact import ContactDetector
from estimation.estimators import ForceEstimate
from estimation.force_errors import InvalidSampleError


def est(t, f, valid=True):
    return ForceEstimate(t, np.array([f, 0.0, 0.0]), np.eye(3) * 1e-4, valid, np.zeros(2))


def feed(det, seq, dt=0.01, t0=0.0):
    events = []
    for i, f in enumerate(seq):
        ev = det.update(est(t0 + i * dt, f))
        if ev:
            events.append(ev)
    return events


def test_contact_starts_only_after_the_debounce_time():
    det = ContactDetector(0.3, 0.15, debounce_on_s=0.05)
    assert feed(det, [0.5] * 5) == []  # 0.04 s above threshold
    ev = feed(det, [0.5] * 2, t0=0.05)
    assert len(ev) == 1 and ev[0].in_contact


def test_a_spike_shorter_than_the_debounce_is_ignored():
    det = ContactDetector(0.3, 0.15, debounce_on_s=0.05)
    assert feed(det, [0.0, 0.6, 0.6, 0.0, 0.0, 0.6, 0.0]) == []


def test_hysteresis_keeps_contact_between_the_thresholds():
    det = ContactDetector(0.3, 0.15, debounce_on_s=0.0, debounce_off_s=0.0)
    feed(det, [0.4])
    assert det.in_contact
    feed(det, [0.2] * 20, t0=0.1)
    assert det.in_contact
    ev = feed(det, [0.1], t0=1.0)
    assert ev and not ev[0].in_contact


def test_invalid_estimates_do_not_advance_the_debounce():
    det = ContactDetector(0.3, 0.15, debounce_on_s=0.05)
    for i in range(20):
        assert det.update(est(i * 0.01, 1.0, valid=False)) is None
    assert not det.in_contact
    assert det.invalid_for_s == float("inf")


def test_direction_mode_uses_the_component_along_the_normal():
    det = ContactDetector(0.3, 0.15, debounce_on_s=0.0, direction_base=[0, 1, 0])
    feed(det, [5.0])  # all along x: no contact along y
    assert not det.in_contact


def test_thresholds_without_hysteresis_are_rejected():
    with pytest.raises(InvalidSampleError, match="hysteresis"):
        ContactDetector(0.2, 0.2)


def test_detector_is_built_from_the_contact_keys_of_the_config():
    from estimation.contact import contact_detector_from_config

    det = contact_detector_from_config({"kind": "paper", "contact_on_threshold_n": 0.8,
                                        "contact_off_threshold_n": 0.4})
    assert (det.on_threshold_n, det.off_threshold_n) == (0.8, 0.4)
    with pytest.raises(InvalidSampleError, match=r"estimator\.contact_on_n"):
        contact_detector_from_config({"contact_on_n": 1.0})


def est_with_sigma(t, f, sigma, valid=True):
    return ForceEstimate(t, np.array([f, 0.0, 0.0]), np.eye(3) * sigma**2, valid, np.zeros(2))


def test_a_confident_contact_turns_on_after_the_fast_debounce():
    det = ContactDetector(0.3, 0.15, debounce_on_s=0.15, fast_sigma=4.0, fast_debounce_s=0.01)
    # 0.5 N with σ 0.02 N: its lower bound 0.42 N clears 0.3 N
    assert det.update(est_with_sigma(0.0, 0.5, 0.02)) is None
    ev = det.update(est_with_sigma(0.01, 0.5, 0.02))
    assert ev is not None and ev.in_contact and ev.t_s == 0.01


def test_the_same_force_with_a_wide_sigma_waits_for_the_slow_debounce():
    # a free move's estimate: as large, but the estimator says how unsure it is
    det = ContactDetector(0.3, 0.15, debounce_on_s=0.15, fast_sigma=4.0, fast_debounce_s=0.01)
    events = [det.update(est_with_sigma(i * 0.01, 0.5, 0.1)) for i in range(15)]
    assert not any(events) and not det.in_contact
    ev = det.update(est_with_sigma(0.15, 0.5, 0.1))
    assert ev is not None and ev.in_contact


def test_a_single_confident_sample_is_not_a_contact():
    det = ContactDetector(0.3, 0.15, debounce_on_s=0.15, fast_sigma=4.0, fast_debounce_s=0.01)
    assert det.update(est_with_sigma(0.0, 0.8, 0.01)) is None
    assert det.update(est_with_sigma(0.01, 0.0, 0.01)) is None
    assert det.update(est_with_sigma(0.02, 0.8, 0.01)) is None  # the fast timer restarted
    assert not det.in_contact


def test_the_fast_path_off_keeps_the_slow_debounce():
    det = ContactDetector(0.3, 0.15, debounce_on_s=0.05, fast_sigma=0.0)
    assert [det.update(est_with_sigma(i * 0.01, 5.0, 1e-4)) for i in range(5)] == [None] * 5
    assert det.update(est_with_sigma(0.05, 5.0, 1e-4)) is not None


def test_the_fast_path_does_not_speed_up_the_release():
    det = ContactDetector(0.3, 0.15, debounce_on_s=0.0, debounce_off_s=0.1, fast_sigma=4.0)
    det.update(est_with_sigma(0.0, 1.0, 0.01))
    assert det.in_contact
    events = [det.update(est_with_sigma(0.01 * (i + 1), 0.0, 0.01)) for i in range(9)]
    assert not any(events) and det.in_contact


def test_an_invalid_estimate_restarts_the_fast_timer():
    det = ContactDetector(0.3, 0.15, debounce_on_s=1.0, fast_sigma=4.0, fast_debounce_s=0.02)
    det.update(est_with_sigma(0.0, 0.5, 0.01))
    det.update(est_with_sigma(0.01, 0.5, 0.01, valid=False))
    assert det.update(est_with_sigma(0.02, 0.5, 0.01)) is None
    assert det.update(est_with_sigma(0.03, 0.5, 0.01)) is None
    assert det.update(est_with_sigma(0.04, 0.5, 0.01)) is not None


def test_the_sigma_is_taken_along_the_force_and_along_a_given_direction():
    from estimation.contact import measured_with_sigma

    C = np.diag([0.01**2, 2.0**2, 0.05**2])  # y unseen
    assert measured_with_sigma([0.5, 0.0, 0.0], C) == pytest.approx((0.5, 0.01))
    f, s = measured_with_sigma([0.3, 0.4, 0.0], C)  # partly along the unseen axis
    assert f == pytest.approx(0.5) and s == pytest.approx(np.sqrt(0.36e-4 + 0.64 * 4.0))
    assert measured_with_sigma([0.0, 0.0, 0.0], C) == (0.0, float("inf"))
    f, s = measured_with_sigma([0.1, 0.0, 0.2], C, direction=[0.0, 0.0, 1.0])
    assert (f, s) == pytest.approx((0.2, 0.05))


def test_the_fast_keys_come_from_the_config():
    from estimation.contact import contact_detector_from_config

    det = contact_detector_from_config({"contact_fast_sigma": 3.0,
                                        "contact_fast_debounce_s": 0.02})
    assert (det.fast_sigma, det.fast_debounce_s) == (3.0, 0.02)
    with pytest.raises(InvalidSampleError, match="fast_sigma"):
        ContactDetector(fast_sigma=-1.0)


def test_only_a_validated_covariance_with_the_tip_inertia_measured_is_trusted_at_once():
    from arm import ArmParams
    from estimation.estimators import ForceEstimator, ForceSample

    R = np.eye(3)
    plain = ForceSample.make(0.0, R, [0.0, 0.0])
    with_accel = ForceSample.make(0.0, R, [0.0, 0.0], specific_force_tip_mps2=[0.0, 0.0, -9.8])
    massless, tipped = ArmParams(), ArmParams(tip_mass_kg=0.04)
    assert ForceEstimator.create("observer", massless).covariance_trusted(plain)
    observer = ForceEstimator.create("observer", tipped)
    assert observer.covariance_trusted(with_accel)
    # a tip mass read without its accelerometer: its ringing after a move is in no covariance
    assert not observer.covariance_trusted(plain)
    # the paper's covariance is not validated to bound its error (its free moves read 0.6 N)
    assert not ForceEstimator.create("paper", massless).covariance_trusted(with_accel)
