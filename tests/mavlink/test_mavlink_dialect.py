"""Our XML dialect: ids that collide with nothing, names, generated code in sync."""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pymavlink

from mavlink_bridge import dialect

DEFS = Path(pymavlink.__file__).parent / "dialects" / "v20"


def message_ids(xml: Path, seen: set[Path] | None = None) -> dict[int, str]:
    """Message ids of a dialect and everything it includes."""
    seen = seen if seen is not None else set()
    if xml in seen:
        return {}
    seen.add(xml)
    root = ET.parse(xml).getroot()
    out: dict[int, str] = {}
    for inc in root.findall("include"):
        out.update(message_ids(xml.parent / (inc.text or "").strip(), seen))
    for msg in root.iter("message"):
        out[int(msg.get("id", "-1"))] = msg.get("name", "")
    return out


def own_messages() -> dict[int, str]:
    root = ET.parse(dialect.XML_PATH).getroot()
    return {int(msg.get("id", "-1")): msg.get("name", "") for msg in root.iter("message")}


def test_our_message_ids_collide_with_nothing_in_common_or_ardupilotmega() -> None:
    ours = own_messages()
    assert ours == {31010: "ARM_STATUS", 80: "COMMAND_CANCEL", 397: "COMPONENT_METADATA"}
    for base in ("common.xml", "ardupilotmega.xml"):
        theirs = message_ids(DEFS / base)
        assert not set(ours) & set(theirs), base
        assert not set(ours.values()) & set(theirs.values()), base


def test_command_ids_are_the_user_commands_of_common() -> None:
    mod = dialect.load()
    assert [mod.ARM_CMD_SET_CONFIGURATION, mod.ARM_CMD_SET_TIP_POSITION, mod.ARM_CMD_PERCH,
            mod.ARM_CMD_TARE, mod.ARM_CMD_MODE] == [
        mod.MAV_CMD_USER_1, mod.MAV_CMD_USER_2, mod.MAV_CMD_USER_3, mod.MAV_CMD_USER_4,
        mod.MAV_CMD_USER_5]
    common_cmds = set(re.findall(r'<entry value="(\d+)" name="MAV_CMD_',
                                 (DEFS / "common.xml").read_text()))
    assert str(mod.ARM_CMD_CONTROL) not in common_cmds


def test_command_ids_are_the_numbers_interfaces_md_gives() -> None:
    # INTERFACES.md's numbers, typed on purpose: this file is the one place that holds the
    # dialect to the contract, so the literal scan below exempts it (and only it)
    mod = dialect.load()
    assert [mod.ARM_CMD_SET_CONFIGURATION, mod.ARM_CMD_SET_TIP_POSITION, mod.ARM_CMD_PERCH,
            mod.ARM_CMD_TARE, mod.ARM_CMD_MODE] == [31010, 31011, 31012, 31013, 31014]


REPO = Path(__file__).resolve().parents[2]
#: every folder of Python that speaks MAVLink: the product, its tests, their support, benchmarks
PYTHON_FOLDERS = ("continuum_payload", "arm", "estimation", "mavlink_bridge", "payload_app",
                  "testsupport", "tests", "sitl_tests", "benchmarks")
MAVLINK_NAME = re.compile(r"^_?(MAV_|MAVLINK_MSG_ID_|MSG_ID_|CMD_ARM_|ARM_CMD_)")


def _int_literal(node: ast.expr) -> int | None:
    if isinstance(node, ast.Constant) and type(node.value) is int:
        return node.value
    return None


