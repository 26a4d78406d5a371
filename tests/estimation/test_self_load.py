"""The arm's own mass in a moving base (issue 12, part 2): the self-load model, its removal by
every estimator, a tare that holds under tilt, and an honest covariance without acceleration."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from arm import ArmParams
from estimation.estimators import ForceEstimator, ForceSample
from estimation.force import (
    jacobian_v_uv,
    tendon_tensions_uv,
    tip_position_uv,
    tip_rotation_uv,
)
from estimation.selfload import (
    GRAVITY_M_S2,
    loaded_configuration_uv,
    self_load_generalized_uv,
    specific_load_base,
)
from estimation.twin import RodTwin, rot_y

P0 = ArmParams()
P_TIP = dataclasses.replace(P0, tip_mass_kg=0.040)
P_BOTH = dataclasses.replace(P0, tip_mass_kg=0.040, backbone_mass_kg=0.020)
PRETENSION_N = 0.5


def _backbone_q_reference(w: np.ndarray, f: np.ndarray, params: ArmParams,
                          n: int = 24) -> np.ndarray:
    x, wt = np.polynomial.legendre.leggauss(n)
    s = 0.5 * (x + 1.0)
    J = jacobian_v_uv(s[:, None] * w[None, :], params)  # (n, 3, 2)
    return params.backbone_mass_kg * np.einsum("k,kij,i->j", 0.5 * wt * s * s, J, f)


@pytest.mark.parametrize("theta_deg", [0.0, 1e-7, 20.0, 45.0, 90.0])
@pytest.mark.parametrize("delta_deg", [0.0, 130.0])
def test_the_backbone_quadrature_matches_a_fine_rule(theta_deg: float, delta_deg: float) -> None:
    p = dataclasses.replace(P0, backbone_mass_kg=0.02)
    th, de = math.radians(theta_deg), math.radians(delta_deg)
    w = np.array([th * math.cos(de), th * math.sin(de)])
    f = np.array([2.0, -1.0, 9.0])
    got = np.array(self_load_generalized_uv(float(w[0]), float(w[1]), tuple(f), p))
    want = _backbone_q_reference(w, f, p)
    assert np.all(np.isfinite(got))
    assert np.abs(got - want).max() <= 2e-4 * np.abs(want).max() + 1e-15


@pytest.mark.parametrize("w", [[0.0, 0.0], [0.3, -0.2], [1.0, 0.9]])
def test_the_self_load_is_the_gradient_of_its_potential(w: list[float]) -> None:
    """Q = ∂/∂w of m·f·p summed over the masses (finite differences of the CC positions)."""
    f = np.array([1.5, 0.7, 9.2])

    def work(wv: np.ndarray) -> float:
        x, wt = np.polynomial.legendre.leggauss(40)
        s = 0.5 * (x + 1.0)
        pts = s[:, None] * tip_position_uv(s[:, None] * wv[None, :], P_BOTH)
        return float(P_BOTH.tip_mass_kg * f @ tip_position_uv(wv, P_BOTH)
                     + P_BOTH.backbone_mass_kg * np.sum(0.5 * wt * (pts @ f)))

    wv = np.array(w, dtype=float)
    h = 1e-6
    fd = [(work(wv + h * e) - work(wv - h * e)) / (2 * h) for e in np.eye(2)]
    got = self_load_generalized_uv(float(wv[0]), float(wv[1]), tuple(f), P_BOTH)
    np.testing.assert_allclose(got, fd, rtol=2e-5, atol=1e-9)  # 3-point rule at 77°: 7e-6


def test_specific_load_is_gravity_minus_acceleration_in_the_base_frame() -> None:
    R = rot_y(math.radians(20.0))
    f = np.array(specific_load_base(R, [1.0, 2.0, -3.0]))
    np.testing.assert_allclose(f, R.T @ np.array([-1.0, -2.0, GRAVITY_M_S2 + 3.0]), atol=1e-12)
    np.testing.assert_allclose(specific_load_base(np.eye(3)), [0.0, 0.0, GRAVITY_M_S2])


def _twin_samples(params_true: ArmParams, psi: np.ndarray, R_world_base: np.ndarray,
                  accel: np.ndarray | None, n: int, t0: float = 0.0,
                  give_accel: bool = True,
                  pretension_n: float = PRETENSION_N) -> list[ForceSample]:
    """Samples of the elastica twin with the tip mass's m·(g − a) as its tip force."""
    twin = RodTwin(params_true, pretension_n=pretension_n)
    q = twin.actuator_commands(psi)
    F = params_true.tip_mass_kg * np.array(specific_load_base(R_world_base, accel))
    sol = twin.solve(psi, F)
    R_world_tip = R_world_base @ sol.R_base_tip
    return [ForceSample.make(t0 + 0.01 * i, R_world_tip, psi, R_world_base=R_world_base,
                             q_actuator_m=q, tensions_n=sol.tensions_n,
                             accel_world_mps2=accel if give_accel else None,
                             direction_base=[1.0, 0.0, 0.0])
            for i in range(n)]


