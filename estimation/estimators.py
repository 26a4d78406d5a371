"""One interface for every tip-force estimator: a sample in, a force estimate out.

``ForceEstimator.create(name, params, **options)`` builds ``"paper"``, ``"directional"`` or
``"observer"``. Each takes :class:`ForceSample` objects (tip orientation, base attitude,
reference configuration, optional tendon tensions, actuator commands and direction prior) in
:meth:`ForceEstimator.update` and returns a :class:`ForceEstimate` (force in the arm base
frame, N; its 3×3 covariance, N²; a validity flag and the reason when invalid).

Tare (:meth:`ForceEstimator.tare`, arm unloaded): the IMU's mounting/absolute-orientation error
is modelled as a constant rotation on the tip side, ``R_meas = R_true·B``; tare estimates ``B``
from the commanded configuration and removes it from every later sample (plus, when the
samples carry tensions, the Present-Load offsets). The BNO08x's ≈2° static error is mostly such
a bias; what remains is noise and heading drift.

Frames: ``R_world_tip`` is the tip (IMU, after its mounting rotation) in the world frame the
autopilot's attitude uses (NED for both PX4 and ArduPilot: z down); ``R_world_base`` is the arm
base's attitude (autopilot attitude times the fixed airframe-to-arm-base rotation). Then
``R_base_tip = R_world_baseᵀ·R_world_tip``.
"""

from __future__ import annotations

import inspect
import math
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from arm import ArmParams
from estimation.force import (
    cc_constants,
    estimate_force_paper_scalar,
    holding_tensions_uv,
    jacobian_v_psi,
    jacobian_v_uv_scalar,
    tendon_displacements_uv,
    tendon_tensions_uv,
    tip_rotation_uv,
    unloaded_configuration_cov_uv,
)
from estimation.force_errors import InvalidSampleError, UnknownEstimatorError
from estimation.projection import uv_from_orientation_scalar
from estimation.rodshape import rod_jacobian_delta_uv, rod_jacobian_delta_uv_from
from estimation.selfload import (
    GRAVITY_M_S2,
    has_self_load,
    loaded_configuration_uv,
    self_load_generalized_uv,
    self_load_lateral_mass_kg,
    specific_load_base,
    tip_specific_load_base,
)

__all__ = [
    "GRAVITY_M_S2",
    "GRAVITY_WORLD_NED",
    "DirectionalEstimator",
    "ForceEstimate",
    "ForceEstimator",
    "ForceSample",
    "PaperEstimator",
    "Tare",
    "estimator_from_config",
]

#: Direction of gravity in the NED world frame (z down).
GRAVITY_WORLD_NED = np.array([0.0, 0.0, 1.0])
_EYE3 = np.eye(3)
_EYE3.setflags(write=False)
#: at most this many fixed-point passes of the directional estimator's magnitude through the
#: rod's shape (it stops when f changes by < 1e-6 N)
_SHAPE_ITER = 8


def _vec(x: ArrayLike | None, n: int, name: str) -> NDArray[np.float64] | None:
    if x is None:
        return None
    a = np.asarray(x, dtype=float)
    if a.shape != (n,):
        raise InvalidSampleError(f"{name} must have shape ({n},), got {a.shape}")
    if not np.isfinite(a).all():
        raise InvalidSampleError(f"{name} contains NaN or inf: {a}")
    return a


def _rot(x: ArrayLike, name: str) -> NDArray[np.float64]:
    R = np.asarray(x, dtype=float)
    if R.shape != (3, 3):
        raise InvalidSampleError(f"{name} must be a 3x3 rotation matrix, got shape {R.shape}")
    if not np.isfinite(R).all():
        raise InvalidSampleError(f"{name} contains NaN or inf")
    err = np.abs(R.T @ R - _EYE3).max()
    if err > 1e-3 or np.linalg.det(R) < 0.0:
        raise InvalidSampleError(
            f"{name} is not a rotation matrix (|RᵀR − I| = {err:.2g}); normalise the quaternion"
        )
    return R


def _unit(x: ArrayLike, name: str) -> NDArray[np.float64]:
    v = _vec(x, 3, name)
    assert v is not None
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        raise InvalidSampleError(f"{name} must be a non-zero direction, got {v}")
    return v / n


