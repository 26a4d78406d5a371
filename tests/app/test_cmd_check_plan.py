"""`continuum-payload check-plan`: the shipped plans are clean, a bad one is named."""

from __future__ import annotations

from pathlib import Path

import pytest

from payload_app.cli import main

PLANS = Path(__file__).resolve().parents[2] / "configs" / "missions"


@pytest.mark.parametrize("name", ["perch.plan", "perch.waypoints"])
def test_the_example_plans_check_clean(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check-plan", str(PLANS / name)]) == 0
    out = capsys.readouterr().out
    assert "item 5: ARM_PERCH" in out and "item 7: ARM_PERCH" in out and "problem" not in out


def test_a_plan_that_does_not_survive_ardupilot_is_named(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.waypoints"
    bad.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t-35.3\t149.1\t584\t1\n"
                   "1\t0\t2\t42702\t36\t300\t0.3\t30\t0\t0\t0\t1\n")
    assert main(["check-plan", str(bad)]) == 2
    out = capsys.readouterr().out
    assert "timeout 300 s" in out and "44 s" in out


def test_an_unreadable_plan_exits_2(tmp_path: Path) -> None:
    (tmp_path / "x.plan").write_text("{")
    assert main(["check-plan", str(tmp_path / "x.plan")]) == 2
