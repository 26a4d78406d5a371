import io
import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from arm import ArmParams
from estimation import ForceEstimator, ForceSample
from estimation.force import estimate_force_paper, tip_rotation_uv
from estimation.force_errors import LogFormatError
from estimation.replay import (
    R_from_quat_wxyz,
    SampleLogWriter,
    quat_wxyz_from_R,
    read_log_arrays,
    read_sample_log,
    read_tlog,
    replay_paper_batch,
    samples_from_tlog,
)
from estimation.twin import rot_y, rot_z
from payload_app import cli

P = ArmParams()


def make_samples(n=20):
    rng = np.random.default_rng(7)
    out = []
    for i in range(n):
        w = np.array([0.5, 0.1]) + rng.normal(scale=0.02, size=2)
        R_wb = rot_z(0.1 * i) @ rot_y(0.05)
        out.append(ForceSample.make(0.01 * i, R_wb @ tip_rotation_uv(w), [0.5, 0.2],
                                    R_world_base=R_wb,
                                    tensions_n=[5.0, 4.0, 3.0, 2.0] if i % 2 else None,
                                    direction_base=[1.0, 0.0, 0.0] if i == 3 else None,
                                    accel_world_mps2=[0.1 * i, -1.0, 0.5] if i % 3 else None,
                                    specific_force_tip_mps2=([0.3, -0.2 * i, 9.8] if i % 4
                                                             else None),
                                    q_actuator_m=[1e-3 * i, 0.0, -1e-3, 2e-3] if i % 5 else None,
                                    q_actuator_sigma_m=([1e-4, 2e-4, 0.0, 3e-5 * i]
                                                        if i % 5 and i % 2 else None)))
    return out


def test_quaternion_conversion_is_wxyz_and_round_trips():
    assert R_from_quat_wxyz(np.array([math.cos(0.25), 0, 0, math.sin(0.25)])) == \
        pytest.approx(rot_z(0.5))
    R = rot_z(2.0) @ rot_y(-1.0)
    assert R_from_quat_wxyz(quat_wxyz_from_R(R)) == pytest.approx(R, abs=1e-12)


def test_written_log_reads_back_as_the_same_samples():
    buf = io.StringIO()
    samples = make_samples()
    with SampleLogWriter(buf) as w:
        for s in samples:
            w.write(s)
    back = read_sample_log(io.StringIO(buf.getvalue()))
    assert len(back) == len(samples)
    for a, b in zip(samples, back, strict=True):
        assert b.R_base_tip == pytest.approx(a.R_base_tip, abs=1e-12)
        assert (b.tensions_n is None) == (a.tensions_n is None)
        assert (b.direction_base is None) == (a.direction_base is None)
        if a.accel_world_mps2 is None:  # unknown or stale stays unknown, never a = 0
            assert b.accel_world_mps2 is None
        else:
            np.testing.assert_array_equal(b.accel_world_mps2, a.accel_world_mps2)
        if a.specific_force_tip_mps2 is None:  # no reading stays none (the fallback model)
            assert b.specific_force_tip_mps2 is None
        else:
            np.testing.assert_array_equal(b.specific_force_tip_mps2, a.specific_force_tip_mps2)
        for got, want in ((b.q_actuator_m, a.q_actuator_m),  # an exact reading stays exact
                          (b.q_actuator_sigma_m, a.q_actuator_sigma_m)):
            if want is None:
                assert got is None
            else:
                np.testing.assert_array_equal(got, want)


def test_batch_paper_replay_equals_per_sample_estimates():
    buf = io.StringIO()
    with SampleLogWriter(buf) as w:
        for s in make_samples():
            w.write(s)
    arr = read_log_arrays(io.StringIO(buf.getvalue()))
    batch = replay_paper_batch(arr, P)
    for i, s in enumerate(make_samples()):
        assert batch[i] == pytest.approx(estimate_force_paper(s.R_base_tip, s.psi_ref, P),
                                         abs=1e-12)


