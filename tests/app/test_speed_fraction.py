"""``servos.speed_fraction`` reaches the running service's controller: a move asked faster than
the servos can follow is stretched to the configured share of the XL430's no-load speed (the
README's remedy for an arm whose tip mass reads as force in top-speed moves)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from continuum_payload.schema import ConfigError
from payload_app.cmd_demo import demo_config
from payload_app.config import parse_config
from testsupport.in_process import running_service


def _top_speed_move_s(tmp_path: Path, speed_fraction: float | None) -> float:
    cfg = demo_config(str(tmp_path))
    if speed_fraction is not None:
        cfg = dataclasses.replace(
            cfg, servos=dataclasses.replace(cfg.servos, speed_fraction=speed_fraction))
    with running_service(cfg, tolerate_load=True) as (service, _ap, _guard):
        assert service.controller is not None
        status = service.controller.set_configuration(math.radians(40.0), 0.0, 0.01)
        return status.duration_s


def test_a_lower_speed_fraction_stretches_a_top_speed_move(tmp_path: Path) -> None:
    default = _top_speed_move_s(tmp_path / "a", None)  # 0.8 of the no-load speed
    slow = _top_speed_move_s(tmp_path / "b", 0.4)
    assert default > 0.05  # stretched from the 0.01 s asked
    assert slow == pytest.approx(2.0 * default, rel=1e-6)


@pytest.mark.parametrize("value", [0.0, 1.5, -0.2])
def test_a_speed_fraction_outside_0_1_is_refused_naming_the_key(value: float) -> None:
    with pytest.raises(ConfigError, match=r"servos\.speed_fraction"):
        parse_config({"servos": {"speed_fraction": value}})