@dataclass(frozen=True, slots=True)
class ForceSample:
    """One estimator input.

    Attributes:
        t_s: sample time (s, monotonic).
        R_world_tip: tip orientation in the world frame (3×3).
        psi_ref: reference (commanded, unloaded) configuration ``[theta_rad, delta_rad]``.
        R_world_base: arm-base attitude in the world frame (3×3); identity = a fixed rig.
        tensions_n: measured tendon tensions (N, from servo Present Load), shape (n,), or None.
        q_actuator_m: tendon displacements the servos hold (m), shape (n,): the encoder
            readings (pulley angle × radius) when available, else the commands; or None (then
            the estimator rebuilds them from ``psi_ref`` with its configured pretension).
        direction_base: unit direction prior of the tip force in the base frame, or None.
        direction_world: the same in the world frame (e.g. gravity ``(0, 0, 1)`` NED).
        accel_world_mps2: the base's linear acceleration in the world (NED) frame without
            gravity (m/s²), or None when unknown or stale: then an arm with mass
            (``tip_mass_kg``/``backbone_mass_kg``) is estimated with a = 0 and its covariance
            grows by (m_t + m_b/3)²·``missing_accel_sigma_mps2``² per axis.
        specific_force_tip_mps2: what the tip IMU's accelerometer measures, the specific
            force ``a_tip − g`` (m/s²) in the tip frame (the BNO08x's RVC acceleration rotated
            by ``R_imu_tipᵀ``), or None. With it, the tip mass's load is ``−m_t·s`` (its
            weight and its inertia, the arm's own moves included) instead of the base's
            ``m_t·(g − a)``; without it, a moving arm's tip inertia is unknown and the
            covariance grows by (m_t·``missing_tip_accel_sigma_mps2``)² per axis while the
            reference configuration moves.
        q_actuator_sigma_m: how uncertain ``q_actuator_m`` is (m, 1σ per tendon, taken as
            independent), or None (exact): the servos are read at the control rate and the
            reading is brought to the sample's time along each pulley's expected velocity
            q̇_i, so an error in that timing (its timestamps) or in the velocity (each servo's
            own acceleration) misses it by ∝ |q̇_i|: 0 at rest, largest in a fast move, where
            the estimators then trust what the held displacements imply less (issue 12).
    """

    t_s: float
    R_world_tip: NDArray[np.float64]
    psi_ref: NDArray[np.float64]
    R_world_base: NDArray[np.float64] = field(default_factory=lambda: _EYE3)
    tensions_n: NDArray[np.float64] | None = None
    q_actuator_m: NDArray[np.float64] | None = None
    direction_base: NDArray[np.float64] | None = None
    direction_world: NDArray[np.float64] | None = None
    accel_world_mps2: NDArray[np.float64] | None = None
    specific_force_tip_mps2: NDArray[np.float64] | None = None
    q_actuator_sigma_m: NDArray[np.float64] | None = None

    @classmethod
    def make(cls, t_s: float, R_world_tip: ArrayLike, psi_ref: ArrayLike, *,
             R_world_base: ArrayLike | None = None, tensions_n: ArrayLike | None = None,
             q_actuator_m: ArrayLike | None = None, direction_base: ArrayLike | None = None,
             direction_world: ArrayLike | None = None,
             accel_world_mps2: ArrayLike | None = None,
             specific_force_tip_mps2: ArrayLike | None = None,
             q_actuator_sigma_m: ArrayLike | None = None) -> ForceSample:
        """Validated construction (shapes, finiteness, rotations, unit directions)."""
        if not math.isfinite(float(t_s)):
            raise InvalidSampleError(f"t_s must be finite, got {t_s}")
        psi = _vec(psi_ref, 2, "psi_ref")
        assert psi is not None
        if psi[0] < 0.0:
            raise InvalidSampleError(f"psi_ref theta must be ≥ 0, got {psi[0]}")
        tens = None if tensions_n is None else np.asarray(tensions_n, dtype=float)
        if tens is not None and (tens.ndim != 1 or not np.isfinite(tens).all()):
            raise InvalidSampleError(f"tensions_n must be a finite 1-D array, got {tens}")
        qa = None if q_actuator_m is None else np.asarray(q_actuator_m, dtype=float)
        if qa is not None and (qa.ndim != 1 or not np.isfinite(qa).all()):
            raise InvalidSampleError(f"q_actuator_m must be a finite 1-D array, got {qa}")
        qs = None if q_actuator_sigma_m is None else np.asarray(q_actuator_sigma_m, dtype=float)
        if qs is not None and (qa is None or qs.shape != qa.shape or not np.isfinite(qs).all()):
            raise InvalidSampleError("q_actuator_sigma_m must be finite, of q_actuator_m's "
                                     f"shape, and only with q_actuator_m; got {qs}")
        return cls(
            t_s=float(t_s),
            R_world_tip=_rot(R_world_tip, "R_world_tip"),
            psi_ref=psi,
            R_world_base=_EYE3 if R_world_base is None else _rot(R_world_base,
                                                                  "R_world_base"),
            tensions_n=tens,
            q_actuator_m=qa,
            direction_base=None if direction_base is None else _unit(direction_base,
                                                                     "direction_base"),
            direction_world=None if direction_world is None else _unit(direction_world,
                                                                       "direction_world"),
            accel_world_mps2=_vec(accel_world_mps2, 3, "accel_world_mps2"),
            specific_force_tip_mps2=_vec(specific_force_tip_mps2, 3,
                                         "specific_force_tip_mps2"),
            q_actuator_sigma_m=qs,
        )

    @classmethod
    def from_base(cls, t_s: float, R_base_tip: ArrayLike, psi_ref: ArrayLike,
                  **kwargs: Any) -> ForceSample:
        """A validated sample from a tip orientation already in the base frame (e.g. from
        :func:`estimation.frames.tip_orientation_in_base`); the base attitude is then
        identity, so ``direction_world`` priors are not meaningful — give ``direction_base``."""
        return cls.make(t_s, R_base_tip, psi_ref, **kwargs)

    @property
    def R_base_tip(self) -> NDArray[np.float64]:
        return self.R_world_base.T @ self.R_world_tip

    def prior_direction_base(self) -> NDArray[np.float64] | None:
        """The direction prior in the base frame (base prior wins over a world prior)."""
        if self.direction_base is not None:
            return self.direction_base
        if self.direction_world is not None:
            return self.R_world_base.T @ self.direction_world
        return None


@dataclass(frozen=True, slots=True)
class ForceEstimate:
    """One estimator output (force the environment applies to the tip, base frame).

    Attributes:
        t_s: time of the sample this estimate is for (s).
        force_base_n: (3,) N.
        covariance_n2: (3, 3) N²; large (≥ the estimator's ``unseen_sigma_n``²) along any
            direction the measurement cannot see.
        valid: False when the estimate must not be used (``reason`` says why).
        psi_measured: the measured configuration ``[theta_rad, delta_rad]``.
        load_mass_kg: with a gravity prior, the carried/hanging mass (kg), else None.
        reason: empty when valid.
    """

    t_s: float
    force_base_n: NDArray[np.float64]
    covariance_n2: NDArray[np.float64]
    valid: bool
    psi_measured: NDArray[np.float64]
    load_mass_kg: float | None = None
    reason: str = ""

    @property
    def magnitude_n(self) -> float:
        return float(np.linalg.norm(self.force_base_n))

    def sigma_n(self) -> NDArray[np.float64]:
        """Per-axis standard deviations (N)."""
        return np.sqrt(np.maximum(np.diag(self.covariance_n2), 0.0))


