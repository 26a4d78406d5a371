"""A stack of N constant-curvature segments (the design is modular and stackable).

Configuration: ``psi`` of shape ``(..., N, 2)``, row k = ``[theta_k, delta_k]`` of segment k
(k = 0 at the base), each expressed in the end frame of the segment below. The tip transform is
the product of the segment transforms; Jacobians are stacked to ``(..., 3, 2N)``.

**Tendon routing assumption.** Tendon i of segment j is anchored at segment j's end disk and
runs parallel to the backbone through every lower segment k < j, at that segment's pitch
radius r_k and at the same angle φ_{j,i} (the end frames carry no torsion, so angles are
preserved up the stack). Its displacement is therefore

    q_{j,i} = Σ_{k ≤ j} r_k · θ_k · cos(δ_k + φ_{j,i}),

so bending a lower segment also changes the lengths of every tendon above it: J_qψ is block
lower-triangular, and the drive must hold upper tendons against lower-segment motion. A tendon
of segment j has free length Σ_{k ≤ j} L_k, so it is softer (k_j = E_T·A / Σ L_k). Each
segment's tendons are offset by its ``tendon_phase_rad`` so the holes do not coincide.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from arm import kinematics as kin
from arm.errors import InvalidConfigurationError, InvalidParameterError
from arm.params import ArmParams


@dataclass(frozen=True)
class SegmentStack:
    """Segments from base to tip. A stack of one equals the single-segment model."""

    segments: tuple[ArmParams, ...]

    def __post_init__(self) -> None:
        if not self.segments:
            raise InvalidParameterError("a segment stack needs at least one segment")
        counts = {seg.n_tendons for seg in self.segments}
        if len(counts) != 1:
            raise InvalidParameterError(
                f"every segment must have the same n_tendons, got {sorted(counts)}"
            )

    @property
    def n_segments(self) -> int:
        return len(self.segments)

    @property
    def n_tendons(self) -> int:
        return self.segments[0].n_tendons

    @classmethod
    def from_mapping(cls, section: Mapping[str, Any]) -> SegmentStack:
        """From the ``[arm]`` TOML section: its keys define a segment; ``segments`` is either a
        count of identical segments or a list of tables, each overriding keys of the section
        for that segment (base first)."""
        base = {k: v for k, v in section.items() if k != "segments"}
        spec = section.get("segments", 1)
        if isinstance(spec, bool):
            raise InvalidParameterError(f"arm.segments must be a count or a list, got {spec!r}")
        if isinstance(spec, int):
            if spec < 1:
                raise InvalidParameterError(f"arm.segments must be at least 1, got {spec}")
            one = ArmParams.from_mapping(base)
            return cls(tuple(one for _ in range(spec)))
        if isinstance(spec, Sequence) and not isinstance(spec, str) and spec:
            segs = []
            for i, override in enumerate(spec):
                if not isinstance(override, Mapping):
                    raise InvalidParameterError(f"arm.segments[{i}] must be a table")
                segs.append(
                    ArmParams.from_mapping({**base, **override}, where=f"arm.segments[{i}]")
                )
            return cls(tuple(segs))
        raise InvalidParameterError(f"arm.segments must be a count or a list, got {spec!r}")

    # ---------------------------------------------------------------------------------------
    def _split(self, psi: Any) -> np.ndarray:
        try:
            arr = np.asarray(psi, dtype=float)
        except (TypeError, ValueError):
            raise InvalidConfigurationError("psi must be numeric with shape (..., N, 2)") from None
        if arr.ndim < 2 or arr.shape[-2:] != (self.n_segments, 2):
            raise InvalidConfigurationError(
                f"psi for a {self.n_segments}-segment stack must have shape (..., "
                f"{self.n_segments}, 2), got {arr.shape}"
            )
        return arr

    def segment_transforms(self, psi: Any) -> list[np.ndarray]:
        """``T_{k-1,k}`` of each segment, each ``(..., 4, 4)``."""
        arr = self._split(psi)
        return [kin.tip_transform(arr[..., k, :], seg) for k, seg in enumerate(self.segments)]

    def frames(self, psi: Any) -> list[np.ndarray]:
        """Base-frame transforms of each segment's end disk, ``T_b_k``, each ``(..., 4, 4)``."""
        out = []
        acc = None
        for t in self.segment_transforms(psi):
            acc = t if acc is None else acc @ t
            out.append(acc)
        return out

    def tip_transform(self, psi: Any) -> np.ndarray:
        return self.frames(psi)[-1]

    def tendon_displacements(self, psi: Any) -> np.ndarray:
        """``q`` (m, > 0 pulled in), shape ``(..., N, n)``: row j = segment j's tendons."""
        return np.einsum("...jik,...k->...ji", self.jacobian_q_blocks_uv(), self._uv(psi))

    def _uv(self, psi: Any) -> np.ndarray:
        arr = self._split(psi)
        kin.split_psi(arr.reshape(-1, 2))  # validates finiteness and theta >= 0
        theta, delta = arr[..., 0], arr[..., 1]
        return np.concatenate([theta * np.cos(delta), theta * np.sin(delta)], axis=-1)[
            ..., self._uv_order()
        ]

    def _uv_order(self) -> np.ndarray:
        n = self.n_segments
        return np.ravel(np.stack([np.arange(n), n + np.arange(n)], axis=-1))

    def jacobian_q_blocks_uv(self) -> np.ndarray:
        """The constant map from ``(u_0, v_0, …, u_{N-1}, v_{N-1})`` to q, shape ``(N, n, 2N)``."""
        n_seg, n_t = self.n_segments, self.n_tendons
        m = np.zeros((n_seg, n_t, 2 * n_seg))
        for j, seg_j in enumerate(self.segments):
            phi = kin.tendon_angles(seg_j)
            for k in range(j + 1):
                r_k = self.segments[k].pitch_radius_m
                m[j, :, 2 * k] = r_k * np.cos(phi)
                m[j, :, 2 * k + 1] = -r_k * np.sin(phi)
        return m

    def configuration_from_tendons(self, q: Any) -> tuple[np.ndarray, np.ndarray]:
        """Least-squares ``psi`` (..., N, 2) from ``q`` (..., N, n), and the RMS residual (m)."""
        arr = np.asarray(q, dtype=float)
        if arr.shape[-2:] != (self.n_segments, self.n_tendons) or not np.all(np.isfinite(arr)):
            raise InvalidConfigurationError(
                f"q must be finite with shape (..., {self.n_segments}, {self.n_tendons}) in m"
            )
        m = self.jacobian_q_blocks_uv().reshape(-1, 2 * self.n_segments)
        flat = arr.reshape((*arr.shape[:-2], -1))
        uv = flat @ np.linalg.pinv(m).T
        residual = np.sqrt(np.mean((flat - uv @ m.T) ** 2, axis=-1))
        u, v = uv[..., 0::2], uv[..., 1::2]
        return np.stack([np.hypot(u, v), np.arctan2(v, u)], axis=-1), residual

    def jacobian_q(self, psi: Any) -> np.ndarray:
        """``∂q/∂ψ``, shape ``(..., N·n, 2N)``, block lower-triangular."""
        arr = self._split(psi)
        n_seg, n_t = self.n_segments, self.n_tendons
        out = np.zeros((*arr.shape[:-2], n_seg * n_t, 2 * n_seg))
        for j, seg_j in enumerate(self.segments):
            phi = kin.tendon_angles(seg_j)
            for k in range(j + 1):
                r_k = self.segments[k].pitch_radius_m
                theta = arr[..., k, 0][..., None]
                ang = arr[..., k, 1][..., None] + phi
                out[..., j * n_t : (j + 1) * n_t, 2 * k] = r_k * np.cos(ang)
                out[..., j * n_t : (j + 1) * n_t, 2 * k + 1] = -r_k * theta * np.sin(ang)
        return out

    def _jacobians(self, psi: Any) -> tuple[np.ndarray, np.ndarray]:
        arr = self._split(psi)
        frames = self.frames(arr)
        p_tip = frames[-1][..., :3, 3]
        jv_cols, jw_cols = [], []
        for k, seg in enumerate(self.segments):
            if k == 0:
                r_prev = np.broadcast_to(np.eye(3), (*arr.shape[:-2], 3, 3))
            else:
                r_prev = frames[k - 1][..., :3, :3]
            jw = r_prev @ kin.jacobian_omega(arr[..., k, :], seg)
            jv_local = r_prev @ kin.jacobian_v(arr[..., k, :], seg)
            lever = (p_tip - frames[k][..., :3, 3])[..., None, :]
            jv = jv_local + np.cross(np.swapaxes(jw, -1, -2), lever).swapaxes(-1, -2)
            jv_cols.append(jv)
            jw_cols.append(jw)
        return np.concatenate(jv_cols, axis=-1), np.concatenate(jw_cols, axis=-1)

    def jacobian_v(self, psi: Any) -> np.ndarray:
        """Tip linear-velocity Jacobian in the base frame, ``(..., 3, 2N)`` (m/rad)."""
        return self._jacobians(psi)[0]

    def jacobian_omega(self, psi: Any) -> np.ndarray:
        """Tip angular-velocity Jacobian in the base frame, ``(..., 3, 2N)``."""
        return self._jacobians(psi)[1]

    def tendon_stiffnesses(self) -> np.ndarray:
        """Axial stiffness of each tendon (N/m), shape ``(N, n)``: longer tendons are softer."""
        out = np.zeros((self.n_segments, self.n_tendons))
        run = 0.0
        for j, seg in enumerate(self.segments):
            run += seg.length_m if seg.tendon_length_m is None else seg.tendon_length_m
            out[j] = seg.tendon_modulus_pa * seg.tendon_area_m2 / run
        return out

    def configuration_stiffness(
        self, psi: Any, tensions: Any | None = None, taut: Any | None = None
    ) -> np.ndarray:
        """``K_ψ`` of the stack (N·m/rad), ``(..., 2N, 2N)``: block-diagonal H and active term,
        full tendon term ``J_qᵀ K_q J_q`` (tendons couple segments)."""
        arr = self._split(psi)
        n_seg, n_t = self.n_segments, self.n_tendons
        lead = arr.shape[:-2]
        mask = np.ones((n_seg, n_t), bool) if taut is None else np.asarray(taut, bool)
        tau = None
        if tensions is not None:
            tau = np.asarray(tensions, dtype=float)
            if tau.shape[-2:] != (n_seg, n_t) or not np.all(np.isfinite(tau)) or np.any(tau < 0):
                raise InvalidConfigurationError(
                    f"tensions must be finite, >= 0 N, shape (..., {n_seg}, {n_t})"
                )
            if taut is None:
                mask = tau > 0.0
        jq = self.jacobian_q(arr)
        kq = (self.tendon_stiffnesses() * mask).reshape((*np.shape(mask)[:-2], n_seg * n_t))
        k_psi = np.einsum("...ai,...a,...aj->...ij", jq, kq, jq)
        k_psi = np.broadcast_to(k_psi, (*lead, 2 * n_seg, 2 * n_seg)).copy()
        for k, seg in enumerate(self.segments):
            k_psi[..., 2 * k, 2 * k] += seg.bending_stiffness_nm_per_rad
            if tau is None:
                continue
            theta = arr[..., k, 0]
            for j in range(k, n_seg):
                ang = arr[..., k, 1][..., None] + kin.tendon_angles(self.segments[j])
                r_k = self.segments[k].pitch_radius_m
                t_j = tau[..., j, :]
                k_psi[..., 2 * k, 2 * k + 1] += r_k * np.sum(np.sin(ang) * t_j, axis=-1)
                k_psi[..., 2 * k + 1, 2 * k] += r_k * np.sum(np.sin(ang) * t_j, axis=-1)
                k_psi[..., 2 * k + 1, 2 * k + 1] += r_k * theta * np.sum(np.cos(ang) * t_j, -1)
        return k_psi

    def elastic_gradient(self, psi: Any) -> np.ndarray:
        """``∇E`` (N·m/rad), shape ``(..., 2N)``."""
        arr = self._split(psi)
        k_b = np.array([seg.bending_stiffness_nm_per_rad for seg in self.segments])
        out = np.zeros((*arr.shape[:-2], 2 * self.n_segments))
        out[..., 0::2] = k_b * arr[..., 0]
        return out