def _phantom(kind: str, model: ArmParams, psi: np.ndarray, R_tilt: np.ndarray,
             accel: np.ndarray | None = None, pretension_n: float = PRETENSION_N) -> float:
    est = ForceEstimator.create(kind, model, pretension_n=pretension_n)
    est.tare(_twin_samples(P_TIP, psi, np.eye(3), None, 5, pretension_n=pretension_n))
    out = est.run(_twin_samples(P_TIP, psi, R_tilt, accel, 40, t0=1.0,
                                pretension_n=pretension_n))[-1]
    assert out.valid
    return float(np.linalg.norm(out.force_base_n))


CASES = [(th, de, pitch) for th in (20.0, 30.0) for de in (0.0, 180.0) for pitch in (-20.0, 20.0)]


@pytest.mark.parametrize("kind", ["observer", "directional", "paper"])
@pytest.mark.parametrize(("theta_deg", "delta_deg", "pitch_deg"), CASES)
def test_a_level_tare_holds_when_the_base_pitches_20_deg_with_a_40_g_tip_mass(
        kind: str, theta_deg: float, delta_deg: float, pitch_deg: float) -> None:
    """Tare level, pitch by ±20°, no contact: the elastica twin carries a 40 g tip mass. A
    massless model reads the change of the tip weight as a force (0.11–0.20 N here); the
    model with the tip mass reads ≤ 0.016 N. The paper's method assumes every tendon taut, so
    it is tested where they are (5 N pretension, as in the validation); at 0.5 N the weight
    slackens a tendon and its stiffness is up to 1.8× too high (0.09 N left)."""
    psi = np.radians([theta_deg, delta_deg])
    R_tilt = rot_y(math.radians(pitch_deg))
    pt = 5.0 if kind == "paper" else PRETENSION_N
    before = _phantom(kind, P0, psi, R_tilt, pretension_n=pt)
    after = _phantom(kind, P_TIP, psi, R_tilt, pretension_n=pt)
    assert before > 0.05
    assert after <= 0.02, f"{kind}: phantom {after:.4f} N (massless model {before:.4f} N)"


@pytest.mark.parametrize("kind", ["observer", "directional"])
@pytest.mark.parametrize("accel", [[3.0, 0.0, 0.0], [-3.0, 0.0, 3.0], [0.0, 0.0, -3.0]])
def test_a_known_base_acceleration_is_removed(kind: str, accel: list[float]) -> None:
    psi = np.radians([30.0, 0.0])
    a = np.array(accel)
    assert _phantom(kind, P_TIP, psi, rot_y(math.radians(10.0)), a) <= 0.02


@pytest.mark.parametrize("kind", ["observer", "directional", "paper"])
def test_a_missing_acceleration_widens_the_covariance_and_a_known_one_does_not(
        kind: str) -> None:
    psi = np.radians([30.0, 0.0])
    est = ForceEstimator.create(kind, P_TIP, pretension_n=PRETENSION_N)
    with_a = est.run(_twin_samples(P_TIP, psi, np.eye(3), np.zeros(3), 20))[-1]
    est = ForceEstimator.create(kind, P_TIP, pretension_n=PRETENSION_N)
    without = est.run(_twin_samples(P_TIP, psi, np.eye(3), None, 20, give_accel=False))[-1]
    grow = 0.040 * 3.0  # (m_t + m_b/3)·missing_accel_sigma_mps2
    d = np.array([1.0, 0.0, 0.0])
    var_with = float(d @ with_a.covariance_n2 @ d)
    var_without = float(d @ without.covariance_n2 @ d)
    assert var_without == pytest.approx(var_with + grow**2, rel=1e-6)


