"""A simulated arm between the emulated servos and the emulated IMU.

:class:`ArmPlant` is the emulator's plant hook (:class:`arm.servo_emulator.PlantHook`): from
the present pulley positions (ticks) it computes the actuator tendon displacements with the
*physical* drive geometry, solves the arm's quasi-static equilibrium with pull-only tendons and
the external tip force (:func:`arm.statics.equilibrium_configuration`), and returns the tendon
tensions as Present Load. Torque-off pulleys are back-driven by their tendon until it is slack
(a limp arm springs straight). ``configuration()`` and ``R_base_tip()`` give the arm's actual
pose, so an IMU emulator fed from ``plant.R_base_tip`` stays consistent with the servos and
with the force applied.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from arm.errors import InvalidConfigurationError
from arm.kinematics import tendon_displacements, tip_position, tip_rotation
from arm.params import ArmParams
from arm.servo_emulator import LoadFeedback
from arm.statics import equilibrium_configuration, tendon_tensions
from arm.tendon_mapping import TendonMapping


class ArmPlant:
    """Quasi-static arm driven by tendon positions.

    Args:
        params: the arm's true parameters.
        mapping: the true drive geometry (pulley radius, directions, the ticks at which each
            tendon is just taut with the arm straight). The controller's mapping should match
            it after calibration.
    """

    def __init__(self, params: ArmParams | None = None,
                 mapping: TendonMapping | None = None) -> None:
        self.params = params or ArmParams()
        self.mapping = mapping or TendonMapping()
        if self.mapping.n != self.params.n_tendons:
            raise ValueError(f"plant: {self.mapping.n} servos for {self.params.n_tendons} tendons")
        self._lock = threading.Lock()
        self._psi = np.zeros(2)
        self._tensions = np.zeros(self.mapping.n)
        self._force_base_n = np.zeros(3)
        self._last_key: tuple[float, ...] | None = None
        self.updates = 0

    # -- inputs -----------------------------------------------------------------------------
    def set_tip_force(self, force_base_n: ArrayLike) -> None:
        """External force on the tip (N, base frame), e.g. a contact or a carried load."""
        f = np.asarray(force_base_n, dtype=float)
        if f.shape != (3,) or not np.all(np.isfinite(f)):
            raise InvalidConfigurationError(f"tip force must be 3 finite numbers (N), got "
                                            f"{force_base_n!r}")
        with self._lock:
            self._force_base_n = f
            self._last_key = None

    def tip_force_base_n(self) -> NDArray[np.float64]:
        with self._lock:
            return self._force_base_n.copy()

    # -- the emulator hook ------------------------------------------------------------------
    def update(self, now_s: float, positions_ticks: Mapping[int, float],
               torque_on: Mapping[int, bool]) -> LoadFeedback:
        ids = self.mapping.ids
        q_act = self.mapping.displacements_m({i: positions_ticks[i] for i in ids})
        on = np.array([bool(torque_on.get(i, False)) for i in ids])
        with self._lock:
            force = self._force_base_n.copy()
            key = (*np.round(q_act, 9), *on.astype(float), *force)
            if key == self._last_key:
                return LoadFeedback(dict(zip(ids, self.mapping.load_fractions(
                    self._tensions), strict=True)))
            psi0 = self._psi.copy()
        q_eff = np.where(on, q_act, -1.0)  # limp tendons carry nothing
        psi = np.asarray(equilibrium_configuration(
            q_eff, self.params, tip_force_base=force, psi0=psi0), dtype=float)
        tensions = np.asarray(tendon_tensions(psi, q_eff, self.params), dtype=float)
        q_geom = np.asarray(tendon_displacements(psi, self.params), dtype=float)
        backdrive: dict[int, float] = {}
        for k, servo_id in enumerate(ids):
            if not on[k] and q_act[k] > q_geom[k]:
                # the tendon pulls the free pulley until it is just slack
                backdrive[servo_id] = (self.mapping.zero_offsets_ticks[k]
                                       + self.mapping.directions[k] * q_geom[k]
                                       / self.mapping.metres_per_tick)
        with self._lock:
            self._psi = psi
            self._tensions = tensions
            self._last_key = key
            self.updates += 1
        loads = self.mapping.load_fractions(tensions)
        return LoadFeedback(dict(zip(ids, (float(x) for x in loads), strict=True)), backdrive)

    # -- outputs for the IMU emulator and tests ---------------------------------------------
    def configuration(self) -> NDArray[np.float64]:
        """The arm's actual configuration ψ = [θ, δ] (rad)."""
        with self._lock:
            return self._psi.copy()

    def R_base_tip(self) -> NDArray[np.float64]:
        """Rotation of the tip frame in the base frame (3×3)."""
        return np.asarray(tip_rotation(self.configuration(), self.params), dtype=float)

    def tip_position_base_m(self) -> NDArray[np.float64]:
        return np.asarray(tip_position(self.configuration(), self.params), dtype=float)

    def tensions_n(self) -> NDArray[np.float64]:
        with self._lock:
            return self._tensions.copy()
