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
