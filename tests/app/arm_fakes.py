"""Stand-ins for the arm controller and a commander's action reporter: the service's parts
(payload_app.motion_actions, .supervision, .commanding) tested without servos or a link."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

from arm.controller import Mode, MotionState
from mavlink_bridge.api import CommandResult
from mavlink_bridge.commands import CMD_ARM_PERCH
from payload_app.cmd_demo import demo_config
from payload_app.compliance import ApproachCompliance
from payload_app.motion_actions import MotionActions
from payload_app.perch import PerchMachine, PerchSettings, PerchState


class Controller:
    """Records the arm commands; every motion gets the next id."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple[Any, ...]]] = []
        self.next_id = 0

    def _motion(self, name: str, *args: Any) -> SimpleNamespace:
        self.calls.append((name, args))
        self.next_id += 1
        return SimpleNamespace(motion_id=self.next_id)

    def set_configuration(self, theta: float, delta: float, t: float) -> SimpleNamespace:
        return self._motion("set_configuration", theta, delta, t)

    def stow(self, t: float | None = None) -> SimpleNamespace:
        return self._motion("stow", t)

    def hold(self) -> None:
        self.calls.append(("hold", ()))

    def limp(self) -> None:
        self.calls.append(("limp", ()))

    def reference(self) -> tuple[Mode, tuple[float, float]]:
        return Mode.HOLD, (0.0, 0.0)

    def snapshot(self) -> SimpleNamespace:
        return SimpleNamespace(commanded_psi=(0.0, 0.0))


class Reporter:
    sender = (255, 190)
    command_id = CMD_ARM_PERCH
    finished = False

    def __init__(self) -> None:
        self.progress_pct: list[int] = []
        self.result: tuple[CommandResult, str] | None = None

    def progress(self, pct: int) -> None:
        self.progress_pct.append(pct)

    def finish(self, result: CommandResult, reason: Any = None, message: str = "") -> None:
        self.result = (result, message)


def actions(tmp_path: Any) -> tuple[MotionActions, Controller, list[str], list[PerchState]]:
    cfg = demo_config(str(tmp_path))
    ctl = Controller()
    said: list[str] = []
    sim_saw: list[PerchState] = []
    acts = MotionActions(PerchMachine(PerchSettings.from_config(cfg)),
                         ApproachCompliance(gain=0.0, max_yield_rad=0.0),
                         controller=lambda: ctl,  # type: ignore[arg-type,return-value]
                         theta_max_rad=math.radians(cfg.arm.theta_max_deg),
                         say=lambda text, _sev: said.append(text), now=lambda: 1.5,
                         on_state_changed=sim_saw.append)
    return acts, ctl, said, sim_saw


def snapshot(motion_id: int, state: MotionState, progress: float) -> Any:
    return SimpleNamespace(motion=SimpleNamespace(
        motion_id=motion_id, state=state, progress=progress, message="",
        finished=state is not MotionState.ACTIVE))
