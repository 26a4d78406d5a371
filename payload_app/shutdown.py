"""The parts' part of a safe stop, in order, once the service's loops have ended: the arm
stowed or limp (``failsafe.shutdown_action``) and torque off, the emulators and the sim world
stopped, the IMU closed, a last STATUSTEXT and the link closed, the logs closed.

Every step runs even if one before it failed; a step that fails is logged at WARNING with its
traceback (:func:`continuum_payload.errors.best_effort`). What :meth:`PayloadService.stop
<payload_app.runtime.PayloadService.stop>` does before this (commands refused, the perch
aborted, the loops stopped, the run summary) stays there; a change to how a part is put away
goes here.
"""

from __future__ import annotations

import logging
import time
from typing import Any

from arm.controller import ArmController
from continuum_payload.errors import best_effort
from estimation.imu import ImuSource
from mavlink_bridge.bridge import MavlinkBridge, Severity
from payload_app.config import FailsafeConfig
from payload_app.run_logs import RunLogs

log = logging.getLogger("payload_app")


def close_parts(failsafe: FailsafeConfig, *, controller: ArmController | None,
                servo_emulator: Any, sim: Any, imu: ImuSource | None,
                bridge: MavlinkBridge | None, logs: RunLogs) -> None:
    """Put each part that was started away (None: it never started)."""
    if controller is not None:
        best_effort(log, "arm shutdown on stop", controller.shutdown,
                    stow_first=failsafe.shutdown_action == "stow",
                    timeout_s=failsafe.shutdown_timeout_s)
    if servo_emulator is not None:
        best_effort(log, "servo emulator stop", servo_emulator.stop)
    if sim is not None:
        sim.stop()
    if imu is not None:
        best_effort(log, "IMU close on stop", imu.close)
    if bridge is not None:
        if best_effort(log, "shutdown STATUSTEXT", bridge.send_statustext,
                       "payload shutting down", Severity.NOTICE):
            time.sleep(0.05)
        best_effort(log, "MAVLink bridge stop", bridge.stop)
    for what, f in (("sample log", logs.samples), ("tlog", logs.tlog)):
        if f is not None:
            best_effort(log, f"{what} close on stop", f.close)