def hand_typed_numbers(source: str, our_ids: set[int]) -> list[tuple[int, str, int]]:
    """(line, name, value) of each name bound to an int literal (module or class level, also
    in a tuple assignment) that is a MAVLink number: named like one (``MAV_…``, ``MSG_ID_…``,
    ``CMD_ARM_…``), or one of our dialect's command ids whatever its name."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Assign):
            pairs: list[tuple[ast.expr, ast.expr]] = []
            for target in node.targets:
                if isinstance(target, ast.Tuple) and isinstance(node.value, ast.Tuple):
                    pairs += zip(target.elts, node.value.elts, strict=False)
                else:
                    pairs.append((target, node.value))
        elif isinstance(node, ast.AnnAssign) and node.value is not None:
            pairs = [(node.target, node.value)]
        else:
            continue
        for target, value in pairs:
            number = _int_literal(value)
            name = target.id if isinstance(target, ast.Name) else (
                target.attr if isinstance(target, ast.Attribute) else "")
            if number is not None and name and (MAVLINK_NAME.match(name) or number in our_ids):
                found.append((target.lineno, name, number))
    return found


def test_the_finder_finds_hand_typed_numbers() -> None:
    src = ("MAV_CMD_DO_GRIPPER = 211\nARM_PERCH, WP = 31012, 16\nclass A:\n"
           "    command_id: int = 31010\nMSG_ID_X = m.MAVLINK_MSG_ID_X\nTIMEOUT_S = 511\n")
    assert hand_typed_numbers(src, {31010, 31012}) == [
        (1, "MAV_CMD_DO_GRIPPER", 211), (2, "ARM_PERCH", 31012), (4, "command_id", 31010)]


def literal_ids(source: str, our_ids: set[int]) -> list[tuple[int, float]]:
    """(line, value) of each number literal (int or float, anywhere in the code: a call's
    argument, a tuple, a comparison) that is one of our dialect's command ids."""
    return [(node.lineno, node.value) for node in ast.walk(ast.parse(source))
            if isinstance(node, ast.Constant) and type(node.value) in (int, float)
            and node.value in our_ids]


def test_the_finder_finds_literal_ids() -> None:
    src = ('gcs.command(31013)\nitem = (16, 31012.0)\nok = m.command == 31010\n'
           'TEXT = "31011"\nN = 31009\n')
    assert literal_ids(src, {31010, 31012, 31013}) == [(1, 31013), (2, 31012.0), (3, 31010)]


def _our_ids() -> set[int]:
    mod = dialect.load()
    return {v for k, v in vars(mod).items() if k.startswith("ARM_CMD_")
            and k != "ARM_CMD_ENUM_END"}


def _python_files() -> list[Path]:
    return [path for folder in PYTHON_FOLDERS for path in sorted((REPO / folder).rglob("*.py"))
            if "generated" not in path.parts]


def test_no_module_hand_types_a_mavlink_number() -> None:
    """Command, message and enum numbers come from the dialect (the product's names, or
    ``dialect.load()``'s): a copy typed by hand drifts from it unseen."""
    our_ids = _our_ids()
    bad = {}
    for path in _python_files():
        found = hand_typed_numbers(path.read_text(encoding="utf-8"), our_ids)
        if found:
            bad[str(path.relative_to(REPO))] = found
    assert bad == {}, "take these from the dialect or the product's names"


def test_no_module_but_the_contract_test_types_our_command_ids() -> None:
    """Tests, their support and benchmarks send and compare our commands by the product's
    names (``mavlink_bridge.commands.CMD_ARM_*``), as the product does; only this file types
    the numbers, to check them against INTERFACES.md."""
    our_ids = _our_ids()
    bad = {}
    for path in _python_files():
        if path == Path(__file__).resolve():
            continue
        found = literal_ids(path.read_text(encoding="utf-8"), our_ids)
        if found:
            bad[str(path.relative_to(REPO))] = found
    assert bad == {}, "use CMD_ARM_* from mavlink_bridge.commands"


def test_the_mission_codec_s_nav_numbers_are_ardupilots() -> None:
    """mavlink_bridge.mission takes ArduPilot's NAV commands from pymavlink's ``all``;
    ArduPilot's own dialect defines the same numbers."""
    from pymavlink.dialects.v20 import ardupilotmega as apm

    from mavlink_bridge import mission
    assert [mission.MAV_CMD_NAV_LAST, mission.MAV_CMD_NAV_SCRIPT_TIME,
            mission.MAV_CMD_NAV_ATTITUDE_TIME] == [
        apm.MAV_CMD_NAV_LAST, apm.MAV_CMD_NAV_SCRIPT_TIME, apm.MAV_CMD_NAV_ATTITUDE_TIME]


def test_deny_reasons_match_the_api_enum() -> None:
    from mavlink_bridge.api import DenyReason
    mod = dialect.load()
    for reason in DenyReason:
        assert getattr(mod, f"ARM_DENY_REASON_{reason.name}") == reason.value


