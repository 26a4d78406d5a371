"""Arm parameters: one constant-curvature segment, SI units, validated on construction."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from arm.errors import InvalidParameterError
from continuum_payload.schema import KeyRange

# The paper's prototype (Table "Parameters of the aerial continuum robot").
PAPER_LENGTH_M = 0.222
PAPER_PITCH_RADIUS_M = 0.012
PAPER_BACKBONE_MODULUS_PA = 82e9
PAPER_BACKBONE_INERTIA_M4 = 0.2485e-12
PAPER_TENDON_MODULUS_PA = 2.34e9
PAPER_TENDON_AREA_M2 = 0.2642e-6

#: the fraction of the servos' no-load tendon speed a motion may use (``servos.speed_fraction``,
#: :class:`arm.controller.ArmController`'s ``speed_fraction``)
DEFAULT_SPEED_FRACTION = 0.8

#: ranges of ``[arm]`` keys (user-facing names and units) beyond "positive", as enforced on
#: construction; what mirrors such a key (the MAVLink parameter ARM_THETA_MAX) reads it here
ARM_KEY_RANGES: dict[str, KeyRange] = {"theta_max_deg": KeyRange(0.0, 180.0, lo_open=True)}


@dataclass(frozen=True, slots=True)
class ArmParams:
    """One segment of the arm. Defaults are the paper's prototype.

    Attributes (SI units):
        length_m: backbone length L (m).
        pitch_radius_m: radius r of the circle the tendons are routed on (m).
        backbone_modulus_pa: Young's modulus E_p of the NiTi backbone (Pa).
        backbone_inertia_m4: second moment of area I_p of the backbone (m⁴).
        tendon_modulus_pa: Young's modulus E_T of a tendon (Pa).
        tendon_area_m2: cross-section A of a tendon (m²).
        theta_max_rad: largest bending angle the arm is allowed to reach (rad).
        n_tendons: tendons, equally spaced (β = 2π/n); tendon i (0-based) at angle i·β from x_b.
        tendon_length_m: free tendon length that stretches under tension (m); ``None`` = L.
        tendon_phase_rad: angle of tendon 0 from x_b (rad); 0 for the paper's single segment.
        tip_mass_kg: mass carried at the tip (end disk, IMU, gripper) (kg). Its weight and
            inertial load, m·(g − a) in the base frame, act on the tip like an external force;
            the estimators remove it. Default 0 (no self-load: the paper's model, today's
            behaviour); set it for a real arm (the prototype's end disk + BNO08x ≈ 0.01–0.04 kg).
        backbone_mass_kg: mass spread evenly along the backbone (NiTi wire + spacer disks) (kg),
            default 0 (the 1.5 mm × 222 mm NiTi wire alone is ≈ 2.5 g).
        backbone_poisson_ratio: Poisson's ratio ν of the backbone (NiTi ≈ 0.33): its torsional
            stiffness is G·J = E·I/(1 + ν) for a round wire. A bent arm twists under a force
            across its bending plane; the estimators model that (:mod:`estimation.rodshape`).
    """

    length_m: float = PAPER_LENGTH_M
    pitch_radius_m: float = PAPER_PITCH_RADIUS_M
    backbone_modulus_pa: float = PAPER_BACKBONE_MODULUS_PA
    backbone_inertia_m4: float = PAPER_BACKBONE_INERTIA_M4
    tendon_modulus_pa: float = PAPER_TENDON_MODULUS_PA
    tendon_area_m2: float = PAPER_TENDON_AREA_M2
    theta_max_rad: float = math.radians(90.0)
    n_tendons: int = 4
    tendon_length_m: float | None = None
    tendon_phase_rad: float = 0.0
    tip_mass_kg: float = 0.0
    backbone_mass_kg: float = 0.0
    backbone_poisson_ratio: float = 0.33

    def __post_init__(self) -> None:
        positive = (
            "length_m",
            "pitch_radius_m",
            "backbone_modulus_pa",
            "backbone_inertia_m4",
            "tendon_modulus_pa",
            "tendon_area_m2",
            "theta_max_rad",
        )
        for name in positive:
            value = getattr(self, name)
            _check_real(name, value)
            if not value > 0.0:
                raise InvalidParameterError(f"arm parameter {name} must be positive, got {value!r}")
        theta_max = ARM_KEY_RANGES["theta_max_deg"]
        if not theta_max.contains(math.degrees(self.theta_max_rad)):
            raise InvalidParameterError(
                f"arm parameter theta_max_rad must be in {theta_max.text()} degrees "
                f"(at most π), got {self.theta_max_rad!r}"
            )
        if isinstance(self.n_tendons, bool) or not isinstance(self.n_tendons, int):
            raise InvalidParameterError(
                f"arm parameter n_tendons must be an integer, got {self.n_tendons!r}"
            )
        if self.n_tendons < 3:
            raise InvalidParameterError(
                f"arm parameter n_tendons must be at least 3 to bend in every plane, "
                f"got {self.n_tendons}"
            )
        if self.tendon_length_m is not None:
            _check_real("tendon_length_m", self.tendon_length_m)
            if not self.tendon_length_m > 0.0:
                raise InvalidParameterError(
                    f"arm parameter tendon_length_m must be positive, got {self.tendon_length_m!r}"
                )
        _check_real("tendon_phase_rad", self.tendon_phase_rad)
        for name in ("tip_mass_kg", "backbone_mass_kg"):
            value = getattr(self, name)
            _check_real(name, value)
            if not value >= 0.0:
                raise InvalidParameterError(f"arm parameter {name} must be ≥ 0, got {value!r}")
        _check_real("backbone_poisson_ratio", self.backbone_poisson_ratio)
        if not 0.0 <= self.backbone_poisson_ratio < 0.5:
            raise InvalidParameterError(f"arm parameter backbone_poisson_ratio must be in "
                                        f"[0, 0.5), got {self.backbone_poisson_ratio!r}")

    # Derived quantities -------------------------------------------------------------------
    @property
    def bending_stiffness_nm_per_rad(self) -> float:
        """E_p·I_p / L: the backbone's bending stiffness in configuration space (N·m/rad)."""
        return self.backbone_modulus_pa * self.backbone_inertia_m4 / self.length_m

    @property
    def tendon_stiffness_n_per_m(self) -> float:
        """E_T·A / L_t: axial stiffness of one tendon (N/m); ≈2785 N/m for the paper's arm."""
        free = self.length_m if self.tendon_length_m is None else self.tendon_length_m
        return self.tendon_modulus_pa * self.tendon_area_m2 / free

    @property
    def tendon_spacing_rad(self) -> float:
        """β = 2π / n_tendons (rad)."""
        return 2.0 * math.pi / self.n_tendons

    @property
    def theta_max_deg(self) -> float:
        return math.degrees(self.theta_max_rad)

    # Construction from the [arm] TOML section --------------------------------------------
    @classmethod
    def from_mapping(cls, section: Mapping[str, Any], *, where: str = "arm") -> ArmParams:
        """Build from a TOML-style mapping using the user-facing key names.

        Keys: ``length_m``, ``pitch_radius_m``, ``backbone_modulus_pa``, ``backbone_inertia_m4``,
        ``tendon_modulus_pa``, ``tendon_area_m2``, ``theta_max_deg``, ``n_tendons``,
        ``tendon_length_m``, ``tendon_phase_deg``, ``tip_mass_kg``, ``backbone_mass_kg``,
        ``backbone_poisson_ratio``.
        Missing keys take the paper's values (masses 0); an unknown key or a bad value raises
        :class:`InvalidParameterError` naming ``where.key``.
        """
        known = {f.name for f in fields(cls)} - {"theta_max_rad", "tendon_phase_rad"}
        known |= {"theta_max_deg", "tendon_phase_deg"}
        kwargs: dict[str, Any] = {}
        for key, value in section.items():
            if key not in known:
                raise InvalidParameterError(
                    f"unknown key {where}.{key}; expected one of {', '.join(sorted(known))}"
                )
            if key == "n_tendons":
                if isinstance(value, bool) or not isinstance(value, int):
                    raise InvalidParameterError(
                        f"{where}.n_tendons must be an integer, got {value!r}"
                    )
                kwargs[key] = value
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InvalidParameterError(f"{where}.{key} must be a number, got {value!r}")
            if key == "theta_max_deg":
                kwargs["theta_max_rad"] = math.radians(value)
            elif key == "tendon_phase_deg":
                kwargs["tendon_phase_rad"] = math.radians(value)
            else:
                kwargs[key] = float(value)
        try:
            return cls(**kwargs)
        except InvalidParameterError as exc:
            raise InvalidParameterError(f"in [{where}]: {exc}") from None

    def to_mapping(self) -> dict[str, Any]:
        """The inverse of :meth:`from_mapping` (user-facing key names and units)."""
        out: dict[str, Any] = {
            "length_m": self.length_m,
            "pitch_radius_m": self.pitch_radius_m,
            "backbone_modulus_pa": self.backbone_modulus_pa,
            "backbone_inertia_m4": self.backbone_inertia_m4,
            "tendon_modulus_pa": self.tendon_modulus_pa,
            "tendon_area_m2": self.tendon_area_m2,
            "theta_max_deg": self.theta_max_deg,
            "n_tendons": self.n_tendons,
            "tendon_phase_deg": math.degrees(self.tendon_phase_rad),
            "tip_mass_kg": self.tip_mass_kg,
            "backbone_mass_kg": self.backbone_mass_kg,
            "backbone_poisson_ratio": self.backbone_poisson_ratio,
        }
        if self.tendon_length_m is not None:
            out["tendon_length_m"] = self.tendon_length_m
        return out


def _check_real(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidParameterError(f"arm parameter {name} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise InvalidParameterError(f"arm parameter {name} must be finite, got {value!r}")
