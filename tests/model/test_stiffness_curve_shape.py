"""The stiffness plot's caption says how each curve really goes with θ."""

from __future__ import annotations

import numpy as np

from arm import ArmParams
from arm.report import curve_shape, loading_stiffness_curve


def test_a_rising_curve_is_called_rising() -> None:
    assert curve_shape(np.array([0.0, 45.0, 90.0]), np.array([40.0, 45.0, 51.0])) == \
        "rises with θ"


def test_with_1_n_pretension_the_inward_curve_peaks_near_18_deg_and_is_lowest_near_51() -> None:
    c = loading_stiffness_curve(ArmParams(), pretension_n=1.0)
    text = curve_shape(c.theta_deg, c.inward_n_per_m)
    assert text.startswith("not monotonic: peaks at θ ≈ 18°")
    assert "lowest at θ ≈ 51°" in text
    assert "rises with θ" not in text
