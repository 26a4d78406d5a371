"""`continuum-payload gcs`: its exit codes and its views, without a link (the end-to-end tests
are sitl_tests/test_gcs_client.py)."""

from __future__ import annotations

import io
import math

from rich.console import Console

from mavlink_bridge.api import CommandResult, Health
from mavlink_bridge.ground_protocol import ArmTelemetry
from payload_app.cmd_gcs import ProgressView, exit_code, status_line, status_table
from payload_app.perch import PerchState


def snapshot(**changes: object) -> ArmTelemetry:
    fields: dict[str, object] = dict(
        force_base_n=(0.1, -0.2, 0.3), fmag_n=0.37, contact=True, theta_deg=40.0,
        delta_deg=-90.0, perch_state=PerchState.PERCHED, health=Health.ACTIVE, system_id=1,
        component_id=191, telemetry_age_s=0.1, heartbeat_age_s=0.4, messages_in=120, drops=0,
        complete=True)
    fields.update(changes)
    return ArmTelemetry(**fields)  # type: ignore[arg-type]


def test_exit_codes_are_ten_plus_the_mav_result_and_zero_for_accepted() -> None:
    assert exit_code(CommandResult.ACCEPTED) == 0
    assert [exit_code(r) for r in CommandResult if r is not CommandResult.ACCEPTED] == [
        11, 12, 13, 14, 15, 16]
    assert exit_code(None) == 1


def test_the_status_line_shows_state_angles_force_and_contact() -> None:
    line = status_line(snapshot())
    assert line.startswith("1:191 ACTIVE")
    assert "perch=PERCHED" in line and "theta/delta 40.0/-90.0 deg" in line
    assert "F [0.10, -0.20, 0.30] N |F| 0.37 N contact=1" in line


def test_what_was_never_heard_shows_as_not_available() -> None:
    line = status_line(snapshot(theta_deg=math.nan, fmag_n=math.nan, health=None))
    assert "unknown" in line and "theta/delta n/a/" in line and "|F| n/a N" in line


def test_the_live_table_has_every_field_and_the_last_messages() -> None:
    console = Console(file=io.StringIO(), width=120, record=True)
    console.print(status_table(snapshot(heartbeat_age_s=5.0), ["Perch: CONTACT -> PERCHED"],
                               "udpin:0.0.0.0:14550"))
    text = console.export_text()
    for needle in ("ACTIVE", "PERCHED (4)", "40.0° / -90.0°", "+0.10, -0.20, +0.30", "0.37 N",
                   "YES", "silent", "Perch: CONTACT -> PERCHED"):
        assert needle in text, needle


def test_progress_off_a_terminal_is_one_line_per_report() -> None:
    out = io.StringIO()
    progress = ProgressView("perch", out, plain=False)
    progress(10)
    progress(30)
    progress.close()
    assert out.getvalue().splitlines() == ["perch: in progress 10 %", "perch: in progress 30 %"]
