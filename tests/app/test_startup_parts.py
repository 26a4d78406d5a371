"""Start-up steps of payload_app.startup on their own: the arm brought to rest (a stand-in
controller), the estimator EST_KIND swaps in. No service, no servos, no link (the servo
bring-up itself, open_servos, runs in every test that starts the service)."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import pytest

from estimation.estimators import ForceEstimator
from payload_app.assembly import StartupError
from payload_app.cmd_demo import demo_config
from payload_app.startup import bring_arm_to_rest, estimator_of_kind


class Controller:
    """Reads the arm bent by ``theta_deg`` (None: no reading); its stow finishes unless
    ``stuck``."""

    def __init__(self, theta_deg: float | None, *, stuck: bool = False) -> None:
        self.theta_deg = theta_deg
        self.stuck = stuck
        self.stows: list[float] = []
        self.waited: list[int] = []

    def snapshot(self) -> Any:
        psi = None if self.theta_deg is None else (math.radians(self.theta_deg), 0.0)
        return SimpleNamespace(measured_psi=psi)

    def stow(self, move_time_s: float) -> Any:
        self.stows.append(move_time_s)
        return SimpleNamespace(motion_id=len(self.stows))

    def wait_motion(self, motion_id: int, timeout_s: float) -> None:
        if self.stuck:
            raise TimeoutError(f"motion {motion_id} did not finish in {timeout_s} s")
        self.waited.append(motion_id)


def test_an_arm_at_rest_stays_and_a_bent_or_unread_one_is_stowed() -> None:
    at_rest = Controller(0.5)
    bring_arm_to_rest(at_rest, 1.5)  # type: ignore[arg-type]
    assert at_rest.stows == []
    for theta_deg in (20.0, None):
        bent = Controller(theta_deg)
        bring_arm_to_rest(bent, 1.5)  # type: ignore[arg-type]
        assert bent.stows == [1.5] and bent.waited == [1]


def test_an_arm_that_cannot_be_brought_to_rest_fails_the_servos_step() -> None:
    controller = Controller(20.0, stuck=True)
    with pytest.raises(StartupError, match=r"^servos: cannot bring the arm to rest"):
        bring_arm_to_rest(controller, 1.5)  # type: ignore[arg-type]
    assert controller.stows == [1.5]


def test_an_estimator_of_another_kind_is_built_or_refused(tmp_path) -> None:
    cfg = demo_config(str(tmp_path))
    est = estimator_of_kind(cfg, "paper", ())
    assert isinstance(est, ForceEstimator) and type(est) is not type(
        ForceEstimator.create(cfg.estimator.kind, cfg.arm))
    assert estimator_of_kind(cfg, "no such kind", ()) is None
