"""Our XML dialect: ids that collide with nothing, names, generated code in sync."""

from __future__ import annotations

import os
import re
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


def test_the_command_codec_uses_the_dialects_command_ids() -> None:
    """mavlink_bridge.commands keeps the ids as plain ints (no dialect import for the CLI
    tools): they are the dialect's, and its MAV_CMD numbers are common's."""
    from mavlink_bridge import commands as c
    mod = dialect.load()
    assert [c.CMD_ARM_SET_CONFIGURATION, c.CMD_ARM_SET_TIP_POSITION, c.CMD_ARM_PERCH,
            c.CMD_ARM_TARE, c.CMD_ARM_MODE, c.CMD_ARM_CONTROL] == [
        mod.ARM_CMD_SET_CONFIGURATION, mod.ARM_CMD_SET_TIP_POSITION, mod.ARM_CMD_PERCH,
        mod.ARM_CMD_TARE, mod.ARM_CMD_MODE, mod.ARM_CMD_CONTROL]
    assert [c.MAV_CMD_DO_GRIPPER, c.MAV_CMD_SET_MESSAGE_INTERVAL, c.MAV_CMD_REQUEST_MESSAGE] \
        == [mod.MAV_CMD_DO_GRIPPER, mod.MAV_CMD_SET_MESSAGE_INTERVAL,
            mod.MAV_CMD_REQUEST_MESSAGE]


def test_the_mission_codec_s_nav_numbers_are_ardupilots() -> None:
    """mavlink_bridge.mission keeps them as plain ints too; ArduPilot's dialect defines them."""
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
    "print(type(m.__spec__.loader).__name__, m.__name__, m.MAVLink_arm_status_message.id)")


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
    assert runs[0][1:] == ["mavlink_bridge.generated.continuum", "31010"]
    if not (dialect.GENERATED_DIR / "__pycache__").is_dir():  # else Python's own is used
        assert runs[0][0] == "SourcelessFileLoader"
        assert len(list(tmp_path.glob("continuum-payload/dialect-*/continuum-*.pyc"))) == 1
