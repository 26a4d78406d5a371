"""The MAVProxy module's completion rules, expanded by MAVProxy's own completer (rline)."""

from __future__ import annotations

import importlib.util
from types import SimpleNamespace

import pytest

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("MAVProxy") is None,
    reason='MAVProxy is not installed (pip install --no-deps "mavproxy>=1.8.70")',
)


@pytest.fixture
def complete():
    from MAVProxy.modules.lib import rline

    from mavlink_bridge.mavproxy_payload import COMPLETIONS

    saved = rline.rline_mpstate
    # the completer reads only the registered completion functions of MAVProxy's state
    rline.rline_mpstate = SimpleNamespace(completion_functions={})
    yield lambda words: set(rline.complete_rules(COMPLETIONS, words))
    rline.rline_mpstate = saved


def test_every_action_completes_after_payload(complete) -> None:
    from mavlink_bridge.mavproxy_payload import ACTIONS

    assert complete([""]) == set(ACTIONS)


def test_mode_and_param_complete_their_arguments(complete) -> None:
    assert complete(["mode", ""]) == {"limp", "hold", "stow"}
    assert complete(["param", ""]) == {"get", "set"}
    assert complete(["control", ""]) == {"take", "release"}
    assert "PERCH_TIMEOUT" in complete(["param", "set", "PER"])