def _rotvec_of(R: NDArray[np.float64]) -> NDArray[np.float64]:
    c = min(1.0, max(-1.0, (np.trace(R) - 1.0) / 2.0))
    ang = math.acos(c)
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = math.sin(ang)
    if s < 1e-9:
        return 0.5 * axis
    return axis * (ang / (2.0 * s))


def _rot_of(rv: NDArray[np.float64]) -> NDArray[np.float64]:
    ang = float(np.linalg.norm(rv))
    if ang < 1e-12:
        return np.eye(3)
    k = rv / ang
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(ang) * K + (1.0 - math.cos(ang)) * (K @ K)


@dataclass(frozen=True)
class Tare:
    """A tare (:meth:`ForceEstimator.compute_tare`): the inverse of the tip-side orientation
    bias ``Bᵀ`` (right-multiplied onto the measured ``R_base_tip``), the Present-Load tension
    offsets (N, per tendon; None without tensions) and how many samples it averaged."""

    R_bias_inv: NDArray[np.float64]
    tension_offset_n: NDArray[np.float64] | None
    samples: int


class ForceEstimator(ABC):
    """Base class and factory of the tip-force estimators.

    Options common to every estimator (keyword arguments of :meth:`create`):
        imu_sigma_deg: per-axis noise of one tip-orientation sample after tare (deg).
        imu_bias_sigma_deg: residual orientation bias after tare (heading drift, tare error).
        unseen_sigma_n: standard deviation reported along force directions the estimator
            cannot observe (N).
        pretension_n: pretension the controller holds in every tendon (to rebuild actuator
            commands from ``psi_ref`` when a sample carries none).
        missing_accel_sigma_mps2: the base acceleration assumed (1σ per axis, m/s²) when a
            sample carries none, for an arm with mass (default 3: the flight envelope's
            ±3 m/s²); it widens the covariance, it does not bias the estimate.
        missing_tip_accel_sigma_mps2: the tip's own acceleration relative to the base assumed
            (1σ per axis, m/s²) for a tip mass when a sample carries no tip accelerometer
            reading (``specific_force_tip_mps2``) and the reference configuration moved since
            the previous sample (default 30: the arm's top-speed moves reach 29.5 m/s²).

    Self-load (:mod:`estimation.selfload`): with ``params.tip_mass_kg`` or
    ``params.backbone_mass_kg`` > 0, every estimator removes the arm's own weight and inertial
    load m·(g − a) in the base frame at the measured configuration, and the tare solves the
    loaded equilibrium at the tare's attitude. The tip mass's load comes from the tip
    accelerometer when the sample carries it (``specific_force_tip_mps2``: the arm's own moves
    included), else from the base's attitude and acceleration.
    """

    name: ClassVar[str] = ""
    _registry: ClassVar[dict[str, type[ForceEstimator]]] = {}
    #: whether this estimator's covariance is validated to bound its error on an arm held
    #: still (what a confident contact decision trusts, see :meth:`covariance_trusted`)
    covariance_bounds_error: ClassVar[bool] = False

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.name:
            ForceEstimator._registry[cls.name] = cls

    def __init__(self, params: ArmParams, *, imu_sigma_deg: float = 0.1,
                 unseen_sigma_n: float = 2.0, pretension_n: float = 0.0,
                 imu_bias_sigma_deg: float = 0.1, missing_accel_sigma_mps2: float = 3.0,
                 missing_tip_accel_sigma_mps2: float = 30.0) -> None:
        for key, value in (("imu_sigma_deg", imu_sigma_deg), ("unseen_sigma_n", unseen_sigma_n),
                           ("imu_bias_sigma_deg", imu_bias_sigma_deg),
                           ("pretension_n", pretension_n),
                           ("missing_accel_sigma_mps2", missing_accel_sigma_mps2),
                           ("missing_tip_accel_sigma_mps2", missing_tip_accel_sigma_mps2)):
            if not (math.isfinite(value) and value >= 0.0):
                raise InvalidSampleError(f"estimator option {key} must be finite and ≥ 0, "
                                         f"got {value}")
        self.params = params
        self.imu_sigma_rad = math.radians(imu_sigma_deg)
        self.imu_bias_sigma_rad = math.radians(imu_bias_sigma_deg)
        self.unseen_sigma_n = float(unseen_sigma_n)
        self.pretension_n = float(pretension_n)
        self.missing_accel_sigma_mps2 = float(missing_accel_sigma_mps2)
        self.missing_tip_accel_sigma_mps2 = float(missing_tip_accel_sigma_mps2)
        self.self_load = has_self_load(params)
        self._psi_ref_prev: tuple[float, float] | None = None
        self._R_bias_inv: NDArray[np.float64] | None = None  # Bᵀ, right-multiplied
        self._tension_offset_n: NDArray[np.float64] | None = None
        self._qa_key: tuple[float, float] | None = None
        self._qa = np.zeros(params.n_tendons)

    @classmethod
    def create(cls, name: str, params: ArmParams, **options: Any) -> ForceEstimator:
        """Build an estimator by name: ``"paper"``, ``"directional"`` or ``"observer"``.

        Each subclass registers its ``name`` when its module loads; the package
        (``estimation/__init__.py``) imports every estimator module, and Python runs it before
        any of its modules, so this factory needs to import none of them."""
        try:
            kind = cls._registry[name]
        except KeyError:
            raise UnknownEstimatorError(
                f"unknown estimator {name!r}; choose one of {', '.join(sorted(cls._registry))}"
            ) from None
        try:
            return kind(params, **options)
        except TypeError as exc:
            raise InvalidSampleError(f"bad option for estimator {name!r}: {exc}") from None

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(sorted(cls._registry))

    def covariance_trusted(self, sample: ForceSample) -> bool:
        """Whether the covariance of this sample's estimate bounds its error well enough for
        a contact to be decided on it at once (:class:`estimation.contact.ContactDetector`
        ``fast_sigma``): the estimator's is validated (``covariance_bounds_error``), and the
        tip's inertia is measured (a tip accelerometer reading) or there is no tip mass. A
        tip mass still ringing after a move, read without its accelerometer, is a load no
        covariance here accounts for once the reference stops."""
        return self.covariance_bounds_error and (
            self.params.tip_mass_kg <= 0.0 or sample.specific_force_tip_mps2 is not None)

    # -- shared helpers ---------------------------------------------------------------------
    def corrected_R_base_tip(self, sample: ForceSample) -> NDArray[np.float64]:
        """The sample's ``R_base_tip`` with the tare's bias removed."""
        R = (sample.R_world_tip if sample.R_world_base is _EYE3
             else sample.R_world_base.T @ sample.R_world_tip)
        return R if self._R_bias_inv is None else R @ self._R_bias_inv

    def corrected_tensions(self, sample: ForceSample) -> NDArray[np.float64] | None:
        if sample.tensions_n is None:
            return None
        if sample.tensions_n.shape != (self.params.n_tendons,):
            raise InvalidSampleError(f"tensions_n must have {self.params.n_tendons} entries, "
                                     f"got {sample.tensions_n.shape[0]}")
        if self._tension_offset_n is None:
            return sample.tensions_n
        return sample.tensions_n - self._tension_offset_n

    def specific_load(self, sample: ForceSample) -> tuple[float, float, float] | None:
        """The self-load's specific force in the base frame (m/s²), None for a massless
        arm."""
        if not self.self_load:
            return None
        return specific_load_base(sample.R_world_base, sample.accel_world_mps2)

    def tip_load(self, sample: ForceSample) -> tuple[float, float, float] | None:
        """The tip mass's specific load in the base frame (m/s²) from the tip accelerometer,
        ``g − a_tip`` (:func:`estimation.selfload.tip_specific_load_base`); None when the
        sample carries no accelerometer reading or the arm has no tip mass (then the tip takes
        the base's :meth:`specific_load`)."""
        s = sample.specific_force_tip_mps2
        if s is None or self.params.tip_mass_kg <= 0.0:
            return None
        return tip_specific_load_base(sample.R_world_base, sample.R_world_tip, s)

    def self_load_covariance(self, sample: ForceSample) -> float:
        """Variance (N², per axis) the unknown accelerations add (0 when known): the base's
        (missing ``accel_world_mps2``) on the mass that takes it, and, without a tip
        accelerometer reading, the tip's own motion while the reference configuration
        moves (a free move: the tip accelerates at up to 30 m/s² relative to the base)."""
        psi = (float(sample.psi_ref[0]), float(sample.psi_ref[1]))
        prev, self._psi_ref_prev = self._psi_ref_prev, psi
        if not self.self_load:
            return 0.0
        p = self.params
        tip_measured = sample.specific_force_tip_mps2 is not None and p.tip_mass_kg > 0.0
        var = 0.0
        if sample.accel_world_mps2 is None:
            m = (self_load_lateral_mass_kg(p) - p.tip_mass_kg) if tip_measured \
                else self_load_lateral_mass_kg(p)
            var += (m * self.missing_accel_sigma_mps2) ** 2
        if not tip_measured and p.tip_mass_kg > 0.0 and prev is not None \
                and abs(psi[0] - prev[0]) + abs(psi[1] - prev[1]) * psi[0] > 1e-5:
            var += (p.tip_mass_kg * self.missing_tip_accel_sigma_mps2) ** 2
        return var

    def actuator_commands(self, sample: ForceSample) -> NDArray[np.float64]:
        """Commanded tendon displacements (m): the sample's, or rebuilt from ``psi_ref``."""
        if sample.q_actuator_m is not None:
            return self._checked_q(sample.q_actuator_m)
        key = (float(sample.psi_ref[0]), float(sample.psi_ref[1]))
        if key != self._qa_key:
            self._qa = self._q_of_psi(sample.psi_ref)
            self._qa_key = key
        return self._qa

    def _checked_q(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        if q.shape != (self.params.n_tendons,):
            raise InvalidSampleError(f"q_actuator_m must have {self.params.n_tendons} "
                                     f"entries, got {q.shape[0]}")
        return q

    def _q_of_psi(self, psi_ref: NDArray[np.float64]) -> NDArray[np.float64]:
        w_ref = _w_of_psi(psi_ref)
        tau = holding_tensions_uv(w_ref, self.params, self.pretension_n)
        return np.asarray(tendon_displacements_uv(w_ref, self.params)
                          + tau / self.params.tendon_stiffness_n_per_m, dtype=float)

    def tare(self, samples: Iterable[ForceSample]) -> None:
        """Zero the estimator with the arm unloaded at the samples' ``psi_ref``:
        :meth:`apply_tare` of :meth:`compute_tare`. Raises :class:`InvalidSampleError` if
        given no samples."""
        self.apply_tare(self.compute_tare(samples))

    def compute_tare(self, samples: Iterable[ForceSample]) -> Tare:
        """The tare of the arm unloaded at the samples' ``psi_ref``, without applying it: it
        reads the parameters only, never the estimator's state, so another thread may
        compute it while this one estimates (the service's supervisor does; its IMU loop,
        which owns the estimator, applies it between two samples).

        Estimates the constant tip-side orientation bias ``B = R_trueᵀ·R_meas`` (mean rotation
        vector over the samples) and, when tensions are present, the Present-Load offsets.
        For an arm with mass the true configuration is the loaded equilibrium under its own
        weight at each sample's attitude (and acceleration), so the tare holds at any other
        attitude. Raises :class:`InvalidSampleError` if given no samples."""
        rvs = []
        offs = []
        n = 0
        for s in samples:
            n += 1
            q_a = (self._checked_q(s.q_actuator_m) if s.q_actuator_m is not None
                   else self._q_of_psi(s.psi_ref))
            w_true = _w_of_psi(s.psi_ref)
            f_b = self.specific_load(s)
            if f_b is not None:
                w_true = np.array(loaded_configuration_uv(q_a, self.params, f_b))
            R_true = tip_rotation_uv(w_true)
            R_meas = s.R_world_base.T @ s.R_world_tip
            rvs.append(_rotvec_of(R_true.T @ R_meas))
            if s.tensions_n is not None:
                model = tendon_tensions_uv(w_true, q_a, self.params)
                offs.append(s.tensions_n - model)
        if not rvs:
            raise InvalidSampleError("tare needs at least one sample of the unloaded arm")
        return Tare(_rot_of(np.mean(rvs, axis=0)).T,
                    np.mean(offs, axis=0) if offs else None, n)

    def apply_tare(self, tare: Tare) -> None:
        """Zero the estimator with a :meth:`compute_tare` result; forgets the filter state."""
        self._R_bias_inv = tare.R_bias_inv
        self._tension_offset_n = tare.tension_offset_n
        self.reset()

    def reset(self) -> None:  # noqa: B027  (optional hook: stateless estimators keep none)
        """Forget filter state (not the tare)."""

    @abstractmethod
    def update(self, sample: ForceSample) -> ForceEstimate:
        """Process one sample and return the current estimate."""

    def run(self, samples: Iterable[ForceSample]) -> list[ForceEstimate]:
        return [self.update(s) for s in samples]


def _w_of_psi(psi: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.array([psi[0] * math.cos(psi[1]), psi[0] * math.sin(psi[1])])


def _null_projector(J: NDArray[np.float64], rcond: float = 1e-9) -> NDArray[np.float64]:
    """Projector onto the null space of the (3×m) matrix's transpose: directions a force can
    take without changing the generalised force Jᵀ F."""
    U, s, _ = np.linalg.svd(J, full_matrices=True)
    rank = int(np.sum(s > rcond * max(float(s[0]), 1e-300)))
    Un = U[:, rank:]
    return Un @ Un.T


class PaperEstimator(ForceEstimator):
    """The paper's method (see :mod:`estimation.force`): ``F = (J_vᵀ)⁺ K_ψ (ψ̄ − ψ_ref)``.

    Options: ``average_n`` (default 3, as the paper: mean of the last n estimates) plus the
    common ones. The covariance propagates the IMU noise through the estimate and adds
    ``unseen_sigma_n``² along the directions (J_vᵀ)⁺ never reports (its null space: the
    in-plane direction perpendicular to J_vθ, and the axial one at θ = 0).
    """

    name = "paper"

    def __init__(self, params: ArmParams, *, average_n: int = 3, **common: Any) -> None:
        super().__init__(params, **common)
        if isinstance(average_n, bool) or not isinstance(average_n, int) or average_n < 1:
            raise InvalidSampleError(f"average_n must be an integer ≥ 1, got {average_n!r}")
        self.average_n = average_n
        self._recent: deque[tuple[float, float, float]] = deque(maxlen=average_n)
        self._cov_key: tuple[float, float] | None = None
        self._cov = np.zeros((3, 3))

    def reset(self) -> None:
        self._recent.clear()

    def _covariance(self, theta_ref: float, delta_ref: float) -> NDArray[np.float64]:
        key = (theta_ref, delta_ref)
        if key == self._cov_key:
            return self._cov
        cst = cc_constants(self.params)
        psi = np.array([theta_ref, delta_ref])
        J = jacobian_v_psi(psi, self.params)
        K = np.diag([cst.paper_k_theta, cst.paper_k_delta_per_theta2 * theta_ref**2])
        G = np.linalg.pinv(J.T, rcond=1e-12) @ K  # F = G Δψ
        s = self.imu_sigma_rad
        # Δθ̄ noise σ; Δδ̄ noise σ/sin θ (capped at π).
        sd = min(math.pi, s / max(math.sin(theta_ref), 1e-12))
        b = self.imu_bias_sigma_rad
        sb = min(math.pi, b / max(math.sin(theta_ref), 1e-12))
        cov = (G @ np.diag([s * s, sd * sd]) @ G.T) / self.average_n
        cov = cov + G @ np.diag([b * b, sb * sb]) @ G.T
        cov = cov + self.unseen_sigma_n**2 * _null_projector(J)
        self._cov_key = key
        self._cov = cov
        return cov

    def update(self, sample: ForceSample) -> ForceEstimate:
        Rl = self.corrected_R_base_tip(sample).tolist()
        th = float(sample.psi_ref[0])
        de = float(sample.psi_ref[1])
        f_b = self.specific_load(sample)
        if f_b is None:
            f = estimate_force_paper_scalar(Rl, th, de, self.params)
        else:
            # self-load at the measured configuration, in ψ = (θ, δ) at the paper's ψ_ref
            ub, vb = uv_from_orientation_scalar(Rl)
            f_t = self.tip_load(sample)
            t = f_b if f_t is None else f_t
            mt = self.params.tip_mass_kg
            jc = jacobian_v_uv_scalar(ub, vb, self.params.length_m)
            dj = rod_jacobian_delta_uv(ub, vb, (mt * t[0], mt * t[1], mt * t[2]),
                                       self.actuator_commands(sample).tolist(), self.params)
            qu, qv = self_load_generalized_uv(ub, vb, f_b, self.params, f_t,
                                              (jc[0] + dj[0], jc[1] + dj[1], jc[2] + dj[2],
                                               jc[3] + dj[3], jc[4] + dj[4]))
            c, s_ = math.cos(de), math.sin(de)
            f = estimate_force_paper_scalar(Rl, th, de, self.params,
                                            self_theta=c * qu + s_ * qv,
                                            self_delta=th * (c * qv - s_ * qu))
        recent = self._recent
        recent.append(f)
        m = len(recent)
        if m > 1:
            sx = sy = sz = 0.0
            for fx, fy, fz in recent:
                sx += fx
                sy += fy
                sz += fz
            F = np.array((sx / m, sy / m, sz / m))
        else:
            F = np.array(f)
        r13 = Rl[0][2]
        r23 = Rl[1][2]
        psi_bar = np.array([math.atan2(math.hypot(r13, r23), Rl[2][2]), math.atan2(r23, r13)])
        valid = math.isfinite(f[0] + f[1] + f[2])
        cov = self._covariance(th, de)
        if sample.q_actuator_sigma_m is not None and sample.q_actuator_m is not None:
            cov = cov + self._reference_covariance(sample, th, de)
        extra = self.self_load_covariance(sample)
        if extra > 0.0:
            cov = cov + extra * _EYE3
        return ForceEstimate(sample.t_s, F, cov, valid, psi_bar,
                             reason="" if valid else "non-finite estimate")

    def _reference_covariance(self, sample: ForceSample, th: float, de: float
                              ) -> NDArray[np.float64]:
        """What an uncertain reference (``ForceSample.q_actuator_sigma_m``) adds: ψ_ref's
        covariance through F = G·(ψ̄ − ψ_ref) (the estimate is unchanged: it has no other
        reference; its covariance says how well it knows this one)."""
        assert sample.q_actuator_m is not None and sample.q_actuator_sigma_m is not None
        cov_w = unloaded_configuration_cov_uv(sample.q_actuator_m, sample.q_actuator_sigma_m,
                                              self.params)
        if th <= 1e-9:
            return np.zeros((3, 3))
        cst = cc_constants(self.params)
        J = jacobian_v_psi(np.array([th, de]), self.params)
        u, v = th * math.cos(de), th * math.sin(de)
        # K·∂ψ/∂w, with K_δδ ∝ θ² against ∂δ/∂w ∝ 1/θ²: regular as θ → 0
        KJ = np.array([[cst.paper_k_theta * u / th, cst.paper_k_theta * v / th],
                       [-cst.paper_k_delta_per_theta2 * v, cst.paper_k_delta_per_theta2 * u]])
        G = np.linalg.pinv(J.T, rcond=1e-12) @ KJ
        return np.asarray(G @ cov_w @ G.T, dtype=float)


@dataclass(frozen=True)
class DirectionPrior:
    """What is known of a tip force's direction, fixed in the base or in the world frame;
    ``gravity`` marks a carried or hanging load (its mass is then reportable)."""

    base: NDArray[np.float64] | None = None
    world: NDArray[np.float64] | None = None
    gravity: bool = False

    def direction_base(self, sample: ForceSample) -> tuple[NDArray[np.float64] | None, bool]:
        """The unit direction in the base frame for ``sample`` (a per-sample direction wins)
        and whether it is gravity; ``(None, False)`` when nothing is known."""
        d = sample.prior_direction_base()
        if d is not None:
            return d, False
        if self.base is not None:
            return self.base, False
        if self.world is not None:
            return sample.R_world_base.T @ self.world, self.gravity
        return None, False


def parse_direction_prior(prior: Any) -> DirectionPrior:
    """A :class:`DirectionPrior` from ``None`` or ``"none"``, ``"gravity"``,
    ``("base", [x, y, z])`` or ``("world", [x, y, z])``."""
    if prior is None or prior == "none":
        return DirectionPrior()
    if prior == "gravity":
        return DirectionPrior(world=GRAVITY_WORLD_NED.copy(), gravity=True)
    if isinstance(prior, tuple | list) and len(prior) == 2 and prior[0] in ("base", "world"):
        v = _unit(prior[1], f"prior direction ({prior[0]})")
        return DirectionPrior(base=v) if prior[0] == "base" else DirectionPrior(world=v)
    raise InvalidSampleError(
        f"prior must be None, 'gravity', ('base', [x, y, z]) or ('world', [x, y, z]); "
        f"got {prior!r}"
    )


class DirectionalEstimator(ForceEstimator):
    """Full tip force when its direction is known: ``F = f·d``.

    The CC statics give the generalised force that holds the arm at the measured
    configuration w̄ against the backbone and the pull-only tendons held at the commanded
    displacements, ``F* = ∇E(w̄) − J_qᵀ τ(w̄)`` (no linearisation: slack tendons, the active
    term and large deflections are all in it); the tip force ``f·d`` produces ``Jᵀ d·f``,
    so ``f = aᵀF*/|a|²`` with ``a = Jᵀ d``, where ``J = J_v(w̄) + ΔJ`` is the CC Jacobian
    plus the rod's shape under the tip force (contact and tip mass) and its twist
    (:func:`estimation.rodshape.rod_jacobian_delta_uv`; f and ΔJ by a fixed point).

    The direction comes from the sample (``direction_base`` / ``direction_world``) or from the
    ``prior`` option: ``"gravity"`` (a carried or hanging load: then ``load_mass_kg`` is
    reported), ``("base", [x, y, z])`` or ``("world", [x, y, z])`` (a user direction, e.g. a
    perch surface's normal). Without a direction the estimate is invalid. It is also invalid
    when the direction is one the tip rotation cannot see (|a| tiny, e.g. an axial force at
    θ = 0). Options: ``average_n`` (default 1), ``model_rel_sigma`` (relative model error of
    the CC statics, default 0.03), ``torsion_rel_per_rad2`` (0.25: the rod's twist is modelled
    linearised, :mod:`estimation.rodshape`; what it leaves of the part of the force acting
    across the bending plane, ≈ 0.25·θ² relative on the 3-D rod twin where the CC arc alone
    errs by 1.9·θ², is reported in the covariance) and the common ones.
    """

    name = "directional"

    def __init__(self, params: ArmParams, *, prior: Any = None, average_n: int = 1,
                 model_rel_sigma: float = 0.03, torsion_rel_per_rad2: float = 0.25,
                 **common: Any) -> None:
        super().__init__(params, **common)
        self._prior = parse_direction_prior(prior)
        if isinstance(average_n, bool) or not isinstance(average_n, int) or average_n < 1:
            raise InvalidSampleError(f"average_n must be an integer ≥ 1, got {average_n!r}")
        if not (math.isfinite(model_rel_sigma) and model_rel_sigma >= 0.0):
            raise InvalidSampleError(f"model_rel_sigma must be ≥ 0, got {model_rel_sigma}")
        if not (math.isfinite(torsion_rel_per_rad2) and torsion_rel_per_rad2 >= 0.0):
            raise InvalidSampleError(f"torsion_rel_per_rad2 must be ≥ 0, got "
                                     f"{torsion_rel_per_rad2}")
        self.average_n = average_n
        self.model_rel_sigma = float(model_rel_sigma)
        self.torsion_rel_per_rad2 = float(torsion_rel_per_rad2)
        self._recent: deque[float] = deque(maxlen=average_n)

    def reset(self) -> None:
        self._recent.clear()

    def _magnitude(self, u: float, v: float, q_a: list[float],
                   d: tuple[float, float, float],
                   f_b: tuple[float, float, float] | None = None,
                   f_t: tuple[float, float, float] | None = None,
                   dj: tuple[float, float, float, float, float] | None = None
                   ) -> tuple[float, float, tuple[float, float, float, float, float]]:
        """(f, |a|², ΔJ): least-squares magnitude along d at configuration (u, v), the
        self-load (specific load ``f_b``; the tip mass's own ``f_t`` when measured) removed.
        The tip force ``f·d + m_t·f_t`` acts through the CC Jacobian plus the rod's shape
        under it and its twist (:mod:`estimation.rodshape`), which depends on f: a fixed
        point, from the CC Jacobian; ΔJ is the rod's part found. ``dj``: use this rod part
        as it is (no iteration)."""
        cst = cc_constants(self.params)
        r = cst.pitch_radius_m
        k = cst.tendon_n_per_m
        sum_tc = sum_ts = 0.0
        for qa_i, c, s in zip(q_a, cst.cos_alpha, cst.sin_alpha, strict=True):
            slack = qa_i - r * (c * u + s * v)
            if slack > 0.0:
                sum_tc += k * slack * c
                sum_ts += k * slack * s
        g0 = cst.bending_nm_per_rad * u - r * sum_tc
        g1 = cst.bending_nm_per_rad * v - r * sum_ts
        mt = self.params.tip_mass_kg
        t = (f_b if f_t is None else f_t) if f_b is not None else None
        L = cst.length_m
        jc = jacobian_v_uv_scalar(u, v, L)
        frozen = dj is not None
        if dj is None:
            dj = (0.0, 0.0, 0.0, 0.0, 0.0)
        f = math.nan
        aa = 0.0
        bend = None  # the shape's fixed point of the pass before: a warm start for the next
        for _ in range(1 if frozen else _SHAPE_ITER):
            J = (jc[0] + dj[0], jc[1] + dj[1], jc[2] + dj[2], jc[3] + dj[3], jc[4] + dj[4])
            j00, j01, j11, j20, j21 = J
            h0, h1 = g0, g1
            if f_b is not None:
                qs0, qs1 = self_load_generalized_uv(u, v, f_b, self.params, f_t, J)
                h0 -= qs0
                h1 -= qs1
            a0 = j00 * d[0] + j01 * d[1] + j20 * d[2]
            a1 = j01 * d[0] + j11 * d[1] + j21 * d[2]
            aa = a0 * a0 + a1 * a1
            f_new = (a0 * h0 + a1 * h1) / aa if aa > 0.0 else math.nan
            done = not math.isfinite(f_new) or abs(f_new - f) < 1e-6
            f = f_new
            if done or frozen:
                break
            G = (f * d[0], f * d[1], f * d[2]) if t is None else (
                f * d[0] + mt * t[0], f * d[1] + mt * t[1], f * d[2] + mt * t[2])
            dj, bend = rod_jacobian_delta_uv_from(u, v, G, q_a, self.params, bend)
        return f, aa, dj

    def update(self, sample: ForceSample) -> ForceEstimate:
        R = self.corrected_R_base_tip(sample)
        w = uv_from_orientation_scalar(R)
        psi_bar = np.array([math.hypot(w[0], w[1]), math.atan2(w[1], w[0])])
        d, gravity = self._prior.direction_base(sample)
        big = self.unseen_sigma_n**2 * np.eye(3)
        if d is None:
            return ForceEstimate(sample.t_s, np.zeros(3), big, False, psi_bar,
                                 reason="no direction prior: give one (gravity, base, world)")
        q_a = self.actuator_commands(sample).tolist()
        u, v = float(w[0]), float(w[1])
        dt = (float(d[0]), float(d[1]), float(d[2]))
        f_b = self.specific_load(sample)
        f_t = self.tip_load(sample)
        f, aa, dj = self._magnitude(u, v, q_a, dt, f_b, f_t)
        cst = cc_constants(self.params)
        # |a| is a lever arm (m); below 1 % of L the direction is not seen.
        if not (aa > (0.01 * cst.length_m) ** 2 and math.isfinite(f)):
            return ForceEstimate(sample.t_s, np.zeros(3), big, False, psi_bar,
                                 reason="the prior direction is (almost) invisible to the tip "
                                        "rotation at this configuration")
        self._recent.append(f)
        f_mean = sum(self._recent) / len(self._recent)
        # Noise propagation: ∂f/∂w by central differences, IMU σ per axis.
        h = 1e-6
        gu = (self._magnitude(u + h, v, q_a, dt, f_b, f_t, dj)[0]
              - self._magnitude(u - h, v, q_a, dt, f_b, f_t, dj)[0]) / (2 * h)
        gv = (self._magnitude(u, v + h, q_a, dt, f_b, f_t, dj)[0]
              - self._magnitude(u, v - h, q_a, dt, f_b, f_t, dj)[0]) / (2 * h)
        var_f = (gu * gu + gv * gv) * (self.imu_sigma_rad**2 / len(self._recent)
                                      + self.imu_bias_sigma_rad**2)
        var_f += (self.model_rel_sigma * f_mean) ** 2
        # CC has no twist: the part of f carried by the generalised force across w is
        # overestimated by ≈ κθ² (3-D rod twin); report it as a relative error of that part.
        th2 = u * u + v * v
        if th2 > 0.0 and self.torsion_rel_per_rad2 > 0.0:
            j00, j01, j11, j20, j21 = jacobian_v_uv_scalar(u, v, cst.length_m)
            a0 = j00 * d[0] + j01 * d[1] + j20 * d[2]
            a1 = j01 * d[0] + j11 * d[1] + j21 * d[2]
            a_d = (-v * a0 + u * a1) / math.sqrt(th2)  # a's component across w
            frac_d = a_d * a_d / aa  # share of f coming through that component
            kt = self.torsion_rel_per_rad2 * th2 * frac_d
            var_f += (kt / (1.0 + kt) * f_mean) ** 2  # relative to the (inflated) estimate
        qs = sample.q_actuator_sigma_m
        if qs is not None and sample.q_actuator_m is not None:
            # an uncertain reference (ForceSample.q_actuator_sigma_m), tendon by tendon
            for i, s_i in enumerate(qs.tolist()):
                if s_i != 0.0:
                    qp, qm = list(q_a), list(q_a)
                    qp[i] += s_i
                    qm[i] -= s_i
                    df = 0.5 * (self._magnitude(u, v, qp, dt, f_b, f_t, dj)[0]
                                - self._magnitude(u, v, qm, dt, f_b, f_t, dj)[0])
                    var_f += df * df
        var_f += self.self_load_covariance(sample)
        cov = var_f * np.outer(d, d)
        mass = f_mean / GRAVITY_M_S2 if gravity else None
        return ForceEstimate(sample.t_s, f_mean * d, cov, True, psi_bar, load_mass_kg=mass)


def _option_names(kind: type[ForceEstimator]) -> set[str]:
    names: set[str] = set()
    for cls in kind.__mro__:
        init = cls.__dict__.get("__init__")
        if init is None or cls is object:
            continue
        params = inspect.signature(init).parameters
        names |= {n for n, p in params.items()
                  if p.kind is inspect.Parameter.KEYWORD_ONLY}
    return names


def estimator_from_config(section: Mapping[str, Any], params: ArmParams,
                          *, where: str = "estimator") -> ForceEstimator:
    """Build the estimator of an ``[estimator]`` TOML section.

    ``kind`` = "paper" | "directional" | "observer" (default "observer"); ``prior`` =
    "none" | "gravity"; ``prior_base`` / ``prior_world`` = [x, y, z] (a user direction);
    every other key is an option of that estimator (see its class), except ``contact_*``
    keys, which belong to :func:`estimation.contact.contact_detector_from_config`. A bad key
    or value raises :class:`InvalidSampleError` naming ``where.key``."""
    kind_name = section.get("kind", "observer")
    if not isinstance(kind_name, str) or kind_name not in ForceEstimator.names():
        raise UnknownEstimatorError(
            f"{where}.kind must be one of {', '.join(ForceEstimator.names())}, got {kind_name!r}"
        )
    kind = ForceEstimator._registry[kind_name]
    allowed = _option_names(kind)
    options: dict[str, Any] = {}
    for key, value in section.items():
        if key == "kind" or key.startswith("contact_"):
            continue
        if key in ("prior_base", "prior_world"):
            if "prior" not in allowed:
                raise InvalidSampleError(f"{where}.{key}: the {kind_name!r} estimator takes "
                                         f"no direction prior")
            options["prior"] = (key[6:], value)
            continue
        if key not in allowed:
            raise InvalidSampleError(f"unknown key {where}.{key} for kind = {kind_name!r}; "
                                     f"expected one of {', '.join(sorted(allowed))}")
        options[key] = value
    try:
        return kind(params, **options)
    except (InvalidSampleError, TypeError, ValueError) as exc:
        raise InvalidSampleError(f"in [{where}]: {exc}") from None