@pytest.mark.parametrize("kind", ["observer", "directional", "paper"])
@pytest.mark.parametrize("pitch_deg", [-20.0, 20.0])
def test_the_backbone_weight_is_removed_too(kind: str, pitch_deg: float) -> None:
    """Truth from the CC statics with both masses (the rod twin has no distributed load)."""
    from estimation.force import tip_rotation_uv
    from estimation.twin import RodTwin as _T

    psi = np.radians([30.0, 0.0])
    pt = 5.0 if kind == "paper" else PRETENSION_N  # the paper's model: every tendon taut
    q = _T(P0, pretension_n=pt).actuator_commands(psi)

    def samples(R_wb: np.ndarray, n: int, t0: float) -> list[ForceSample]:
        w = loaded_configuration_uv(q, P_BOTH, specific_load_base(R_wb))
        R_world_tip = R_wb @ tip_rotation_uv(np.array(w))
        return [ForceSample.make(t0 + 0.01 * i, R_world_tip, psi, R_world_base=R_wb,
                                 q_actuator_m=q, accel_world_mps2=np.zeros(3),
                                 direction_base=[1.0, 0.0, 0.0]) for i in range(n)]

    est = ForceEstimator.create(kind, P_BOTH, pretension_n=pt)
    est.tare(samples(np.eye(3), 5, 0.0))
    out = est.run(samples(rot_y(math.radians(pitch_deg)), 40, 1.0))[-1]
    limit = 0.01 if kind == "paper" else 1e-3  # the paper linearises at ψ_ref
    assert float(np.linalg.norm(out.force_base_n)) <= limit


def test_a_massless_arm_is_estimated_as_before() -> None:
    psi = np.radians([30.0, 0.0])
    s = _twin_samples(P_TIP, psi, rot_y(0.3), np.zeros(3), 10)
    for kind in ("observer", "paper", "directional"):
        a = ForceEstimator.create(kind, P0).run(s)[-1]
        b = ForceEstimator.create(kind, P0).run(
            [dataclasses.replace(x, accel_world_mps2=None) for x in s])[-1]
        np.testing.assert_array_equal(a.force_base_n, b.force_base_n)
        np.testing.assert_array_equal(a.covariance_n2, b.covariance_n2)



def _moving_tip_samples(psi: np.ndarray, a_rel_base: np.ndarray, n: int, t0: float,
                        with_accelerometer: bool, truth: str = "twin",
                        pretension_n: float = PRETENSION_N) -> list[ForceSample]:
    """A level arm whose 40 g tip accelerates at ``a_rel_base`` relative to the base (an arm's
    own move, frozen at one instant): the tip force is m·(g − a_tip), and the tip
    accelerometer reads a_tip − g in the tip frame. ``truth``: the elastica twin, or the
    constant-curvature statics the simulated plant solves (``"cc"``)."""
    twin = RodTwin(P_TIP, pretension_n=pretension_n)
    q = twin.actuator_commands(psi)
    f_base = specific_load_base(np.eye(3))
    f_tip = np.array(f_base) - a_rel_base
    if truth == "twin":
        sol = twin.solve(psi, P_TIP.tip_mass_kg * f_tip)
        R_base_tip, tensions = sol.R_base_tip, sol.tensions_n
    else:
        w = np.array(loaded_configuration_uv(q, P_TIP, f_base, f_tip=tuple(f_tip)))
        R_base_tip, tensions = tip_rotation_uv(w), tendon_tensions_uv(w, q, P_TIP)
    s_tip = -R_base_tip.T @ f_tip
    d = [0.0, 1.0, 0.0] if a_rel_base[1] else [1.0, 0.0, 0.0]  # the direction prior
    return [ForceSample.make(t0 + 0.01 * i, R_base_tip, psi, q_actuator_m=q,
                             tensions_n=tensions, accel_world_mps2=np.zeros(3),
                             direction_base=d,
                             specific_force_tip_mps2=s_tip if with_accelerometer else None)
            for i in range(n)]