@pytest.mark.parametrize("text, match", [
    ("", "empty"),
    ("t_s,theta_ref_rad\n", "delta_ref_rad"),
    ("t_s,theta_ref_rad,delta_ref_rad\n0,0,0\n", "orientation"),
    ("t_s,q_world_imu_w,q_world_imu_x,q_world_imu_y,q_world_imu_z,theta_ref_rad,delta_ref_rad\n"
     "0,1,0,0,0,abc,0\n", "line 2, column theta_ref_rad"),
    ("t_s,q_world_imu_w,q_world_imu_x,q_world_imu_y,q_world_imu_z,theta_ref_rad,delta_ref_rad\n"
     "0,0,0,0,0,0,0\n", "quaternion"),
])
def test_bad_logs_raise_log_format_errors_that_say_what_is_wrong(text, match):
    with pytest.raises(LogFormatError, match=match):
        read_log_arrays(io.StringIO(text))


def _tlog_bytes(records):
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    out = b""
    for t, msg in records:
        out += struct.pack(">Q", int(t * 1e6)) + msg.pack(mav)
    return out


def test_tlog_replay_reconstructs_the_measured_configuration(tmp_path):
    recs = []
    for i in range(30):
        t = 1000.0 + 0.1 * i
        theta = 30.0 if i < 10 else 32.0
        recs.append((t, mavlink2.MAVLink_attitude_quaternion_message(
            int(i * 100), 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0, 0, 0, 0])))
        recs.append((t, mavlink2.MAVLink_named_value_float_message(int(i), b"ARM_THETA",
                                                                   theta)))
        recs.append((t, mavlink2.MAVLink_named_value_float_message(int(i), b"ARM_DELTA", 0.0)))
    path = tmp_path / "flight.tlog"
    path.write_bytes(_tlog_bytes(recs))
    records = read_tlog(path)
    assert len(records) == 30
    samples = samples_from_tlog(records, tare_s=0.5)
    assert samples[0].psi_ref[0] == pytest.approx(math.radians(30.0), abs=1e-6)
    est = ForceEstimator.create("paper", P, average_n=1).run(samples)
    assert np.linalg.norm(est[0].force_base_n) < 1e-4
    assert est[-1].force_base_n[0] > 0.05  # bent further by 2° → inward force


def test_estimate_command_replays_a_csv_log_to_a_csv(tmp_path):
    log = tmp_path / "log.csv"
    with SampleLogWriter(log) as w:
        for s in make_samples():
            w.write(s)
    out = tmp_path / "forces.csv"
    assert cli.main(["estimate", str(log), "--estimator", "observer", "--out", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert lines[0].startswith("t_s,force_x_n") and len(lines) == 21


def test_estimate_command_reports_bad_usage_with_exit_code_2(tmp_path, capsys):
    assert cli.main(["estimate", str(tmp_path / "missing.csv")]) == 2
    assert "no such log file" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s\n1\n")
    assert cli.main(["estimate", str(bad)]) == 2
    assert cli.main(["estimate", str(bad), "--estimator", "nope"]) == 2


def test_empty_cells_mean_not_measured_in_hand_written_logs():
    text = ("t_s,q_world_imu_w,q_world_imu_x,q_world_imu_y,q_world_imu_z,theta_ref_rad,"
            "delta_ref_rad,tension_0_n,tension_1_n,tension_2_n,tension_3_n\n"
            "0.0,1,0,0,0,0.1,0,,,,\n"
            "0.01,1,0,0,0,0.1,0,5,5,5,5\n")
    samples = read_sample_log(io.StringIO(text))
    assert samples[0].tensions_n is None
    assert samples[1].tensions_n == pytest.approx([5, 5, 5, 5])


def test_columns_the_app_appends_are_ignored_even_when_not_numbers():
    text = ("t_s,q_world_imu_w,q_world_imu_x,q_world_imu_y,q_world_imu_z,theta_ref_rad,"
            "delta_ref_rad,fx_n,note\n"
            "0.0,1,0,0,0,0.1,0,0.5,\"tare, then load\"\n"
            "0.01,1,0,0,0,0.1,0,0.6,ok\n")
    samples = read_sample_log(io.StringIO(text))
    assert len(samples) == 2 and samples[1].t_s == pytest.approx(0.01)
