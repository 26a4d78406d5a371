"""Our MAVExplorer graphs load and plot the way MAVExplorer does it.

MAVExplorer.py imports wx at its top, so it cannot be imported here; its own graph loading
functions (``load_graph_xml``, ``expression_ok``, ``have_graph``, ``xml_unescape``) are taken
from the installed MAVExplorer.py by name (its source, parsed with ``ast``) and run unchanged.
The log is opened as its ``loadfile`` does, and each graph's data is computed with MAVProxy's
own ``grapher.MavGraph`` as ``Graph_UI.display_graph`` does (Agg backend instead of wx)."""

from __future__ import annotations

import ast
import copy
import shutil
import sysconfig
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from mavlink_bridge.dialect import MAVEXPLORER_GRAPHS
from payload_app.perch import PerchState
from testsupport.flight_logs import PEAK_N, write_flight


def _mavexplorer_script() -> Path | None:
    found = shutil.which("MAVExplorer.py")
    if found:
        return Path(found)
    p = Path(sysconfig.get_path("scripts")) / "MAVExplorer.py"
    return p if p.exists() else None


SCRIPT = _mavexplorer_script()
pytestmark = pytest.mark.skipif(
    SCRIPT is None, reason='MAVProxy (MAVExplorer.py) is not installed (pip install --no-deps '
    '"mavproxy>=1.8.70")')
FUNCTIONS = ("xml_unescape", "have_graph", "expression_ok", "load_graph_xml")


def mavexplorer_loader(msgs: dict[str, Any]) -> Any:
    """MAVExplorer's own load_graph_xml, bound to a minimal ``mestate`` holding ``msgs``."""
    from lxml import objectify
    from MAVProxy.modules.lib.graphdefinition import GraphDefinition
    from pymavlink import mavutil

    assert SCRIPT is not None
    tree = ast.parse(SCRIPT.read_text(encoding="utf-8"))
    defs = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name in FUNCTIONS]
    assert sorted(d.name for d in defs) == sorted(FUNCTIONS), "MAVExplorer.py changed"
    env: dict[str, Any] = {
        "objectify": objectify, "mavutil": mavutil, "GraphDefinition": GraphDefinition,
        "mestate": SimpleNamespace(graphs=[], status=SimpleNamespace(msgs=msgs))}
    exec(compile(ast.Module(body=defs, type_ignores=[]), str(SCRIPT), "exec"), env)
    return env["load_graph_xml"]


@pytest.fixture
def tlog(tmp_path: Path) -> Path:
    return write_flight(tmp_path)["tlog"]


def test_mavexplorer_lists_every_graph_for_a_payload_tlog(tlog: Path) -> None:
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(tlog), notimestamps=False, zero_time_base=False,
                                      progress_callback=lambda _pct: None)
    load_graph_xml = mavexplorer_loader(copy.copy(mlog.messages))
    # MAVExplorer reads the files of ~/.mavproxy with open(file).read(): a str
    graphs = load_graph_xml(MAVEXPLORER_GRAPHS.read_text(), str(MAVEXPLORER_GRAPHS))
    names = sorted(g.name for g in graphs)
    assert names == ["Continuum/ARM_CONT contact and perch state",
                     "Continuum/ARM_FMAG force magnitude",
                     "Continuum/ARM_FORCE tip force vector",
                     "Continuum/ARM_THETA and ARM_DELTA bending"]
    assert all(g.description.strip() for g in graphs)


def test_a_tlog_without_our_telemetry_lists_none_of_them(tmp_path: Path) -> None:
    from pymavlink import mavutil

    from mavlink_bridge import dialect

    m = dialect.load()
    path = tmp_path / "autopilot-only.tlog"
    mav = m.MAVLink(None, 1, 1)
    path.write_bytes(b"".join((1_790_000_000_000_000 + i).to_bytes(8, "big")
                              + m.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(mav)
                              for i in range(3)))
    mlog = mavutil.mavlink_connection(str(path), notimestamps=False, zero_time_base=False,
                                      progress_callback=lambda _pct: None)
    load_graph_xml = mavexplorer_loader(copy.copy(mlog.messages))
    assert load_graph_xml(MAVEXPLORER_GRAPHS.read_text(), str(MAVEXPLORER_GRAPHS)) == []


def test_each_graph_plots_the_flight(tlog: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MPLBACKEND", "Agg")  # grapher picks WXAgg unless told
    from MAVProxy.modules.lib import grapher
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(tlog), notimestamps=False, zero_time_base=False,
                                      progress_callback=lambda _pct: None)
    load_graph_xml = mavexplorer_loader(copy.copy(mlog.messages))
    mlog.flightmode_list()
    series: dict[str, list[float]] = {}
    for g in load_graph_xml(MAVEXPLORER_GRAPHS.read_text(), str(MAVEXPLORER_GRAPHS)):
        mg = grapher.MavGraph()
        mg.add_mav(copy.copy(mlog))
        for f in g.expression.split():
            mg.add_field(f)
        mg.process([], mlog._flightmodes)
        for label, y in zip(mg.custom_labels, mg.y, strict=True):
            series[label] = y
    assert min(series["Fx_N"]) == pytest.approx(-PEAK_N, abs=0.01)
    assert max(series["Fz_N"]) == pytest.approx(0.2 * PEAK_N, abs=0.01)
    assert max(series["theta_deg"]) == pytest.approx(30.0) and max(series["delta_deg"]) == 0.0
    assert sorted(set(series["contact"])) == [0.0, 1.0]
    # a perch without an abort: every state but ABORT
    assert sorted(set(series["perch_state"])) == [s for s in PerchState if s != PerchState.ABORT]
    assert max(series["Fmag_N"]) == pytest.approx(PEAK_N * 1.02, abs=0.01)
    assert series["true_N"] == []  # SIM_FTRU: the demo's only
