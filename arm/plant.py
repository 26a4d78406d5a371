"""A simulated arm between the emulated servos and the emulated IMU.

:class:`ArmPlant` is the emulator's plant hook (:class:`arm.servo_emulator.PlantHook`): from
the present pulley positions (ticks) it computes the actuator tendon displacements with the
*physical* drive geometry, solves the arm's quasi-static equilibrium with pull-only tendons and
the external tip force (:func:`arm.statics.equilibrium_configuration`), and returns the tendon
tensions as Present Load. An arm with mass (``ArmParams.tip_mass_kg``, ``backbone_mass_kg``)
also carries its own weight and inertial load in the moving base:
:meth:`ArmPlant.set_specific_load` sets ``f_b = R_world_baseᵀ·(g·e_z − a_world)``, and the
equilibrium is then the estimators' own self-loaded statics
(:func:`estimation.selfload.loaded_configuration_uv`: one model, one place). The tip mass also
feels its own acceleration relative to the base: given the pulleys' velocities and
accelerations (:meth:`ArmPlant.update`, :meth:`ArmPlant.configuration_for`, from the servo
emulator's motors), the plant takes the time derivatives of the tip's quasi-static trajectory
(base frame, :meth:`ArmPlant.tip_motion_base`) and loads the tip with ``m_t·(f_b − a)``, where
``a`` is that trajectory's acceleration as the tip follows it through the arm's first bending
mode (a second-order low-pass of ``tip_mode_hz``, 5 Hz, damping ``tip_mode_damping``, 0.2:
the mode of a 40 g tip on this arm is 2.2–6.8 Hz): the motors' 10 ms speed-ups at every
50 Hz goal step (up to 70 m/s² of the quasi-static trajectory) are not followed by a tip
with mass, the move's own acceleration (≈ 30 m/s² at top speed) and the ringing after it are.
For a massless backbone with a tip mass this is the arm's dynamics to first order: the
elastic arm is in equilibrium with the tip load ``m_t·(g − a_tip)`` at every instant, which is
what the estimators model with the tip IMU's accelerometer (which measures the same ``a``).
Torque-off
pulleys are back-driven by their tendon until it is slack (a limp arm springs straight).
``configuration()`` and ``R_base_tip()`` give the arm's actual pose, so an IMU emulator fed
from ``plant.R_base_tip`` stays consistent with the servos and with the force applied.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from arm.errors import ArmError, InvalidConfigurationError, InvalidParameterError
from arm.kinematics import (
    jacobian_delta_over_theta,
    jacobian_x,
    tendon_angles,
    tendon_displacements,
    tip_position,
    tip_rotation,
)
from arm.params import ArmParams
from arm.servo_emulator import LoadFeedback
from arm.statics import equilibrium_configuration, tendon_tensions
from arm.tendon_mapping import TendonMapping


def _tip_position_scalar(u: float, v: float, length_m: float) -> tuple[float, float, float]:
    """The CC tip position ``L·[u·a(θ), v·a(θ), b(θ)]`` (m), a = (1 − cos θ)/θ², b = sin θ/θ,
    as :func:`estimation.force.tip_position_uv` (its series below θ = 1e-3), in scalars."""
    t = math.hypot(u, v)
    if t < 1e-3:
        t2 = t * t
        a, b = 0.5 - t2 / 24.0, 1.0 - t2 / 6.0 + t2 * t2 / 120.0
    else:
        half = math.sin(0.5 * t)
        a, b = 2.0 * half * half / (t * t), math.sin(t) / t
    return length_m * u * a, length_m * v * a, length_m * b


class ArmPlant:
    """Quasi-static arm driven by tendon positions.

    Args:
        params: the arm's true parameters.
        mapping: the true drive geometry (pulley radius, directions, the ticks at which each
            tendon is just taut with the arm straight). The controller's mapping should match
            it after calibration.
    """

    def __init__(self, params: ArmParams | None = None,
                 mapping: TendonMapping | None = None, *, tip_mode_hz: float = 5.0,
                 tip_mode_damping: float = 0.2) -> None:
        self.params = params or ArmParams()
        self._omega = 2.0 * math.pi * tip_mode_hz
        self._zeta = tip_mode_damping
        # the tip's velocity and acceleration as it follows the quasi-static trajectory
        # through the first mode (the filter's state), and when it was last advanced
        self._tip_vel_f = np.zeros(3)
        self._tip_acc_f = np.zeros(3)
        self._motion_t: float | None = None
        self.mapping = mapping or TendonMapping()
        if self.mapping.n != self.params.n_tendons:
            raise InvalidParameterError(
                f"plant: {self.mapping.n} servos for {self.params.n_tendons} tendons")
        self._lock = threading.Lock()
        self._massive = self.params.tip_mass_kg > 0.0 or self.params.backbone_mass_kg > 0.0
        self._psi = np.zeros(2)
        self._tensions = np.zeros(self.mapping.n)
        self._force_base_n = np.zeros(3)
        self._specific_load: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._tip_accel_base = np.zeros(3)  # the tip's acceleration relative to the base
        # signed metres per tick of each pulley (the drive geometry's, for the velocities)
        self._metres_per_tick = [d * self.mapping.metres_per_tick for d in self.mapping.directions]
        self._last_key: tuple[float, ...] | None = None
        self.updates = 0
        self.solver_failures = 0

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

    def set_specific_load(self, f_base_mps2: ArrayLike) -> None:
        """The specific load on the arm's mass in the base frame (m/s²): gravity less the
        base's acceleration, ``R_world_baseᵀ·(g·e_z − a_world)`` (``estimation.selfload.
        specific_load_base``). Ignored by a massless arm (the default parameters)."""
        f = np.asarray(f_base_mps2, dtype=float)
        if f.shape != (3,) or not np.all(np.isfinite(f)):
            raise InvalidConfigurationError(f"specific load must be 3 finite numbers (m/s²), "
                                            f"got {f_base_mps2!r}")
        with self._lock:
            self._specific_load = (float(f[0]), float(f[1]), float(f[2]))

    def specific_load_base_mps2(self) -> NDArray[np.float64]:
        with self._lock:
            return np.array(self._specific_load)

    def tip_force_base_n(self) -> NDArray[np.float64]:
        with self._lock:
            return self._force_base_n.copy()

    # -- the emulator hook ------------------------------------------------------------------
    def update(self, now_s: float, positions_ticks: Mapping[int, float],
               torque_on: Mapping[int, bool],
               velocities_ticks_s: Mapping[int, float] | None = None,
               accels_ticks_s2: Mapping[int, float] | None = None) -> LoadFeedback:
        """The emulator's refresh (Present Load): with the pulleys' velocities and
        accelerations the tip mass's inertia is that of this instant, as for the IMU's view."""
        self._set_motion(now_s, positions_ticks, torque_on, velocities_ticks_s, accels_ticks_s2)
        return self._refresh(positions_ticks, torque_on)[1]

    def _set_motion(self, now_s: float | None, positions_ticks: Mapping[int, float],
                    torque_on: Mapping[int, bool],
                    velocities_ticks_s: Mapping[int, float] | None,
                    accels_ticks_s2: Mapping[int, float] | None) -> None:
        """Advance the tip's first-mode response to ``now_s`` (s, monotonic) towards the
        quasi-static trajectory's velocity now: its velocity ``z1 = H·v_qs`` and acceleration
        ``z2 = ż1 = H·a_qs`` (``H = ω²/(s² + 2ζωs + ω²)``), in steps of ≤ 1 ms with ``v_qs``
        held (it is continuous: the motors' accelerations, bang-bang at each goal step, are
        not sampled). A call older than the last (another thread's) or after more than 0.2 s
        restarts the response at the trajectory's own motion."""
        if velocities_ticks_s is None or accels_ticks_s2 is None or now_s is None:
            return
        v_qs, a_qs = self.tip_motion_base(positions_ticks, velocities_ticks_s, accels_ticks_s2,
                                          torque_on)
        w, z = self._omega, self._zeta
        with self._lock:
            last = self._motion_t
            if last is not None and now_s < last:
                return
            if last is None or now_s - last > 0.2:
                self._tip_vel_f, self._tip_acc_f = v_qs, a_qs
            else:
                dt_total = now_s - last
                n = max(1, math.ceil(dt_total / 1e-3))
                h = dt_total / n
                z1, z2 = self._tip_vel_f.copy(), self._tip_acc_f.copy()
                for _ in range(n):  # semi-implicit Euler (stable for ω·h ≪ 2)
                    z2 = z2 + h * (w * w * (v_qs - z1) - 2.0 * z * w * z2)
                    z1 = z1 + h * z2
                self._tip_vel_f, self._tip_acc_f = z1, z2
            self._motion_t = now_s
            self._tip_accel_base = self._tip_acc_f.copy()

    def configuration_for(self, positions_ticks: Mapping[int, float],
                          torque_on: Mapping[int, bool],
                          velocities_ticks_s: Mapping[int, float] | None = None,
                          accels_ticks_s2: Mapping[int, float] | None = None,
                          now_s: float | None = None) -> NDArray[np.float64]:
        """The configuration (and the plant's state) at these pulley positions: what a sensor
        sampling the arm at that instant sees, whatever another thread refreshes meanwhile.
        With the pulleys' velocities and accelerations and the time ``now_s`` (s, monotonic),
        the tip's acceleration relative to the base is advanced first (see the module
        docstring): the tip mass's inertial load from then on."""
        self._set_motion(now_s, positions_ticks, torque_on, velocities_ticks_s, accels_ticks_s2)
        return self._refresh(positions_ticks, torque_on)[0]

    def tip_motion_base(self, positions_ticks: Mapping[int, float],
                        velocities_ticks_s: Mapping[int, float],
                        accels_ticks_s2: Mapping[int, float],
                        torque_on: Mapping[int, bool]
                        ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The quasi-static tip trajectory's velocity and acceleration relative to the base
        (m/s, m/s², base frame) as the pulleys move: of the tip position ``p(q)`` the held
        tendons give (the unloaded pull-only statics; the self-load's sag is left out of the
        kinematics), ``v = J·q̇`` and ``a = J·q̈ + q̇ᵀ·H·q̇`` by the differences of
        ``p(q ± hq̇ + ½h²q̈)`` and ``p(q)``, h = 1 ms. The base's rotation rates are neglected
        (as in :mod:`estimation.selfload`). A limp pulley contributes no motion."""
        from estimation.force import unloaded_configuration_uv

        ids = self.mapping.ids
        h = 1e-3
        q_mid: list[float] = []
        q_plus: list[float] = []
        q_minus: list[float] = []
        moving = False
        for k, i in enumerate(ids):
            if not torque_on.get(i, False):  # limp: slack, no motion of its own
                q_mid.append(-1.0)
                q_plus.append(-1.0)
                q_minus.append(-1.0)
                continue
            mpt = self._metres_per_tick[k]
            qk = mpt * (positions_ticks[i] - self.mapping.zero_offsets_ticks[k])
            a = h * mpt * velocities_ticks_s[i]
            b = 0.5 * h * h * mpt * accels_ticks_s2[i]
            moving = moving or a != 0.0 or b != 0.0
            q_mid.append(qk)
            q_plus.append(qk + a + b)
            q_minus.append(qk - a + b)
        if not moving:
            return np.zeros(3), np.zeros(3)
        L = self.params.length_m
        p0, p1, p2 = (_tip_position_scalar(*unloaded_configuration_uv(qq, self.params), L)
                      for qq in (q_plus, q_mid, q_minus))
        return (np.array([(p0[j] - p2[j]) / (2.0 * h) for j in range(3)]),
                np.array([(p0[j] - 2.0 * p1[j] + p2[j]) / (h * h) for j in range(3)]))

    def tip_accel_base_mps2(self) -> NDArray[np.float64]:
        """The tip's acceleration relative to the base the plant loads the tip mass with."""
        with self._lock:
            return self._tip_accel_base.copy()

    def _refresh(self, positions_ticks: Mapping[int, float], torque_on: Mapping[int, bool]
                 ) -> tuple[NDArray[np.float64], LoadFeedback]:
        ids = self.mapping.ids
        q_act = self.mapping.displacements_m({i: positions_ticks[i] for i in ids})
        on = np.array([bool(torque_on.get(i, False)) for i in ids])
        q_eff = np.where(on, q_act, -1.0)  # limp tendons carry nothing
        with self._lock:
            force = self._force_base_n.copy()
            f_self = self._specific_load if self._massive else (0.0, 0.0, 0.0)
            f_tip: tuple[float, float, float] | None = None
            if self.params.tip_mass_kg > 0.0 and self._tip_accel_base.any():
                a = self._tip_accel_base
                f_tip = (f_self[0] - float(a[0]), f_self[1] - float(a[1]),
                         f_self[2] - float(a[2]))
            # the specific load to 0.01 m/s² (0.4 mN on 40 g): a wobble needs no solve per step
            key = (*np.round(q_act, 9), *on.astype(float), *force, *np.round(f_self, 2),
                   *np.round(f_tip or (0.0, 0.0, 0.0), 2))
            same = key == self._last_key
            psi, tensions = self._psi.copy(), self._tensions.copy()
        if not same:  # the solve is skipped, never the back-drive (several callers share this)
            psi = self._solve(q_eff, force, psi, f_self, f_tip)
            tensions = np.asarray(tendon_tensions(psi, q_eff, self.params), dtype=float)
        backdrive: dict[int, float] = {}
        if not on.all():
            q_geom = np.asarray(tendon_displacements(psi, self.params), dtype=float)
            for k, servo_id in enumerate(ids):
                if not on[k] and q_act[k] > q_geom[k]:
                    # the tendon pulls the free pulley until it is just slack
                    backdrive[servo_id] = (self.mapping.zero_offsets_ticks[k]
                                           + self.mapping.directions[k] * q_geom[k]
                                           / self.mapping.metres_per_tick)
        if not same:
            with self._lock:
                self._psi = psi
                self._tensions = tensions
                self._last_key = key
                self.updates += 1
        loads = self.mapping.load_fractions(tensions)
        return psi, LoadFeedback(dict(zip(ids, (float(x) for x in loads), strict=True)),
                                 backdrive)

    def _solve(self, q_eff: NDArray[np.float64], force: NDArray[np.float64],
               psi0: NDArray[np.float64],
               f_self: tuple[float, float, float] = (0.0, 0.0, 0.0),
               f_tip: tuple[float, float, float] | None = None) -> NDArray[np.float64]:
        """Equilibrium via :func:`arm.statics.equilibrium_configuration`, warm-started by an
        exact active-set solve of the piecewise-linear tendon statics (the model's damped
        Newton alone takes up to tens of ms from a cold start; warm, it confirms in one or two
        residual evaluations, which keeps the emulator's replies on time). Without any load,
        the estimators' exact active-set solve (``unloaded_configuration_uv``). With a load (a
        tip force, the arm's own mass), the estimators' statics
        (:func:`estimation.selfload.loaded_configuration_uv`: pull-only CC, the tip force
        through the rod's shape and twist), from the last equilibrium;
        ``f_tip``: the tip mass's own specific load when it accelerates relative to the base."""
        if not any(f_self) and not force.any() and f_tip is None:
            # no load at all: the exact active-set solve of the same statics (18 µs; the
            # Newton confirmation below costs ~1 ms, at every IMU sample of a move)
            from estimation.force import unloaded_configuration_uv

            u, v = unloaded_configuration_uv(q_eff, self.params)
            theta = float(np.hypot(u, v))
            return np.array([theta, float(np.arctan2(v, u)) if theta > 0 else 0.0])
        # one statics with the estimators' (issue 12): the tip force, a contact's and the tip
        # mass's, acts through the rod's shape and twist (estimation.rodshape). Newton starts
        # from the last equilibrium (a call's inputs are a step from the last's); should it
        # fail from there, from the active-set solve of these tendons and force
        from estimation.projection import psi_from_uv, uv_from_psi
        from estimation.selfload import loaded_configuration_uv

        def loaded_from(start: NDArray[np.float64]) -> NDArray[np.float64] | None:
            u0, v0 = uv_from_psi(start).tolist()
            w = loaded_configuration_uv(q_eff, self.params, f_self, w0=(u0, v0),
                                        tip_force_base_n=force, f_tip=f_tip)
            return psi_from_uv(w) if all(map(math.isfinite, w)) else None

        psi = loaded_from(psi0)
        if psi is not None:
            return psi
        guess = self._active_set_guess(q_eff, force, psi0)
        psi = loaded_from(guess)
        if psi is not None:
            return psi
        if any(f_self) or f_tip is not None:
            self.solver_failures += 1
            return guess
        try:  # a tip force alone that Newton could not solve: the CC arc's damped Newton
            return np.asarray(equilibrium_configuration(
                q_eff, self.params, tip_force_base=force, psi0=guess, tol=1e-10), dtype=float)
        except ArmError:
            self.solver_failures += 1
            return guess

    def _active_set_guess(self, q_eff: NDArray[np.float64], force: NDArray[np.float64],
                          psi0: NDArray[np.float64]) -> NDArray[np.float64]:
        """k_b·w − Mᵀ·k·max(0, q − M·w) = J_wᵀ·F in w = (θ cos δ, θ sin δ): linear on each set
        of taut tendons; the force term is refreshed a few times (fixed point)."""
        p = self.params
        phi = tendon_angles(p)
        m = p.pitch_radius_m * np.stack([np.cos(phi), -np.sin(phi)], axis=-1)
        k, k_b = p.tendon_stiffness_n_per_m, p.bending_stiffness_nm_per_rad
        w = np.array([psi0[0] * np.cos(psi0[1]), psi0[0] * np.sin(psi0[1])])
        has_force = bool(np.any(force))
        for _ in range(6 if has_force else 1):
            g = self._generalized_force(w, force) if has_force else np.zeros(2)
            taut = (q_eff - m @ w) > 0.0
            for _ in range(8):
                ma = m[taut]
                a = k_b * np.eye(2) + k * ma.T @ ma
                w_new = np.linalg.solve(a, k * ma.T @ q_eff[taut] + g)
                new_taut = (q_eff - m @ w_new) > 0.0
                if np.array_equal(new_taut, taut):
                    break
                taut = new_taut
            done = float(np.linalg.norm(w_new - w)) < 1e-10
            w = w_new
            if done:
                break
        theta = float(np.hypot(w[0], w[1]))
        return np.array([theta, float(np.arctan2(w[1], w[0])) if theta > 0 else 0.0])

    def _generalized_force(self, w: NDArray[np.float64],
                           force: NDArray[np.float64]) -> NDArray[np.float64]:
        theta = float(np.hypot(w[0], w[1]))
        delta = float(np.arctan2(w[1], w[0])) if theta > 0 else 0.0
        jx = np.asarray(jacobian_x([theta, delta], self.params))
        jd = np.asarray(jacobian_delta_over_theta([theta, delta], self.params))
        c, s = np.cos(delta), np.sin(delta)
        j_w = np.stack([jx[:, 0] * c - jd * s, jx[:, 0] * s + jd * c], axis=-1)  # (6, 2)
        return j_w[:3].T @ force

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
