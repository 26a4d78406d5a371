"""Suite-wide: every temporary file the tests make, in this process and in the apps, demos and
emulators they start, goes into one private folder (``TMPDIR``), and the session ends by
checking that nothing was left in it: a test that leaves a folder behind (a demo log, an
emulator's pty link) fails the run with the names. pytest's own ``tmp_path`` folders live
elsewhere (``--basetemp``) and are pytest's to rotate."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

import testsupport  # noqa: F401  (MAVLink 2 for pymavlink: before any test module imports it)

_PRIVATE_TMP: Path | None = None


def pytest_configure(config: pytest.Config) -> None:
    global _PRIVATE_TMP
    if hasattr(config, "workerinput"):  # an xdist worker: the controller's folder is shared
        # each worker its own ArduPilot SITL instances (payload_app.sitl), inherited by the
        # demos it starts: workers starting SITL at once cannot take the same one
        n = int(str(config.workerinput.get("workerid", "gw0"))[2:] or 0)  # type: ignore[attr-defined]
        count = int(config.workerinput.get("workercount", 1))  # type: ignore[attr-defined]
        os.environ["CONTINUUM_SITL_INSTANCES"] = _worker_instances(
            os.environ.get("CONTINUUM_SITL_INSTANCES", ""), n, count)
        return
    # pytest's tmp_path folders stay where they were (kept for a look after a failure)
    os.environ.setdefault("PYTEST_DEBUG_TEMPROOT", tempfile.gettempdir())
    _PRIVATE_TMP = Path(tempfile.mkdtemp(prefix="continuum-tests-"))
    os.environ["TMPDIR"] = str(_PRIVATE_TMP)  # subprocesses the tests start
    tempfile.tempdir = str(_PRIVATE_TMP)  # this process (gettempdir() caches the first answer)


def _worker_instances(spec: str, worker: int, workers: int) -> str:
    """Worker ``worker``'s share of the SITL instances: five each from 0 by default, or its
    slice of a range the user gave (``CONTINUUM_SITL_INSTANCES=A-B``), so that two workers
    never take the same instance."""
    if not spec.strip():
        return f"{5 * worker}-{5 * worker + 4}"
    from payload_app.sitl import instance_range

    r = instance_range(spec)  # (says what is wrong with a bad one)
    size = max(1, len(r) // max(1, workers))
    first = r.start + min(worker * size, len(r) - 1)
    return f"{first}-{min(first + size - 1, r.stop - 1)}"


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if _PRIVATE_TMP is None:
        return
    left = sorted(p.name for p in _PRIVATE_TMP.iterdir())
    shutil.rmtree(_PRIVATE_TMP, ignore_errors=True)
    if left:
        reporter = session.config.pluginmanager.get_plugin("terminalreporter")
        text = f"tests left {len(left)} temporary entries behind: {', '.join(left[:20])}"
        if reporter is not None:
            reporter.write_line(f"ERROR: {text}", red=True)
        if session.exitstatus == 0:
            session.exitstatus = pytest.ExitCode.TESTS_FAILED


# --- parallel runs (pytest-xdist, `-n 3 --dist loadgroup` in pyproject) ----------------------
# Each module runs whole on one worker (its module-scoped apps and autopilots are started
# once). The ArduPilot SITL modules spread over the workers, each worker on its own instances
# (above). The PX4 modules share one group: two PX4 SITLs picking their first free instance
# at the same moment would both take instance 0.
SHARED_GROUPS = {
    "sitl_tests/test_px4_sitl.py": "px4-sitl",
    "sitl_tests/test_px4_mock_comparison.py": "px4-sitl",
    "sitl_tests/test_px4_component_metadata.py": "px4-sitl",
}


#: The longest modules (≈ wall seconds seen on the 2-core VM), collected first so that xdist
#: hands them out early (longest first: the workers end close together). Arriving last,
#: they left one worker flying SITL for minutes after the other had finished. xdist's own
#: reordering (modules with the most tests first) is off (--no-loadscope-reorder, pyproject).
LONG_FIRST = {
    "sitl_tests/test_signing_compare_sitl.py": 200,  # ≈ 70 s on the mock + ≈ 130 s on SITL
    "sitl_tests/test_demo_sitl.py": 120,
    "sitl_tests/test_ardupilot_sitl.py": 110,
    "sitl_tests/reliability/test_app_faults.py": 75,
    "sitl_tests/test_px4_sitl.py": 65,
    "sitl_tests/test_ardupilot_routing_sitl.py": 60,
    "sitl_tests/test_gcs_client_sitl.py": 60,
    "sitl_tests/test_demo.py": 65,  # one demo flight, the summary and the report of it
    "sitl_tests/test_ardupilot_signing_sitl.py": 45,
    "sitl_tests/test_accel_sitl.py": 45,
    "sitl_tests/reliability/test_faults.py": 40,
    "sitl_tests/test_gcs_client.py": 40,
    "sitl_tests/test_mission_storage_sitl.py": 35,
    "sitl_tests/test_free_moves.py": 33,
    "sitl_tests/test_px4_mock_comparison.py": 100,  # ≈ 40 s without PX4 SITL
}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    root = Path(str(config.rootpath))
    module_of: dict[int, str] = {}
    for item in items:
        module = Path(str(item.path)).resolve().relative_to(root).as_posix()
        module_of[id(item)] = module
        item.add_marker(pytest.mark.xdist_group(SHARED_GROUPS.get(module, module)))
    # stable: within a module the order stays as written
    items.sort(key=lambda it: -LONG_FIRST.get(module_of[id(it)], 0))
