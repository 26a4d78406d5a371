"""The service's start-up, read off the config: the servo bus and the arm controller (and the
arm brought to rest), the MAVLink bridge's settings and its parameters, the estimator and the
IMU source, each opened with its part named in the error, and the retry of a step that may
succeed a second time.

:class:`~payload_app.runtime.PayloadService` calls these in its start-up order (see its
module); change what a part is built from here, the order there.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from arm.controller import ArmController
from arm.errors import ArmError
from arm.servo_bus import OpenedBus, ServoBusError, open_servo_bus
from arm.tendon_mapping import TendonMapping
from continuum_payload.errors import ContinuumPayloadError, PayloadInitError, best_effort
from estimation.estimators import ForceEstimator
from estimation.imu import ImuSource, create_imu_source
from estimation.selfload import has_self_load
from mavlink_bridge.api import PayloadHandlerBase
from mavlink_bridge.bridge import BridgeConfig, MavlinkBridge
from mavlink_bridge.link import TlogWriter
from mavlink_bridge.params import ParamStore
from mavlink_bridge.security import Commander
from payload_app.assembly import StartupError, servo_bus_config
from payload_app.config import PARAM_TABLE, Config, ConfigError, effective_mapping, with_values

log = logging.getLogger("payload_app")

T = TypeVar("T")


def config_values_for_params(cfg: Config) -> dict[str, Any]:
    """Our effective config as ``{"section.key": value}``, the form
    :class:`mavlink_bridge.params.ParamStore` takes (each parameter names its config key)."""
    out: dict[str, Any] = {}
    for section, values in effective_mapping(cfg).items():
        for key, value in values.items():
            out[f"{section}.{key}"] = value
    return out


def with_persisted_params(cfg: Config) -> Config:
    """``cfg`` with the parameter values a GCS set, as ``mavlink.param_file`` persisted them:
    they win over the config file at start (README, Parameters), so that what a GCS reads
    back is also what the perch, estimator and failsafes use. Values the config's cross-key
    rules refuse leave ``cfg`` as it is, with a warning."""
    m = cfg.mavlink
    if not m.param_file or not Path(m.param_file).exists():
        return cfg
    configured = config_values_for_params(cfg)
    store = ParamStore(PARAM_TABLE, path=Path(m.param_file), config_values=configured)
    changed = {key: value for key, value in store.config_overrides().items()
               if value != configured.get(key)}
    if not changed:
        return cfg
    try:
        out = with_values(cfg, changed)
    except ConfigError as exc:
        log.warning("%s: the persisted parameters are not applied (%s); the config's values "
                    "are used", m.param_file, exc)
        return cfg
    log.info("parameters persisted in %s applied: %s", m.param_file,
             ", ".join(f"{k} = {v}" for k, v in changed.items()))
    return out


def retry_startup(part: str, step: Callable[[], T], *, attempts: int = 3,
                  retry_delay_s: float = 0.5, undo: Callable[[], object] | None = None) -> T:
    """Run the start-up ``step`` of ``part``, and again (up to ``attempts`` times in all) when
    it fails in a way a second try may not: servos still powering up, or an emulator thread
    not yet scheduled, miss the first PINGs. Before each retry ``undo`` cleans up what the
    failed attempt left. An init error (:class:`PayloadInitError`: a bad setting, a missing
    port, the wrong servo model) is not retried: the same step fails the same way. Operation
    errors (a servo that did not answer, a request outside the workspace) and OS errors are.
    Raises :class:`StartupError` ``"<part>: <error>"``."""
    attempt = 1
    while True:
        try:
            return step()
        except (ContinuumPayloadError, OSError, ValueError) as exc:
            if undo is not None:
                best_effort(log, f"{part}: clean-up after a failed attempt", undo)
            if attempt >= attempts or isinstance(exc, PayloadInitError):
                raise StartupError(f"{part}: {exc}") from None
            log.warning("%s: %s; retrying (%d/%d)", part, exc, attempt, attempts)
            attempt += 1
            time.sleep(retry_delay_s)


def bridge_config(cfg: Config, connection: str | None = None) -> BridgeConfig:
    m = cfg.mavlink
    return BridgeConfig(
        connection=connection or m.connection,
        baud=m.baud,
        system_id=None if m.system_id == "auto" else int(m.system_id),
        component_id=m.component_id,
        signing_key_file=Path(m.signing_key_file) if m.signing_key_file else None,
        allowed_commanders=tuple(Commander.parse(c) for c in m.allowed_commanders),
        heartbeat_hz=m.heartbeat_rate_hz,
        download_mission=True,
        # the base's acceleration only matters for an arm with mass (its self-load)
        request_acceleration=has_self_load(cfg.arm),
    )


def estimator_options(cfg: Config) -> dict[str, Any]:
    e = cfg.estimator
    opts: dict[str, Any] = {"imu_sigma_deg": e.imu_sigma_deg, "unseen_sigma_n": e.unseen_sigma_n,
                            "pretension_n": cfg.servos.pretension_n}
    if e.kind in ("paper", "directional"):
        opts["average_n"] = e.average_samples
    if e.kind in ("directional", "observer") and e.prior != "none":
        opts["prior"] = e.prior
    return opts


def open_imu(cfg: Config, trajectory: Callable[[float], NDArray[np.float64]] | None,
             specific_force: Callable[[float], NDArray[np.float64]] | None = None
             ) -> ImuSource:
    """The configured IMU source (``trajectory``: the emulated world's tip orientation, and
    ``specific_force`` its tip accelerometer's reading, for ``imu.driver = "emulated"``, with
    the ``[sim]`` vanish fault if set)."""
    faults = None
    sim = cfg.sim
    if cfg.imu.driver == "emulated" and sim.imu_vanish_after_s > 0:
        from estimation.imu.emulator import FaultModel

        faults = FaultModel(vanish_after_s=sim.imu_vanish_after_s,
                            return_after_s=sim.imu_return_after_s or None)
    try:
        return create_imu_source(cfg.imu, trajectory=trajectory, faults=faults,
                                 specific_force=specific_force)
    except Exception as exc:
        raise StartupError(f"imu: {exc}") from None


def create_estimator(cfg: Config) -> ForceEstimator:
    """The configured force estimator (``estimator.kind`` with its options)."""
    try:
        return ForceEstimator.create(cfg.estimator.kind, cfg.arm, **estimator_options(cfg))
    except Exception as exc:
        raise StartupError(f"estimator: {exc}") from None


def open_bridge(cfg: Config, connection: str | None, handler: PayloadHandlerBase,
                tlog: TlogWriter | None) -> MavlinkBridge:
    """The MAVLink bridge on ``connection`` (default ``mavlink.connection``), its parameters
    loaded (warnings logged), every packet in and out to ``tlog``; started."""
    m = cfg.mavlink
    try:
        store = ParamStore(PARAM_TABLE, path=Path(m.param_file) if m.param_file else None,
                           config_values=config_values_for_params(cfg))
        for w in store.warnings:
            log.warning("%s", w)
        # every packet in and out goes to our tlog writer (rotating, disk-bounded)
        bridge = MavlinkBridge(bridge_config(cfg, connection), handler, store, arm=cfg.arm,
                               tlog=tlog)
    except Exception as exc:
        raise StartupError(f"mavlink: {exc}") from None
    try:
        bridge.start()
    except Exception as exc:
        raise StartupError(f"mavlink: cannot open {m.connection}: {exc}") from None
    return bridge


def open_servos(cfg: Config, mapping: TendonMapping, plant: Any = None
                ) -> tuple[OpenedBus, ArmController]:
    """The servo bus of ``[servos]`` and the arm controller on it, started and holding (the
    whole bring-up tried again by :func:`retry_startup`); emulated servos pull on ``plant``
    (the simulated world's). Raises :class:`StartupError` ``"servos: ..."``."""
    s = cfg.servos
    opened: OpenedBus | None = None
    controller: ArmController | None = None

    def bring_up() -> None:  # the whole bus bring-up, tried again by retry_startup
        nonlocal opened, controller
        # emulated: the plant follows the pulleys at the control rate (not every 5 ms)
        opened = open_servo_bus(s.driver, servo_bus_config(s), plant=plant,
                                plant_period_s=1.0 / s.control_rate_hz)
        controller = ArmController(
            opened.bus, mapping, cfg.arm, rate_hz=s.control_rate_hz,
            pretension_n=s.pretension_n, stow_duration_s=s.move_time_default_s,
            speed_fraction=s.speed_fraction)
        controller.start()

    def undo() -> None:
        nonlocal opened, controller
        controller = None
        was, opened = opened, None
        if was is not None:
            was.close()

    retry_startup("servos", bring_up, undo=undo)
    assert opened is not None and controller is not None
    return opened, controller


def bring_arm_to_rest(controller: ArmController, move_time_s: float) -> None:
    """Stow the arm in ``move_time_s`` unless it already is at rest (bent by less than 1°, as
    measured); raises :class:`StartupError` ``"servos: ..."`` when it cannot be."""
    measured = controller.snapshot().measured_psi
    if measured is None or measured[0] > math.radians(1.0):
        try:
            motion = controller.stow(move_time_s)
            controller.wait_motion(motion.motion_id, 30.0)
        except (ArmError, ServoBusError, TimeoutError) as exc:
            raise StartupError(f"servos: cannot bring the arm to rest: {exc}") from None


def estimator_of_kind(cfg: Config, kind: str, tare_samples: Sequence[Any]
                      ) -> ForceEstimator | None:
    """EST_KIND: an estimator of ``kind`` with the configured options, tared with
    ``tare_samples`` (those the running one was tared with, if any); None if it cannot be
    built."""
    cfg = dataclasses.replace(cfg, estimator=dataclasses.replace(cfg.estimator, kind=kind))
    try:
        est = ForceEstimator.create(kind, cfg.arm, **estimator_options(cfg))
        if tare_samples:
            est.tare(list(tare_samples))
    except Exception:
        return None
    return est
