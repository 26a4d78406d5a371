"""A plan written by `continuum-payload plan` uploads to the autopilot and reads back with the
same payload actions: against the mocked autopilot always, against ArduCopter SITL when
``ARDUPILOT_SITL_BIN`` is set (that half skips with the reason otherwise). What comes back is
written as a plan again and `check-plan` finds nothing in it."""

from __future__ import annotations

from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.commands import CMD_ARM_MODE, CMD_ARM_PERCH
from payload_app.cli import main
from payload_app.mission_plans import (
    load_plan,
    payload_actions,
    same_actions,
    to_qgc_plan,
)
from sitl_tests import ardupilot as ap
from sitl_tests.test_mission_storage_sitl import mock_peer, sitl_peer  # noqa: F401 (fixtures)


@pytest.mark.parametrize("peer", ["mock_peer", "sitl_peer"])
@pytest.mark.parametrize("suffix", [".plan", ".waypoints"])
def test_a_written_plan_survives_the_autopilots_storage(
        peer: str, suffix: str, tmp_path: Path, request: pytest.FixtureRequest,
        capsys: pytest.CaptureFixture[str]) -> None:
    g = request.getfixturevalue(peer).gcs
    out = tmp_path / "perch"
    assert main(["plan", "--bar-lat", str(ap.HOME[0] + 0.0001), "--bar-lon", str(ap.HOME[1]),
                 "--bar-alt-m", "5", "--heading-deg", "0", "--perch-time-s", "25",
                 "--threshold-n", "0.35", "--approach-theta-deg", "30", "--autopilot",
                 "ardupilot", "--out", str(out)]) == 0
    written = load_plan(out.with_name("perch" + suffix))
    assert main(["check-plan", str(out.with_name("perch" + suffix))]) == 0

    assert ap.upload(g, written) == mav.MAV_MISSION_ACCEPTED
    stored = [it for it, _current in ap.download(g)]

    assert [it.command for it in stored] == [it.command for it in written]
    assert [(it.x, it.y) for it in stored[1:]] == [(it.x, it.y) for it in written[1:]]
    before = payload_actions(written, theta_max_deg=90.0)
    after = payload_actions(stored, theta_max_deg=90.0)
    # the perch start in the hover, the perch item at the perch point, the stow at the landing
    assert [(a.seq, a.command) for a in after] == [
        (5, CMD_ARM_PERCH), (7, CMD_ARM_PERCH), (10, CMD_ARM_MODE)]
    assert same_actions(before, after)
    assert after[0].hold_s is None and after[0].params[1] == pytest.approx(0.35, rel=1e-3)
    assert after[1].hold_s == 25.0 and after[1].params[1] == pytest.approx(0.35, rel=1e-3)
    assert stored[4].command == mav.MAV_CMD_DO_CHANGE_SPEED and stored[4].param2 == \
        pytest.approx(0.2)  # the slow final leg survives too

    back = tmp_path / "downloaded.plan"
    back.write_text(to_qgc_plan(stored, autopilot="ardupilot"), encoding="utf-8")
    capsys.readouterr()
    assert main(["check-plan", str(back)]) == 0, capsys.readouterr().out
