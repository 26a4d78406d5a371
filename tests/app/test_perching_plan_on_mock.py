"""The product's ArduPilot perching plan (``perching_mission``) flown by the mocked autopilot:
the perch starts in the hover at the approach point (a DO item), the contact comes on the way
in (here the emulated world's scripted base-frame bar), and the perch item at the perch point
joins that perch instead of starting another, then releases it before its time is up."""

from __future__ import annotations

from pathlib import Path

from payload_app.cmd_demo import DEMO_CONFIG
from payload_app.config import parse_config
from payload_app.demo_sitl import sitl_perch_mission
from payload_app.sim.mock_autopilot import Received
from testsupport.in_process import running_service
from testsupport.wait import wait_until


def _app_text(needle: str):  # type: ignore[no-untyped-def]
    def pred(r: Received) -> bool:
        m = r.msg
        return (m.get_type() == "STATUSTEXT" and m.get_srcComponent() == 191
                and needle in m.text)
    return pred


def test_the_perching_plan_perches_once_on_the_way_in_and_releases_in_the_perch_item(
        tmp_path: Path) -> None:
    data = {k: dict(v) for k, v in DEMO_CONFIG.items()}
    data["log"] = {**data["log"], "directory": str(tmp_path)}
    cfg = parse_config(data)
    mission = sitl_perch_mission(cfg)
    states: list[str] = []
    with running_service(cfg, nav_leg_s=2.5, tolerate_load=True) as r:
        r.service.on_perch_state.append(lambda s: states.append(s.name))
        ap = r.autopilot
        ap.load_mission(mission[1:])  # the mock keeps its own home as item 0
        assert ap.wait_for(_app_text(f"Mission: {len(mission)} items downloaded"), 15.0)
        ap.start_mission()
        joined = ap.wait_for(_app_text("goes on, release in"), 60.0)
        assert joined is not None, states
        wait_until(lambda: ap.mission_complete and states[-1:] == ["IDLE"], 90.0,
                   lambda: f"the mission complete, the perch IDLE: {states} "
                           f"{ap.statustexts[-5:]}")
    # one perch: started once (item 5, in the hover), perched before the perch item came
    assert states.count("DEPLOY") == 1, states
    assert states[:7] == ["DEPLOY", "APPROACH", "CONTACT", "PERCHED", "RELEASE", "STOW",
                          "IDLE"], states
    assert "PERCHED goes on" in joined.msg.text
