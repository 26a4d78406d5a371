"""The service gets the base's acceleration from the autopilot (issue 12): an arm with a tip
mass, the demo's emulated rig, the mocked autopilot flying a 3 m leg, with HIGHRES_IMU or, for
an ArduPilot built without it, SCALED_IMU. The acceleration the estimator was given is in the
sample log; when the autopilot stops sending it, the service
says so and the samples carry none (the covariance widens), never a stale value."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from estimation.replay import read_log_arrays
from payload_app.cmd_demo import demo_config
from payload_app.runtime import PayloadService
from payload_app.sim.mock_autopilot import MockAutopilot
from payload_app.sim.vehicle_motion import HoverMotion
from testsupport.in_process import running_service
from testsupport.wait import wait_until

LEG_S = 2.0
LEG_M = (3.0, 0.0, 0.0)  # north: up to 3.7 m/s² forward, then as much braking


@pytest.fixture
def flying(tmp_path: Path, request: pytest.FixtureRequest
           ) -> Iterator[tuple[PayloadService, MockAutopilot, Path]]:
    """The service against the mock; ``indirect`` param False: an ArduPilot without
    HIGHRES_IMU (boards of ≤ 1 MB flash)."""
    cfg = demo_config(str(tmp_path))
    cfg = dataclasses.replace(cfg, arm=dataclasses.replace(cfg.arm, tip_mass_kg=0.040))
    with running_service(cfg, gcs=(), motion=HoverMotion(wobble_deg=1.0),
                         highres_imu=getattr(request, "param", True)) as (service, ap, _guard):
        yield service, ap, tmp_path


def _samples(log_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    logs = sorted(log_dir.glob("continuum-samples-*.csv"))
    assert logs, "no sample log"
    arr = read_log_arrays(logs[-1])
    assert arr.accel_world_mps2 is not None, "the sample log has no acceleration columns"
    return arr.t_s, arr.accel_world_mps2


@pytest.mark.parametrize("flying", [True, False], indirect=True,
                         ids=["HIGHRES_IMU", "SCALED_IMU fallback"])
def test_the_estimator_gets_the_vehicles_acceleration_during_a_leg(flying) -> None:
    service, ap, log_dir = flying
    host_minus_ap = time.monotonic() - ap.now()
    t0 = ap.now() + 0.5
    ap.set_motion(HoverMotion(wobble_deg=1.0, approach=(t0, t0 + LEG_S, LEG_M)))
    wait_until(lambda: ap.now() > t0 + LEG_S + 0.5, 20.0, "the leg flown")
    assert service.status().accel_input == "ok"
    # taken in (how many is a rate: a loaded machine takes fewer, as the logged count below)
    assert service.run_summary()["accel_samples"]["accepted"] >= 5
    asked = {int(r.msg.param1) for r in list(ap.received) if r.msg.get_type() == "COMMAND_LONG"
             and r.msg.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL}
    fallback = mav.MAVLINK_MSG_ID_HIGHRES_IMU not in ap.streamable
    assert (mav.MAVLINK_MSG_ID_SCALED_IMU in asked) == fallback
    service.stop()  # flushes the sample log
    t_s, a = _samples(log_dir)
    during = (t_s - host_minus_ap > t0) & (t_s - host_minus_ap < t0 + LEG_S)
    got = a[during]
    got = got[np.isfinite(got).all(axis=1)]
    # enough to compare with the truth; how many a loaded machine logs is a rate, not asserted
    # (10 under a CPU hog per core in fresh-clone run 40)
    assert len(got) >= 5, f"{len(got)} samples with an acceleration during the leg"
    truth = np.array([ap.motion.state(t - host_minus_ap).accel_ned_mps2
                      for t in t_s[during][np.isfinite(a[during]).all(axis=1)]])
    assert np.abs(got[:, 0]).max() > 2.5  # the leg's forward acceleration reached the samples
    # the same acceleration, within what the stream's timing and SCALED_IMU's whole mG allow
    # (median: robust to a late sample on a busy machine)
    assert float(np.median(np.linalg.norm(got - truth, axis=1))) < 0.3


def test_a_stopped_accelerometer_stream_is_announced_and_samples_then_carry_none(
        flying) -> None:
    service, ap, log_dir = flying
    wait_until(lambda: service.status().accel_input == "ok", 10.0, "the accelerometer input ok")
    since = time.monotonic()
    ap.stop_stream(mav.MAVLINK_MSG_ID_HIGHRES_IMU)
    wait_until(lambda: "stale" in service.status().accel_input, 10.0,
               "the accelerometer input stale")
    stopped = time.monotonic()
    said = ap.wait_for(lambda r: r.msg.get_type() == "STATUSTEXT"
                       and "Accel input stale" in r.msg.text, 10.0, since_s=since)
    assert said is not None
    assert service.ready  # a missing acceleration widens the covariance; nothing stops
    time.sleep(0.5)
    service.stop()
    t_s, a = _samples(log_dir)
    after = t_s > stopped + 0.05
    # every sample logged after the stream stopped carries none (how many a 0.5 s wait logs
    # is the machine's timing: 1 in a fresh-clone run at load 4.5)
    assert after.sum() >= 1 and np.isnan(a[after]).all()
    assert np.isfinite(a[t_s < since]).all(axis=1).sum() >= 10
