"""`validate --scenario flight` (issue 12, item 4): the flight study on the rod twin, small."""

from __future__ import annotations

import json

import pytest

from estimation.validate import ImuNoiseModel, TensionNoiseModel
from estimation.validate_flight import (
    MOVE_KINDS,
    NO_ACCELEROMETER,
    PHANTOM_TARGET_N,
    FlightCondition,
    default_flight_specs,
    render_flight_report,
    run_flight_validation,
)
from payload_app import cli

QUIET_IMU = ImuNoiseModel(white_sigma_deg=0.0, mount_bias_deg=0.0, heading_drift_deg_per_min=0.0)
QUIET_SERVOS = TensionNoiseModel(white_sigma_n=0.0, offset_sigma_n=0.0)
LEVEL = FlightCondition("level hover (the noise floor)")
PITCH = FlightCondition("pitch +20°", pitch_deg=20.0)
PITCH_DOWN = FlightCondition("pitch −20°, a_x +3", pitch_deg=-20.0,
                             accel_world_mps2=(3.0, 0.0, 0.0))
ROLL = FlightCondition("roll +20°", roll_deg=20.0)
SPECS = default_flight_specs(5.0)
OBSERVER, OBSERVER_D, DIRECTIONAL, _PAPER, OBSERVER_MASSLESS, _D_MASSLESS = SPECS


def small(**kw):
    args = {"poses_deg": ((30.0, 0.0),), "conditions": (LEVEL, PITCH), "paper_cases": 0,
            "n_moves": 0, "tare_s": 0.1, "hold_s": 0.1, "ramp_s": 0.05,
            "specs": (OBSERVER, DIRECTIONAL, OBSERVER_MASSLESS)}
    args.update(kw)
    return run_flight_validation(**args)


@pytest.fixture(scope="module")
def result():
    """One pose with an in-plane and an across-plane tilt, one paper case under a tilt, one
    free move: every table of the report."""
    return small(conditions=(LEVEL, PITCH, ROLL), paper_cases=1,
                 row_conditions=(FlightCondition("level hover"), PITCH), n_moves=1,
                 theta_max_deg=5.0, settle_s=0.02, specs=(OBSERVER, DIRECTIONAL))


def test_the_report_has_every_table_with_its_rows_named(result):
    text = render_flight_report(result, png_name="f.png", json_name="f.json")
    for heading in ("## Summary against issue 12's targets",
                    "## Phantom force per condition", "## Phantom force per pose",
                    "## The paper's rows under tilt", "## Free moves at top speed"):
        assert heading in text
    for row in ("| observer (no prior) |", "| directional (direction known) |",
                "| pitch +20° | planar |", "| roll +20° | 3-D |", "| θ 30°, δ 0° |",
                "| inward | 45° | 0° | 0.170, -0.097 | pitch +20° |"):
        assert row in text, row
    assert "![flight validation](f.png)" in text


def test_the_figures_are_json_with_the_targets_and_every_part(result):
    figs = json.loads(json.dumps(result.figures()))
    assert figs["targets"] == {"phantom_n": 0.02, "row_error_norm_n": 0.03}
    ph = figs["phantom"]["observer (no prior)"]
    assert ph["in_plane"]["max_n"] is not None and ph["across_plane"]["max_n"] is not None
    assert set(ph["conditions"]) == {"level hover (the noise floor)", "pitch +20°", "roll +20°"}
    assert len(result.rows["directional (direction known)"]) == 5 * 2  # rows × tilts
    assert set(figs["free_moves"]["observer (no prior)"]) == set(MOVE_KINDS)
    assert figs["free_move_path"]["moves"] == 1


def test_a_massless_arm_reads_no_phantom_force_when_the_base_tilts():
    r = small(tip_mass_kg=0.0, imu=QUIET_IMU, tension=QUIET_SERVOS)
    for spec in (OBSERVER, DIRECTIONAL):
        assert r.phantom_figures(spec.label)[0] <= 1e-3


def test_a_tilted_accelerated_40_g_arm_reads_less_than_the_target():
    """Level tare, then pitch ±20° with and without 3 m/s² forward, the load in the bending
    plane: the product's self-load model leaves ≤ 0.02 N; a model without the tip mass reads
    the tip weight's change as force."""
    r = small(conditions=(LEVEL, PITCH, PITCH_DOWN), imu=QUIET_IMU, tension=QUIET_SERVOS)
    for spec in (OBSERVER, DIRECTIONAL):
        worst = r.phantom_figures(spec.label, ramp=None)[0]
        assert worst <= PHANTOM_TARGET_N, f"{spec.label}: {worst:.4f} N"
    assert r.phantom_figures(OBSERVER_MASSLESS.label, condition=PITCH.name)[0] > 0.05


def test_the_run_is_deterministic_for_a_seed():
    a = small(conditions=(PITCH,), specs=(OBSERVER,), seed=3)
    b = small(conditions=(PITCH,), specs=(OBSERVER,), seed=3)
    assert a.phantom == b.phantom


def test_validate_flight_writes_the_report_json_and_figure(tmp_path, monkeypatch, capsys):
    from estimation import validate_flight

    real = validate_flight.run_flight_validation
    monkeypatch.setattr(validate_flight, "run_flight_validation",
                        lambda **kw: real(**{**kw, "poses_deg": ((20.0, 0.0),),
                                             "conditions": (PITCH,), "paper_cases": 0,
                                             "n_moves": 0, "tare_s": 0.05, "hold_s": 0.05,
                                             "ramp_s": 0.05, "specs": (OBSERVER,)}))
    out = tmp_path / "flight.md"
    assert cli.main(["validate", "--scenario", "flight", "--out", str(out)]) == 0
    figs = json.loads((tmp_path / "flight.json").read_text())
    assert figs["tip_mass_kg"] == pytest.approx(0.040)
    text = out.read_text()
    assert "`flight.json`" in text and "| pitch +20° |" in text
    assert "wrote" in capsys.readouterr().out


def test_the_tip_accelerometer_removes_the_tip_inertia_of_top_speed_moves():
    """Free moves at top speed accelerate the 40 g tip by up to ≈ 30 m/s²: without the tip
    accelerometer the estimators read that inertia as ≈ 1 N of force; with its reading in the
    samples they remove it, to the constant-curvature model's error on the rod twin."""
    r = small(n_moves=2, theta_max_deg=40.0, settle_s=0.05, conditions=(LEVEL,),
              imu=QUIET_IMU, tension=QUIET_SERVOS, specs=(OBSERVER_D, DIRECTIONAL))
    assert r.move_figures["tip_inertia_max_n"] > 0.5
    for spec in (OBSERVER_D, DIRECTIONAL):
        with_acc = max(r.moves[spec.label]["with tip inertia"])
        without = max(r.moves[spec.label][NO_ACCELEROMETER])
        assert without > 0.4, spec.label
        assert with_acc <= 0.25 * without, (spec.label, with_acc, without)
