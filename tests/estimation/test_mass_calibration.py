"""calibrate-mass (issue 12): the tip mass of an arm nobody weighed, from a log of the unloaded
arm at several tilts and poses. Synthetic logs come from the elastica rod twin (not the model
the calibration fits) with the BNO08x's noise and a constant IMU mounting bias."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from arm import ArmParams
from estimation.estimators import ForceEstimator, ForceSample
from estimation.mass_calibration import MassCalibrationError, calibrate_tip_mass
from estimation.replay import SampleLogWriter
from estimation.selfload import specific_load_base
from estimation.twin import RodTwin, rot_y
from payload_app import cli

P0 = ArmParams()
PRETENSION_N = 0.5
BIAS = Rotation.from_rotvec(np.radians([0.8, -1.5, 1.1])).as_matrix()  # IMU mounting error
#: 40 g within 3 g (7.5 %). The fit reads ≈ 38 g: the mass with which the constant-curvature
#: model (the estimators' model) reproduces the rod's response to tilt, ±0.2 g of noise.
TOLERANCE_KG = 0.003


def twin_log(tip_mass_kg: float, *, thetas_deg=(0.0, 25.0, 45.0), deltas_deg=(0.0, 180.0),
             pitches_deg=(-20.0, -10.0, 0.0, 10.0, 20.0), per_pose: int = 8,
             noise_deg: float = 0.1, seed: int = 1) -> list[ForceSample]:
    """The unloaded arm's IMU log at each pose × base pitch (pitch about the base y axis, in
    the bending plane of δ = 0°/180°, where the planar twin applies)."""
    truth = dataclasses.replace(P0, tip_mass_kg=tip_mass_kg)
    twin = RodTwin(truth, pretension_n=PRETENSION_N)
    rng = np.random.default_rng(seed)
    out: list[ForceSample] = []
    t = 0.0
    for th in thetas_deg:
        for de in deltas_deg:
            psi = np.radians([th, de])
            q = twin.actuator_commands(psi)
            for pitch in pitches_deg:
                R_wb = rot_y(math.radians(pitch))
                F = tip_mass_kg * np.array(specific_load_base(R_wb))
                R_bt = twin.solve(psi, F).R_base_tip @ BIAS
                for _ in range(per_pose):
                    noise = Rotation.from_rotvec(
                        rng.normal(0.0, math.radians(noise_deg), 3)).as_matrix()
                    out.append(ForceSample.make(t, R_wb @ R_bt @ noise, psi,
                                                R_world_base=R_wb, q_actuator_m=q))
                    t += 0.01
    return out


def test_a_40_g_tip_mass_is_recovered_from_tilts_and_poses_of_the_rod_twin() -> None:
    cal = calibrate_tip_mass(twin_log(0.040), P0, pretension_n=PRETENSION_N)
    assert abs(cal.tip_mass_kg - 0.040) <= TOLERANCE_KG, cal
    assert cal.tip_mass_sigma_kg < 0.001  # the noise's share: small against the tolerance
    # the constant mounting bias comes out as a tare would find it
    np.testing.assert_allclose(cal.bias_rotvec_rad, Rotation.from_matrix(BIAS).as_rotvec(),
                               atol=math.radians(0.3))
    assert cal.rms_residual_deg < 0.3


def test_tilting_a_straight_arm_alone_is_enough() -> None:
    cal = calibrate_tip_mass(twin_log(0.040, thetas_deg=(0.0,), deltas_deg=(0.0,),
                                      per_pose=20), P0, pretension_n=PRETENSION_N)
    assert abs(cal.tip_mass_kg - 0.040) <= TOLERANCE_KG, cal


def test_the_calibrated_mass_leaves_the_estimators_a_few_mn_of_phantom_force() -> None:
    """Tare level, pitch ±20°, no contact, on the rod twin: the model's statics are the rod's
    (estimation.rodshape), so the true 40 g leaves ≈ 0.03 mN and the calibrated mass ≈ 1 mN
    (≤ 6 mN asserted for both; with the CC arc's statics the true mass left 15 mN)."""
    cal = calibrate_tip_mass(twin_log(0.040), P0, pretension_n=PRETENSION_N)

    def worst(mass_kg: float) -> float:
        model = dataclasses.replace(P0, tip_mass_kg=mass_kg)
        out = []
        for th, de, pitch in [(0, 0, 20), (30, 0, -20), (30, 180, 20), (45, 0, 20)]:
            pose = {"thetas_deg": (th,), "deltas_deg": (de,), "noise_deg": 0.0}
            est = ForceEstimator.create("observer", model, pretension_n=PRETENSION_N)
            est.tare(twin_log(0.040, pitches_deg=(0.0,), per_pose=5, **pose))
            e = est.run(twin_log(0.040, pitches_deg=(pitch,), per_pose=30, **pose))[-1]
            out.append(float(np.linalg.norm(e.force_base_n)))
        return max(out)

    calibrated, true = worst(cal.tip_mass_kg), worst(0.040)
    assert calibrated <= 0.006 and true <= 0.006, (calibrated, true)


def test_a_massless_tip_reads_about_zero() -> None:
    cal = calibrate_tip_mass(twin_log(0.0), P0, pretension_n=PRETENSION_N)
    assert abs(cal.tip_mass_kg) <= 0.001, cal


def test_a_log_at_one_tilt_and_one_pose_is_refused_with_what_to_record() -> None:
    samples = twin_log(0.040, thetas_deg=(30.0,), deltas_deg=(0.0,), pitches_deg=(0.0,),
                       per_pose=50)
    with pytest.raises(MassCalibrationError, match="tilting the airframe"):
        calibrate_tip_mass(samples, P0, pretension_n=PRETENSION_N)


def _write(path: Path, samples: list[ForceSample]) -> None:
    with SampleLogWriter(path) as w:
        for s in samples:
            w.write(s)


def test_the_calibrate_mass_command_prints_the_tip_mass_key(tmp_path: Path, capsys) -> None:
    log = tmp_path / "tilts.csv"
    _write(log, twin_log(0.040, per_pose=4))
    cfg = tmp_path / "arm.toml"
    cfg.write_text(f"[servos]\npretension_n = {PRETENSION_N}\n")
    assert cli.main(["calibrate-mass", str(log), "--config", str(cfg)]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.startswith("tip_mass_kg = "))
    assert abs(float(line.split("=")[1].split("#")[0]) - 0.040) <= TOLERANCE_KG, out


def test_the_calibrate_mass_command_refuses_a_log_that_cannot_show_the_mass(
        tmp_path: Path, capsys) -> None:
    log = tmp_path / "level.csv"
    _write(log, twin_log(0.040, thetas_deg=(30.0,), deltas_deg=(0.0,), pitches_deg=(0.0,),
                         per_pose=20))
    assert cli.main(["calibrate-mass", str(log)]) == 2
    err = capsys.readouterr().err
    assert "calibrate-mass" in err and "tilting the airframe" in err
    assert cli.main(["calibrate-mass", str(tmp_path / "missing.csv")]) == 2