def test_the_api_s_result_and_health_enums_are_mav_result_and_mav_state() -> None:
    """The typed enums of the Python API (INTERFACES.md) keep their values as literals; the
    dialect holds them to MAVLink's."""
    from mavlink_bridge.api import CommandResult, Health
    mod = dialect.load()
    # MAV_RESULT_CANCELLED (6, used with COMMAND_CANCEL) is not in the common.xml pymavlink ships
    known = [r for r in CommandResult if hasattr(mod, f"MAV_RESULT_{r.name}")]
    assert [r.name for r in CommandResult if r not in known] == ["CANCELLED"]
    assert {r.name: r.value for r in known} == {
        r.name: getattr(mod, f"MAV_RESULT_{r.name}") for r in known}
    assert {h.name: h.value for h in Health} == {
        h.name: getattr(mod, f"MAV_STATE_{h.name}") for h in Health}


def test_committed_generated_module_matches_the_xml(tmp_path: Path) -> None:
    committed = (dialect.GENERATED_DIR / "continuum.py").read_text()
    assert committed.startswith(f"# generated from continuum.xml sha256={dialect.xml_digest()}")
    fresh = dialect.generate(tmp_path / "continuum.py").read_text()
    strip = re.compile(r"^(# generated from|Generated from:).*$|^\s*\S*/tmp/\S*$", re.M)
    assert strip.sub("", fresh) == strip.sub("", committed)


def test_generated_code_imports_from_a_cache_directory_too(tmp_path: Path) -> None:
    mod = dialect._import_file(dialect.generate(tmp_path / "continuum.py"))
    mav = mod.MAVLink(None, 1, 191)
    packet = mod.MAVLink_arm_status_message(1, [1, 2, 3], 4, 5, 6, 1, 2, 4).pack(mav)
    assert mav.decode(bytearray(packet)).get_type() == "ARM_STATUS"


LOAD_AND_SAY_HOW = (
    "from mavlink_bridge import dialect; m = dialect.load(); "
    "print(type(m.__spec__.loader).__name__, m.__name__, m.MAVLink_arm_status_message.id, "
    "m.MAVLink.decode.__code__.co_filename)")


def test_without_bytecode_beside_it_the_module_loads_from_bytecode_in_the_cache(
        tmp_path: Path) -> None:
    # PYTHONDONTWRITEBYTECODE (or a read-only install): compiled once into the cache, then
    # read from there, under the package's own module name
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path), PYTHONDONTWRITEBYTECODE="1",
               PYTHONPATH=os.pathsep.join([str(Path(dialect.__file__).parents[1]),
                                           os.environ.get("PYTHONPATH", "")]))
    env.pop("PYTHONPYCACHEPREFIX", None)
    runs = [subprocess.run([sys.executable, "-c", LOAD_AND_SAY_HOW], env=env, text=True,
                           capture_output=True, check=True).stdout.split() for _ in range(2)]
    assert runs[0] == runs[1]
    assert runs[0][1:3] == ["mavlink_bridge.generated.continuum", "31010"]
    # the bytecode names this checkout's source (tracebacks and profiles point at it), not
    # that of another checkout that compiled the same dialect into the shared cache first
    assert Path(runs[0][3]).resolve() == (dialect.GENERATED_DIR / "continuum.py").resolve()
    if not (dialect.GENERATED_DIR / "__pycache__").is_dir():  # else Python's own is used
        assert runs[0][0] == "SourcelessFileLoader"
        assert len(list(tmp_path.glob("continuum-payload/dialect-*/continuum-*.pyc"))) == 1


def test_a_checkout_beside_this_one_does_not_lend_it_its_bytecode(tmp_path: Path) -> None:
    # the same dialect in another checkout, loaded first, into the same cache
    repo = Path(dialect.__file__).parents[1]
    other = tmp_path / "other"
    for package in ("mavlink_bridge", "continuum_payload"):
        shutil.copytree(repo / package, other / package,
                        ignore=shutil.ignore_patterns("__pycache__"))
    seen = []
    for root in (other, repo):
        env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path / "cache"),
                   PYTHONDONTWRITEBYTECODE="1", PYTHONPATH=str(root))
        env.pop("PYTHONPYCACHEPREFIX", None)
        seen.append(subprocess.run([sys.executable, "-c", LOAD_AND_SAY_HOW], env=env, text=True,
                                   capture_output=True, check=True, cwd=tmp_path).stdout.split())
    for root, said in zip((other, repo), seen, strict=True):
        if said[0] == "SourcelessFileLoader":  # else Python's own bytecode beside the source
            assert Path(said[3]).resolve().is_relative_to(root.resolve())