def _with_and_without_accelerometer(kind: str, psi: np.ndarray, a: np.ndarray, truth: str
                                    ) -> tuple[float, float]:
    pt = 5.0 if kind == "paper" else PRETENSION_N
    est = ForceEstimator.create(kind, P_TIP, pretension_n=pt)
    out = []
    for k, acc in enumerate((True, False)):
        est.tare(_moving_tip_samples(psi, np.zeros(3), 5, 3.0 * k, True, truth, pt))
        e = est.run(_moving_tip_samples(psi, a, 30, 3.0 * k + 1.0, acc, truth, pt))[-1]
        assert e.valid
        out.append(float(np.linalg.norm(e.force_base_n)))
    return out[0], out[1]


@pytest.mark.parametrize("kind", ["observer", "directional", "paper"])
@pytest.mark.parametrize("a_rel", [(25.0, 0.0, -8.0), (-20.0, 0.0, 10.0), (0.0, 15.0, 0.0)])
def test_the_tip_accelerometer_removes_the_tip_masss_inertia_in_a_top_speed_move(
        kind: str, a_rel: tuple[float, float, float]) -> None:
    """A top-speed move accelerates the tip at up to 30 m/s² relative to the base: the 40 g
    tip's inertia is 0.6–1.1 N, which the base's acceleration cannot tell. With the tip IMU's
    accelerometer in the sample the estimators remove it: exactly on the constant-curvature
    statics the simulated plant solves (`paper`, linear in Δψ and without the rod's twist the
    plant models, leaves 0.11 N of a lateral one), on the elastica twin to the model's error
    under that load (7–12 %)."""
    psi = np.radians([30.0, 0.0])
    a = np.array(a_rel)
    with_acc, without = _with_and_without_accelerometer(kind, psi, a, "cc")
    assert without > 0.5
    assert with_acc <= (0.12 if kind == "paper" and a_rel[1] else 1e-3)
    if a_rel[1] == 0.0:  # the planar twin takes loads in the bending plane only
        with_acc, without = _with_and_without_accelerometer(kind, psi, a, "twin")
        assert without > 0.8
        assert with_acc <= 0.15 * without


@pytest.mark.parametrize("kind", ["observer", "directional", "paper"])
def test_without_the_tip_accelerometer_a_moving_arm_widens_the_covariance(kind: str) -> None:
    """No accelerometer reading while the held configuration moves: the tip's own
    acceleration is unknown, and the covariance says so (m_t·30 m/s² = 1.2 N, 1σ, per axis;
    `directional` along its direction); at rest, or with the reading, it does not grow."""
    psi = np.radians([30.0, 0.0])
    a0 = np.array([1.0, 0.0, 0.0])  # (only the direction prior: nothing accelerates)
    est = ForceEstimator.create(kind, P_TIP, pretension_n=PRETENSION_N)

    def run(acc: bool, t0: float, step_deg: float) -> float:
        ss = _moving_tip_samples(psi, 0.0 * a0, 3, t0, acc)
        ss = [dataclasses.replace(s, psi_ref=s.psi_ref + np.radians([step_deg * (i + 1), 0.0]),
                                  direction_base=a0) for i, s in enumerate(ss)]
        return float(np.trace(est.run(ss)[-1].covariance_n2))

    est.tare(_moving_tip_samples(psi, 0.0 * a0, 3, 0.0, True))
    still = run(False, 1.0, 0.0)
    moving = run(False, 2.0, 0.5)
    measured = run(True, 3.0, 0.5)
    grow2 = (P_TIP.tip_mass_kg * 30.0) ** 2 * (1 if kind == "directional" else 3)
    assert moving - still >= 0.99 * grow2
    assert abs(measured - still) <= 0.01 * grow2
