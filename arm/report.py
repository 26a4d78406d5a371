"""Model summaries for people and scripts: everything the model says at one configuration, and
the task-space stiffness against θ for inward and outward loading (the paper's experiment)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from arm import kinematics as kin
from arm import statics, stiffness
from arm.params import ArmParams


def model_summary(
    theta_rad: float, delta_rad: float, params: ArmParams, pretension_n: float = 0.0
) -> dict[str, Any]:
    """A JSON-ready dict of the model at one configuration (SI units, base frame).

    K_psi_paper is the paper's K_ψ (τ = 0, every tendon taut, tendon-term sign corrected);
    K_psi_pull_only uses the pull-only tensions that hold the pose with ``pretension_n``.
    """
    psi = np.array([theta_rad, delta_rad])
    kin.check_workspace(psi, params)
    t = kin.tip_transform(psi, params)
    tau = statics.holding_tensions(psi, params, pretension_n=pretension_n)
    k_paper = stiffness.configuration_stiffness(psi, params)
    k_pull = stiffness.configuration_stiffness(psi, params, tensions=tau)
    return {
        "theta_rad": theta_rad,
        "delta_rad": delta_rad,
        "T_base_tip": t.tolist(),
        "p_base_tip_m": t[:3, 3].tolist(),
        "tendon_displacements_m": kin.tendon_displacements(psi, params).tolist(),
        "holding_tensions_n": tau.tolist(),
        "J_q_m_per_rad": kin.jacobian_q(psi, params).tolist(),
        "J_v_m_per_rad": kin.jacobian_v(psi, params).tolist(),
        "J_omega": kin.jacobian_omega(psi, params).tolist(),
        "K_psi_paper_nm_per_rad": k_paper.tolist(),
        "K_psi_pull_only_nm_per_rad": k_pull.tolist(),
        "K_X_paper_n_per_m": stiffness.task_stiffness(psi, params).tolist(),
        "C_X_pull_only_m_per_n": stiffness.task_compliance(psi, params, tensions=tau).tolist(),
        "pretension_n": pretension_n,
    }


def format_summary(summary: dict[str, Any]) -> str:
    """The summary as a readable table (degrees and millimetres at this user-facing edge)."""

    def mat(name: str, value: Any, scale: float = 1.0, unit: str = "") -> list[str]:
        arr = np.atleast_2d(np.asarray(value) * scale)
        lines = [f"{name} [{unit}]" if unit else name]
        lines += ["    " + "  ".join(f"{v + 0.0:>11.5g}" for v in row) for row in arr]
        return lines

    p_mm = np.asarray(summary["p_base_tip_m"]) * 1e3
    out = [
        f"configuration: theta = {math.degrees(summary['theta_rad']):.3f} deg, "
        f"delta = {math.degrees(summary['delta_rad']):.3f} deg",
        f"tip position (base frame): x = {p_mm[0]:.3f} mm, y = {p_mm[1]:.3f} mm, "
        f"z = {p_mm[2]:.3f} mm",
    ]
    out += mat("tip transform T_base_tip (rotation | position m)", summary["T_base_tip"])
    out += mat("tendon displacements q (> 0 pulled in)", summary["tendon_displacements_m"], 1e3,
               "mm")  # fmt: skip
    out += mat(f"holding tensions (pull-only, pretension {summary['pretension_n']} N)",
               summary["holding_tensions_n"], 1.0, "N")  # fmt: skip
    out += mat("J_q = dq/dpsi", summary["J_q_m_per_rad"], 1e3, "mm/rad")
    out += mat("J_v = dp/dpsi", summary["J_v_m_per_rad"], 1e3, "mm/rad")
    out += mat("J_omega", summary["J_omega"], 1.0, "rad/rad")
    out += mat("K_psi (paper: tau = 0, all tendons taut, sign corrected)",
               summary["K_psi_paper_nm_per_rad"], 1e3, "N*mm/rad")  # fmt: skip
    out += mat("K_psi (pull-only tensions, active term)", summary["K_psi_pull_only_nm_per_rad"],
               1e3, "N*mm/rad")  # fmt: skip
    out += mat("K_X (paper, rank 2)", summary["K_X_paper_n_per_m"], 1.0, "N/m")
    out += mat("C_X tip compliance (pull-only)", summary["C_X_pull_only_m_per_n"], 1e3, "mm/N")
    return "\n".join(out)


@dataclass(frozen=True)
class StiffnessCurve:
    theta_deg: np.ndarray
    inward_n_per_m: np.ndarray
    outward_n_per_m: np.ndarray
    load_n: float
    pretension_n: float


def loading_stiffness_curve(
    params: ArmParams,
    load_n: float = 0.5,
    pretension_n: float = 0.0,
    n_points: int = 31,
) -> StiffnessCurve:
    """Secant task-space stiffness (N/m) against θ for a load ``load_n`` applied in the bending
    plane perpendicular to the tip, inward (with the bend) and outward (against it), as in the
    paper's stiffness experiment. The servos hold the tendon lengths of the unloaded pose plus
    ``pretension_n`` of stretch; tendons only pull (a slack tendon stiffens nothing)."""
    thetas = np.linspace(0.0, params.theta_max_rad, n_points)
    k = params.tendon_stiffness_n_per_m
    inward, outward = [], []
    for theta in thetas:
        q_act = kin.tendon_displacements([theta, 0.0], params) + pretension_n / k
        rest = statics.equilibrium_configuration(q_act, params)
        normal = np.array([math.cos(rest[0]), 0.0, -math.sin(rest[0])])
        p_rest = kin.tip_position(rest, params)
        for sign, store in ((1.0, inward), (-1.0, outward)):
            loaded = statics.equilibrium_configuration(
                q_act, params, tip_force_base=sign * load_n * normal, psi0=rest
            )
            moved = float(sign * normal @ (kin.tip_position(loaded, params) - p_rest))
            store.append(load_n / moved)
    return StiffnessCurve(
        np.degrees(thetas), np.array(inward), np.array(outward), load_n, pretension_n
    )


def curve_shape(theta_deg: np.ndarray, k_n_per_m: np.ndarray) -> str:
    """How a stiffness curve goes with θ, in words: "rises with θ" only if it never falls
    (by more than 0.5 %); else where it peaks and where it is lowest after the peak. With
    pretension the antagonist tendon goes slack as the arm bends, which makes such a peak."""
    k = np.asarray(k_n_per_m, dtype=float)
    if np.all(np.diff(k) >= -0.005 * np.abs(k[:-1])):
        return "rises with θ"
    i = int(np.argmax(k))
    if i == len(k) - 1:  # falls first, then rises to its highest at θ_max
        j = int(np.argmin(k))
        text = f"dips to {k[j]:.1f} N/m at θ ≈ {theta_deg[j]:.0f}°, then rises"
    else:
        j = i + int(np.argmin(k[i:]))
        text = f"peaks at θ ≈ {theta_deg[i]:.0f}° ({k[i]:.1f} N/m)"
        if j > i:
            text += f", lowest at θ ≈ {theta_deg[j]:.0f}° ({k[j]:.1f} N/m)"
            if j < len(k) - 1:
                text += ", then rises"
    return "not monotonic: " + text


def plot_stiffness(curves: list[StiffnessCurve], path: str) -> None:
    """Draw the curves to a PNG (needs matplotlib: ``pip install 'continuum-payload[plot]'``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for curve in curves:
        label = f"pretension {curve.pretension_n:g} N"
        for k, style, side in ((curve.inward_n_per_m, "-", "inward"),
                               (curve.outward_n_per_m, "--", "outward")):
            ax.plot(curve.theta_deg, k, style,
                    label=f"{side}, {label}: {curve_shape(curve.theta_deg, k)}")
    ax.set_xlabel("bending angle θ (deg)")
    ax.set_ylabel(f"secant tip stiffness at {curves[0].load_n:g} N (N/m)")
    ax.set_title("Task-space stiffness in the bending plane (constant-curvature model)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
