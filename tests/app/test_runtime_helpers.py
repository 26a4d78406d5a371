"""Small pure pieces of the runtime: the force low-pass, the contact flag, config adapters."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from estimation.contact import ContactDetector
from mavlink_bridge.params import ParamStore
from payload_app.cmd_demo import DEMO_CONFIG
from payload_app.config import PARAM_TABLE, parse_config
from payload_app.force_estimate import LowPass3
from payload_app.loop_stats import LoopStats
from payload_app.startup import bridge_config, config_values_for_params
from payload_app.telemetry import sample_log_columns

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def test_the_low_pass_follows_a_step_with_its_time_constant() -> None:
    lp = LowPass3(cutoff_hz=1.0)
    lp(0.0, np.zeros(3))
    tau = 1.0 / (2 * math.pi)
    y = lp(tau, np.array([1.0, 0.0, 0.0]))
    assert y[0] == pytest.approx(1 - math.exp(-1), rel=1e-9)


def test_the_contact_flag_needs_the_debounce_and_has_hysteresis() -> None:
    c = ContactDetector(0.3, 0.15, debounce_on_s=0.1, debounce_off_s=0.1)
    assert c.update_value(0.0, 0.5) is None and not c.in_contact
    assert c.update_value(0.11, 0.5) is not None and c.in_contact
    c.update_value(0.2, 0.2)  # between thresholds: stays in contact
    assert c.in_contact
    c.update_value(0.3, 0.1)
    c.update_value(0.41, 0.1)
    assert not c.in_contact


def test_an_invalid_estimate_does_not_change_the_contact_flag() -> None:
    c = ContactDetector(0.3, 0.15, debounce_on_s=0.0, debounce_off_s=0.0)
    c.update_value(0.0, 5.0, valid=False)
    c.update_value(0.1, float("nan"))
    assert not c.in_contact


def test_every_parameter_gets_its_value_from_our_config() -> None:
    values = config_values_for_params(parse_config({}))
    assert {s.config_key for s in PARAM_TABLE} <= set(values)
    store = ParamStore(PARAM_TABLE, config_values=values)
    assert store.get("PERCH_GRIP_TH") == 80.0


def test_auto_system_id_and_commanders_reach_the_bridge_config() -> None:
    cfg = parse_config({"mavlink": {"allowed_commanders": ["255:190", "250"]}})
    b = bridge_config(cfg, "tcp:127.0.0.1:5762")
    assert b.system_id is None and b.connection == "tcp:127.0.0.1:5762"
    assert [(c.system_id, c.component_id) for c in b.allowed_commanders] == [(255, 190),
                                                                           (250, 0)]


def test_the_sample_log_starts_with_the_estimators_log_columns() -> None:
    cols = sample_log_columns(4)
    assert cols[:3] == ["t_s", "q_world_imu_w", "q_world_imu_x"]
    assert "theta_ref_rad" in cols and "tension_3_n" in cols and cols[-1] == "delta_meas_rad"
    # rows are joined with "," unquoted: no name (and no number) may need CSV quoting
    assert all(not set(c) & set(',"\n\r') for c in cols)


def test_the_demo_config_file_is_the_packaged_one_the_demo_reads() -> None:
    """One file: ``configs/demo.toml`` links to ``payload_app/demo.toml``, which the demo
    parses and the wheel ships (hatch takes every file of the packages it lists)."""
    from payload_app import cmd_demo
    packaged = Path(cmd_demo.__file__).with_name(cmd_demo.DEMO_CONFIG_TOML)
    assert (CONFIGS / "demo.toml").resolve() == packaged.resolve()
    pyproject = tomllib.loads((CONFIGS.parent / "pyproject.toml").read_text(encoding="utf-8"))
    assert packaged.parent.name in pyproject["tool"]["hatch"]["build"]["targets"]["wheel"][
        "packages"]
    assert tomllib.loads(packaged.read_text(encoding="utf-8")) == DEMO_CONFIG


def test_a_late_or_long_iteration_is_a_deadline_miss() -> None:
    s = LoopStats("x", 0.01)
    s.record(0.0, 0.001, 0.002)
    s.record(0.01, 0.018, 0.0225)
    r = s.report()
    assert r.iterations == 2 and r.deadline_misses == 1
    assert r.jitter_max_ms == pytest.approx(8.0)


def test_the_accelerometer_is_requested_only_for_an_arm_with_mass() -> None:
    assert not bridge_config(parse_config({})).request_acceleration
    for key in ("tip_mass_kg", "backbone_mass_kg"):
        assert bridge_config(parse_config({"arm": {key: 0.02}})).request_acceleration
