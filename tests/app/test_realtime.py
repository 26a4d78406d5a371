"""``[realtime]``: the keys the parser takes and refuses, and what ``payload_app.realtime``
does to the process (in a subprocess: scheduling settings would leak into the test run)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from payload_app.config import ConfigError, RealtimeConfig, parse_config

REPO = Path(__file__).resolve().parents[2]


def test_the_keys_parse_and_default_to_leaving_the_process_as_started() -> None:
    assert parse_config({}).realtime == RealtimeConfig(
        sched_policy="inherit", sched_priority=10, cpu_affinity=(), nice=0,
        switch_interval_ms=1.0)
    cfg = parse_config({"realtime": {"sched_policy": "fifo", "sched_priority": 40,
                                     "cpu_affinity": [1], "nice": -5}}).realtime
    assert cfg == RealtimeConfig(sched_policy="fifo", sched_priority=40, cpu_affinity=(1,),
                                 nice=-5)


@pytest.mark.parametrize(("section", "key", "says"), [
    ({"sched_policy": "idle"}, "realtime.sched_policy", "must be one of"),
    ({"sched_priority": 0}, "realtime.sched_priority", "at least 1"),
    ({"sched_priority": 100}, "realtime.sched_priority", "at most 99"),
    ({"cpu_affinity": [0, -1]}, "realtime.cpu_affinity[1]", "at least 0"),
    ({"cpu_affinity": 1}, "realtime.cpu_affinity", "must be an array"),
    ({"nice": 20}, "realtime.nice", "at most 19"),
    ({"nice": "high"}, "realtime.nice", "must be an integer"),
    ({"switch_interval_ms": 0.0}, "realtime.switch_interval_ms", "at least 0.1"),
    ({"priority": 5}, "realtime.priority", "unknown key"),
])
def test_bad_values_are_refused_naming_the_key(section: dict[str, object], key: str,
                                               says: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_config({"realtime": section})
    assert err.value.key == key
    assert says in str(err.value)


APPLY = """
import json, os, sys, threading
from payload_app.config import RealtimeConfig
from payload_app import realtime
if sys.argv[2] == "drop-privilege":
    os.setresgid(65534, 65534, 65534)
    os.setresuid(65534, 65534, 65534)
cfg = RealtimeConfig(**json.loads(sys.argv[1]))
applied = realtime.apply(cfg)
seen = []
t = threading.Thread(target=lambda: seen.append(realtime.current()))  # started afterwards
t.start()
t.join()
print(json.dumps({"applied": applied.as_dict(), "thread": seen[0].as_dict()}))
"""


def run_apply(settings: dict[str, object], mode: str = "") -> dict[str, dict[str, object]]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO),
                                                       os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-c", APPLY, json.dumps(settings), mode or "-"],
                         env=env, capture_output=True, text=True, check=True, cwd=REPO)
    result: dict[str, dict[str, object]] = json.loads(out.stdout)
    return result


def test_affinity_and_nice_reach_the_threads_started_afterwards() -> None:
    cpu = min(os.sched_getaffinity(0))
    nice = min(19, os.getpriority(os.PRIO_PROCESS, 0) + 3)  # raising it needs no privilege
    r = run_apply({"cpu_affinity": [cpu], "nice": nice, "sched_policy": "other"})
    for view in (r["applied"], r["thread"]):
        assert view["cpu_affinity"] == [cpu]
        assert view["nice"] == nice
        assert view["sched_policy"] == "other"
    assert r["applied"]["warnings"] == []


def test_the_switch_interval_is_the_configured_one() -> None:
    r = run_apply({})
    assert r["applied"]["switch_interval_ms"] == pytest.approx(1.0)  # the default, not 5 ms
    r = run_apply({"switch_interval_ms": 2.5})
    assert r["thread"]["switch_interval_ms"] == pytest.approx(2.5)


def test_a_cpu_the_process_may_not_use_is_a_warning_not_a_failure() -> None:
    allowed = sorted(os.sched_getaffinity(0))
    r = run_apply({"cpu_affinity": [allowed[0], 1023]})
    assert r["thread"]["cpu_affinity"] == [allowed[0]]
    (warning,) = r["applied"]["warnings"]
    assert "realtime.cpu_affinity" in str(warning) and "1023" in str(warning)


def _may_use_fifo() -> bool:
    try:
        probe = subprocess.run([sys.executable, "-c",
                                "import os; os.sched_setscheduler(0, os.SCHED_FIFO, "
                                "os.sched_param(1))"], capture_output=True)
    except OSError:
        return False
    return probe.returncode == 0


@pytest.mark.skipif(not _may_use_fifo(), reason="this process may not use SCHED_FIFO")
def test_fifo_when_permitted_reaches_the_threads_started_afterwards() -> None:
    r = run_apply({"sched_policy": "fifo", "sched_priority": 7})
    for view in (r["applied"], r["thread"]):
        assert (view["sched_policy"], view["sched_priority"]) == ("fifo", 7)
    assert r["applied"]["warnings"] == []


def test_fifo_without_the_privilege_warns_how_to_get_it_and_runs_on() -> None:
    if os.geteuid() == 0:  # root may: become nobody first, who may not
        r = run_apply({"sched_policy": "fifo", "nice": -5}, "drop-privilege")
    elif _may_use_fifo():
        pytest.skip("this user may use SCHED_FIFO (CAP_SYS_NICE or RLIMIT_RTPRIO)")
    else:
        r = run_apply({"sched_policy": "fifo", "nice": -5})
    assert r["thread"]["sched_policy"] == "other"
    texts = " ".join(map(str, r["applied"]["warnings"]))
    assert "realtime.sched_policy = 'fifo'" in texts and "realtime.nice = -5" in texts
    assert "CAP_SYS_NICE" in texts and "CPUSchedulingPolicy=" in texts
