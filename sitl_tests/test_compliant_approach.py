"""End to end: the compliant APPROACH yields to the bar, the stiff one does not.

Two apps fly the same approach side by side (each with its own mocked autopilot and emulated
world): ``[perch] approach_compliance = 0`` (a stiff hold) and ``= 1`` (twice as compliant). The
contact threshold is set out of reach, so both stay in APPROACH while the vehicle pushes the
tip 3 cm into the bar. Observed from the outside only: ARM_THETA (the configuration the tendons
measure), ARM_FMAG (the estimate) and SIM_FTRU (the emulated world's true force).
"""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path

import pytest

from mavlink_bridge.commands import CMD_ARM_PERCH
from payload_app.perch import PerchState
from testsupport.harness import App, running_app
from testsupport.wait import for_duration, wait_until

APPROACH_THETA_DEG = 30.0
EXTRA = """
[perch]
approach_compliance = {gain}
approach_max_yield_deg = 10.0

[sim]
approach_distance_m = 0.2
"""


def pump_all(apps: list[App], duration_s: float) -> None:
    """Keep every GCS link alive (heartbeats) and its messages recorded."""
    for _ in for_duration(duration_s):
        for a in apps:
            a.gcs.pump(0.02)


def settled(app: App, name: str, since: int) -> float:
    values = _values(app, name, since)
    assert values, f"no {name} received"
    tail = values[-5:]
    return sum(tail) / len(tail)


def _values(app: App, name: str, since: int) -> list[float]:
    return [m.value for m in app.gcs.seen[since:] if m.get_type() == "NAMED_VALUE_FLOAT"
            and app.gcs.from_app(m) and m.name == name]


def _steady(app: App, since: int) -> bool:
    """The last 8 ARM_THETA (°) within 0.3 and the last 8 SIM_FTRU (N) within 0.03."""
    theta, true = _values(app, "ARM_THETA", since)[-8:], _values(app, "SIM_FTRU", since)[-8:]
    return len(theta) == len(true) == 8 and max(theta) - min(theta) < 0.3 \
        and max(true) - min(true) < 0.03


def _changes(app: App, name: str) -> list[float]:
    values = [round(v, 2) for v in _values(app, name, 0)]
    return [v for i, v in enumerate(values) if i == 0 or values[i - 1] != v]


def _texts(app: App) -> list[str]:
    return [m.text for m in app.gcs.seen if m.get_type() == "STATUSTEXT"
            and app.gcs.from_app(m)][-12:]


def test_the_compliant_approach_gives_way_and_pushes_less(tmp_path: Path) -> None:
    for sub in ("stiff", "soft"):
        (tmp_path / sub).mkdir()
    with ExitStack() as stack:
        stiff = stack.enter_context(running_app(tmp_path / "stiff", EXTRA.format(gain=0.0)))
        soft = stack.enter_context(running_app(tmp_path / "soft", EXTRA.format(gain=1.0)))
        apps = [stiff, soft]
        for a in apps:  # threshold out of reach: stay in APPROACH against the bar
            a.gcs.command(CMD_ARM_PERCH, 1, 2.5, APPROACH_THETA_DEG, 0.0)
        reached: set[int] = set()

        def both_in_approach() -> bool:
            pump_all(apps, 0.1)
            for i, a in enumerate(apps):
                if a.gcs.latest_value("ARM_STATE") == PerchState.APPROACH:
                    reached.add(i)
            return len(reached) == 2

        def what() -> str:
            return "both apps in APPROACH; " + "; ".join(
                f"{name}: states {_changes(a, 'ARM_STATE')}, texts {_texts(a)}"
                for name, a in zip(("stiff", "soft"), apps, strict=True))

        wait_until(both_in_approach, 15.0, what, poll_s=0.0)
        assert reached == {0, 1}, what()
        marks = [a.gcs.mark() for a in apps]
        pump_all(apps, 5.0)  # the 2 s approach leg, then settling against the bar
        # a busy machine runs the two apps slower than real time: until both have settled
        def both_steady() -> bool:
            if all(_steady(a, m) for a, m in zip(apps, marks, strict=True)):
                return True
            pump_all(apps, 0.5)
            return False

        wait_until(both_steady, 40.0, lambda: "both arms settled against the bar; " + "; ".join(
            f"{name}: θ {_changes(a, 'ARM_THETA')[-8:]}, true {_changes(a, 'SIM_FTRU')[-8:]}"
            for name, a in zip(("stiff", "soft"), apps, strict=True)), poll_s=0.0)
        assert all(a.gcs.latest_value("ARM_STATE") == PerchState.APPROACH for a in apps)
        theta = [settled(a, "ARM_THETA", m) for a, m in zip(apps, marks, strict=True)]
        true = [settled(a, "SIM_FTRU", m) for a, m in zip(apps, marks, strict=True)]
        est = [settled(a, "ARM_FMAG", m) for a, m in zip(apps, marks, strict=True)]
    # ARM_THETA is the configuration the tendons measure (stretch-compensated): the bar bends
    # both arms back; the compliant one, whose reference gives way, by (1 + gain)/(1 + gain·s)
    # as much (s = k_bar / (k_bar + k_arm) ≈ 0.55 here, so ≈ 1.3 times).
    bend = [APPROACH_THETA_DEG - t for t in theta]
    assert bend[0] > 3.0, f"the bar must bend the stiff arm back (θ {theta})"
    assert bend[1] > 1.15 * bend[0], f"θ stiff/compliant {theta}"
    assert true[0] > 0.3, f"the bar must load the stiff arm (true {true})"
    assert true[1] < 0.85 * true[0], f"true force stiff/compliant {true}"
    for e, t in zip(est, true, strict=True):  # the estimate holds with a moving reference
        assert e == pytest.approx(t, rel=0.25, abs=0.05)
