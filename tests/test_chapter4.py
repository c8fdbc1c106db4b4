"""Chapter 4: saturation geometry, the TSH Lyapunov identity, the section 4.4 claims, and the
boundedness regions of Theorems 4.1 and 4.2 (values derived by hand here)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from vadapt.analysis.bounds import UNITS, empirical_region, theorem_4_1, theorem_4_2
from vadapt.analysis.lyapunov import lyapunov
from vadapt.control.commands import Constant
from vadapt.control.law import adaptive_law
from vadapt.control.saturation import saturation
from vadapt.control.saturation_geometry import box_scale, rectangular_decomposition
from vadapt.errors import ModelError
from vadapt.experiments import chapter4
from vadapt.models.gains import adaptive_gains, modification
from vadapt.models.plant import ReferenceModel, linear_plant
from vadapt.sim.case import FailureCase
from vadapt.sim.closed_loop import closed_loop
from vadapt.sim.simulate import simulate

RNG_SEED = 43


def _random_inputs(m: int, size: int = 500) -> np.ndarray:
    rng = np.random.default_rng(RNG_SEED)
    return rng.standard_normal((size, m)) * rng.uniform(0.0, 8.0, (size, 1))


# --- saturation functions --------------------------------------------------------------------


def test_elliptical_output_on_or_inside_ellipsoid_and_direction_preserving() -> None:
    u_max = np.array([1.0, 2.0, 3.0])
    u = _random_inputs(3)
    out = saturation("elliptical", 3, u_max=u_max).apply(u)
    level_in = ((u / u_max) ** 2).sum(axis=1)
    level_out = ((out / u_max) ** 2).sum(axis=1)
    outside = level_in > 1
    assert outside.sum() > 100 and (~outside).sum() > 20
    assert np.all(level_out <= 1 + 1e-12)
    np.testing.assert_allclose(level_out[outside], 1.0, rtol=1e-12)
    np.testing.assert_array_equal(out[~outside], u[~outside])
    # direction preserved: out = c u with 0 < c <= 1
    c = (out * u).sum(axis=1) / (u * u).sum(axis=1)
    assert np.all((c > 0) & (c <= 1 + 1e-12))
    np.testing.assert_allclose(out, c[:, None] * u, atol=1e-12)
    # (4.13) by hand: u_bar = e_hat g(u), g(u) = (sum (e_i / u_max_i)^2)^(-1/2)
    e_hat = u[outside] / np.linalg.norm(u[outside], axis=1, keepdims=True)
    g = ((e_hat / u_max) ** 2).sum(axis=1) ** -0.5
    np.testing.assert_allclose(out[outside], e_hat * g[:, None], rtol=1e-12)


def test_rectangular_saturation_matches_numpy_clip() -> None:
    lo, hi = np.array([-1.0, -3.0, 0.5]), np.array([2.0, 4.0, 1.5])
    sat = saturation("rectangular", 3, u_min=lo, u_max=hi)
    u = _random_inputs(3)
    np.testing.assert_array_equal(sat.apply(u), np.clip(u, lo, hi))


def test_remark_4_3_decomposition_sums_to_the_clip() -> None:
    lo, hi = np.array([-1.0, -3.0, -0.5]), np.array([2.0, 4.0, 1.5])
    u = _random_inputs(3)
    dec = rectangular_decomposition(u, lo, hi)
    np.testing.assert_allclose(dec.u_d + dec.u_tilde, np.clip(u, lo, hi), atol=1e-12)
    np.testing.assert_allclose(dec.saturated, np.clip(u, lo, hi), atol=1e-12)
    # u_d = c u with 0 <= c <= 1, inside the box, of length min(||u||, h(u))
    c = (dec.u_d * u).sum(axis=1) / (u * u).sum(axis=1)
    np.testing.assert_allclose(dec.u_d, c[:, None] * u, atol=1e-12)
    assert np.all((c >= 0) & (c <= 1))
    assert np.all((dec.u_d >= lo - 1e-12) & (dec.u_d <= hi + 1e-12))
    norm = np.linalg.norm(u, axis=1)
    np.testing.assert_allclose(np.linalg.norm(dec.u_d, axis=1), np.minimum(norm, dec.h))
    inside = np.all((u >= lo) & (u <= hi), axis=1)
    assert inside.sum() > 10 and (~inside).sum() > 100
    np.testing.assert_array_equal(dec.u_tilde[inside], 0.0)
    np.testing.assert_allclose(box_scale(dec.u_d[~inside], lo, hi), 1.0)  # on the boundary
    # by hand: u = [-4, 2] in [-1, 2] x [-3, 4] leaves through u_1 = -1 at a quarter of its length
    hand = rectangular_decomposition([-4.0, 2.0], lo[:2], hi[:2])
    np.testing.assert_allclose(hand.u_d, [-1.0, 0.5])
    np.testing.assert_allclose(hand.u_tilde, [0.0, 1.5])
    assert hand.h == pytest.approx(np.sqrt(1.0 + 0.25))


def test_bad_limits_raise_model_error() -> None:
    with pytest.raises(ModelError, match="not below"):
        saturation("rectangular", 2, u_min=[-1.0, 2.0], u_max=[1.0, 2.0])
    with pytest.raises(ModelError, match="u_max > 0"):
        saturation("elliptical", 2, u_max=[2.5, -1.0])
    with pytest.raises(ModelError, match="not below"):
        rectangular_decomposition([1.0, 1.0], [1.0, -1.0], [0.0, 1.0])
    with pytest.raises(ModelError, match="exclude 0"):
        rectangular_decomposition([1.0, 1.0], [0.5, -1.0], [2.0, 1.0])
    with pytest.raises(ModelError, match="elliptical"):
        theorem_4_2(chapter4.example_loop(kind="rectangular"), r_max=1.0, K_max=1.0)
    with pytest.raises(ModelError, match="scalar"):
        theorem_4_1(chapter4.example_loop(kind="elliptical"), r_max=1.0, k_max=1.0)
    with pytest.raises(ModelError, match="TSH"):
        theorem_4_2(chapter4.example_loop(tsh=False, kind="elliptical"), r_max=1.0, K_max=1.0)


# --- TSH Lyapunov identity and the section 4.4 claims ----------------------------------------


@pytest.fixture(scope="module")
def cases():
    return chapter4.simulate_cases()


def _lyapunov(ds, k: int):
    tsh, kind = list(chapter4.CASES.values())[k]
    loop = chapter4.example_loop(tsh=tsh, kind=kind)
    return loop, lyapunov(FailureCase(loop), ds, scenario=k).values


def test_tsh_lyapunov_non_increasing_under_saturation(cases) -> None:
    for k in (0, 2):  # TSH with R_s; TSH with E_s until ||x|| = 100 on its way to divergence
        _, V = _lyapunov(cases, k)
        # V stays bounded while x diverges (e_Delta absorbs it); past ||x|| ~ 100 the
        # adaptation (rate ~ Gamma ||omega||^2) outruns RK4 at dt = 0.01 s
        moderate = np.linalg.norm(cases.x.values[k], axis=-1) < 100.0
        V = V[: np.argmin(moderate) if not moderate.all() else None]
        assert V[0] == pytest.approx(30.0)  # x0 = 0, Theta(0) = 0: 2 ||Theta*||_F^2 = 2 (4 + 9 + 1 + 1)
        assert V.size > 700 and np.diff(V).max() <= 1e-9 * V[0]
    assert cases.saturated_fraction.values[[0, 2]].min() > 0.02  # the inputs did saturate


def test_tsh_lyapunov_derivative_is_minus_eu_q_eu(cases) -> None:
    loop, V = _lyapunov(cases, 0)
    sel = cases.isel(scenario=0)
    e_u = (sel.x - sel.x_m - sel.e_delta).values
    rate = -np.einsum("ti,ij,tj->t", e_u, loop.law.gains.Q, e_u)
    t = cases.time.values
    dV = np.gradient(V, t)
    assert np.abs(dV - rate)[1:-1].max() < 1e-3 * np.abs(rate).max()
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))])
    np.testing.assert_allclose(V - V[0], integral, atol=1e-4 * V[0])


def test_without_tsh_the_identity_fails(cases) -> None:
    _, V = _lyapunov(cases, 1)
    assert np.nanmax(np.diff(V)) > 1e-2 * V[0]


def test_chapter4_claims(cases) -> None:
    with_tsh, without_tsh, elliptical = (chapter4.outcome(cases, k) for k in range(3))
    assert with_tsh.converged and with_tsh.error_final < 1e-2
    assert with_tsh.last_saturated < 10.0  # fig 4-4: within the limits after t = 10 s
    assert without_tsh.diverged and without_tsh.t_diverged < chapter4.T_FINAL
    assert elliptical.diverged and elliptical.t_diverged < chapter4.T_FINAL


def test_reproduce_writes_figures_and_rows(tmp_path) -> None:
    rows, figures = chapter4.reproduce(tmp_path)
    assert [f.name for f in figures] == [f"fig4-{k}.png" for k in range(3, 9)]
    assert all(f.stat().st_size > 10_000 for f in figures)
    computed = [r.computed for r in rows]
    assert computed[0].startswith("converges")
    assert computed[1].startswith("diverges") and computed[2].startswith("diverges")
    quantities = {r.quantity for r in rows}
    assert {"rho", "P_B", "a_0", "beta", "x_min", "x_max", "K_max_bar"} <= quantities


# --- Theorem 4.1 (scalar) by hand --------------------------------------------------------------


def _scalar_loop(*, B=4.0, Lam=0.5, a_p=1.0, a_m=3.0, b_m=3.0, u_min=-3.0, u_max=2.0):
    plant = linear_plant([[a_p]], [[B]], Lambda=Lam)
    gains = adaptive_gains(
        B_s=[[B]], n_commands=1, Q=1.0, Gamma_u=2.0, Gamma=[1.0, 1.0, 0.5], Gamma_lambda=4.0,
        lambda_hat0=1.0, tsh=True,
    )  # fmt: skip
    sat = saturation("rectangular", 1, u_min=u_min, u_max=u_max)
    return closed_loop(plant, adaptive_law(ReferenceModel([[-a_m]], [[b_m]]), gains, sat=sat))


def test_theorem_4_1_against_hand_values() -> None:
    loop = _scalar_loop()
    region = theorem_4_1(loop, r_max=0.2, k_max=0.5)
    # b_p = B Lambda = 2, a_p = 1, a_m = 3, k_r* = b_m / b_p = 1.5, u_bar = min(3, 2) = 2
    assert region.b_p == pytest.approx(2.0)
    assert region.k_r_star == pytest.approx(1.5)
    assert region.x_max == pytest.approx(2.0 * 2.0 / 1.0)
    assert region.x_min == pytest.approx(2.0 * (1.5 * 0.2 + 0.5 * 1.2) / (3.0 - 2.0 * 0.5))
    assert region.k_max_bar == pytest.approx((3.0 - 0.5 * 1.5 * 0.2) / (2.0 + 0.5 * 1.2))
    assert region.conditions_hold
    d = region.as_dict()
    assert d["theorem"] == "4.1" and d["conditions_hold"] is True
    assert d["x_max"] == pytest.approx(4.0) and "weights" not in d
    assert set(d) - {"theorem", "conditions_hold"} <= set(UNITS)
    # at k_max = k_max_bar the annulus closes: x_min = x_max
    edge = theorem_4_1(loop, r_max=0.2, k_max=region.k_max_bar)
    assert edge.x_min == pytest.approx(edge.x_max) and not edge.conditions_hold
    # V(t0) by hand: P = 1/6; Lambda / Gamma_u = 0.25 over Gamma_omega = diag(1, 1, 0.5);
    # lambda_tilde = 0.5 - 1 over Gamma_lambda = 4
    theta = np.array([[0.1, -0.2, 0.3]])
    V0 = 1.0 / 6.0 + 0.25 * (0.01 + 0.04 + 0.09 / 0.5) + 0.25 / 4.0
    assert region.weights.value([1.0], theta, [-0.5]) == pytest.approx(V0)
    # lambda_min / gamma_max = 0.5 / (2 * 1); condition (ii): V(t0) <= k_max^2 * 0.25
    wide = theorem_4_1(loop, r_max=0.2, k_max=1.0)
    assert wide.holds_for([1.0], np.zeros((1, 3)), [0.0])  # V0 = 1/6 <= 0.25
    assert not wide.holds_for([1.3], np.zeros((1, 3)), [0.0])  # V0 = 1.69/6 > 0.25
    assert not wide.holds_for([1.0], theta, [-0.5])


def test_lyapunov_weights_agree_with_lyapunov_along_a_trajectory() -> None:
    loop = _scalar_loop()
    theta0 = np.array([[-1.0, 1.2, 0.3]])
    loop = closed_loop(
        replace(loop.plant, x0=[0.7]),
        replace(loop.law, gains=replace(loop.law.gains, Theta0=theta0)),
    )
    ds = simulate(loop, Constant(0.2), t_final=0.1, dt=0.01)
    theta_star = np.array([[(-3.0 - 1.0) / 2.0, 3.0 / 2.0, 0.0]])  # (4.5) with b_p = 2
    region = theorem_4_1(loop, r_max=0.2, k_max=1.0)
    V_here = region.weights.value([0.7], theta0 - theta_star, 0.5 - 1.0)
    assert V_here == pytest.approx(float(lyapunov(FailureCase(loop), ds)[0]))


# --- Theorem 4.2 by hand -----------------------------------------------------------------------


def _diagonal_loop(a_m, a_p, Lam, u_max, *, f=0.0, Gamma_u=1.0, Gamma=1.0):
    plant = linear_plant(np.diag(a_p), np.eye(2), Lambda=Lam, f=f, n_commands=2)
    gains = adaptive_gains(
        B_s=np.eye(2), n_commands=2, Q=1.0, Gamma_u=Gamma_u, Gamma=Gamma, Gamma_lambda=1.0,
        lambda_hat0=Lam, tsh=True,
    )  # fmt: skip
    reference = ReferenceModel(np.diag(a_m), np.eye(2))
    law = adaptive_law(reference, gains, sat=saturation("elliptical", 2, u_max=u_max))
    return closed_loop(plant, law)


def test_theorem_4_2_against_hand_values() -> None:
    loop = _diagonal_loop(
        [-1.0, -4.0], [0.5, 0.5], [0.5, 1.0], [3.0, 5.0], f=[0.1, 0.0], Gamma_u=[1.0, 2.0],
        Gamma=0.5,
    )  # fmt: skip
    region = theorem_4_2(loop, r_max=0.5, K_max=1.0)
    # P = diag(1/2, 1/8) (Q = I), P B Lambda = diag(1/4, 1/8)
    assert region.p_min == pytest.approx(1 / 8) and region.p_max == pytest.approx(1 / 2)
    assert region.rho == pytest.approx(2.0)
    assert region.P_B == pytest.approx(0.25)
    # K_x* = Lambda^-1 (A_m - A_p) = diag(-3, -4.5); K_r* = diag(2, 1); f_thesis = [0.2, 0]
    assert region.K_x_star_norm == pytest.approx(4.5)
    assert region.K_r_star_norm == pytest.approx(2.0)
    assert region.f_norm == pytest.approx(0.2) and region.k_f_star_norm == pytest.approx(0.2)
    assert region.gamma_max == pytest.approx(2.0 * 0.5) and region.lambda_min == 0.5
    assert region.beta == pytest.approx(0.25 * 1.0 / 5.5)
    a_0 = 3.0 * 1.0 / 5.5 - 2 * 0.2
    assert region.a_0 == pytest.approx(a_0)
    assert region.x_min == pytest.approx(
        0.25 * (3 * 1.0 * 1.5 + 3 * 2.0 * 0.5 + 2 * 5.0 + 0.2) / (1.0 - 3 * 0.25 * 1.0)
    )
    D = abs(1.0 - 2 * 0.25 * 4.5)  # factor 2, as sub-case B(i) (4.35) derives
    assert region.x_max == pytest.approx(0.25 * a_0 / D)
    c = 2.0 * D / a_0
    C_0 = 3 * 2.0 * 0.5 + 2 * 5.0 + 0.2
    assert region.K_max_bar == pytest.approx((1.0 - c * C_0) / (3 * 0.25 + 3 * c * 1.5))
    assert not region.conditions_hold
    d = region.as_dict()
    assert d["theorem"] == "4.2" and d["conditions_hold"] is False
    assert set(d) - {"theorem", "conditions_hold"} <= set(UNITS)  # every number has a unit
    assert {"x_min", "x_max", "K_max_bar", "rho", "P_B", "a_0", "beta"} <= set(d)


def test_theorem_4_2_condition_equivalence() -> None:
    """``K_max < K_max_bar`` (4.25) is the same test as ``rho x_min < x_max`` (4.29)-(4.30)."""
    loop = _diagonal_loop([-10.0, -10.0], [0.1, 0.1], 1.0, 10.0)
    flags = []
    for K in np.linspace(0.05, 6.6, 60):
        r = theorem_4_2(loop, r_max=0.1, K_max=float(K))
        assert r.conditions_hold == (r.rho * r.x_min < r.x_max)
        flags.append(r.conditions_hold)
    assert any(flags) and not all(flags)
    # by hand at K_max = 5.5: P = I / 20, P_B = 0.05, ||K_x*|| = 10.1, ||K_r*|| = 1,
    r = theorem_4_2(loop, r_max=0.1, K_max=5.5)
    assert r.x_max == pytest.approx(0.05 * (10 * 5.5 / 15.6) / abs(1 - 2 * 0.05 * 10.1))
    assert r.x_min == pytest.approx(0.05 * (3 * 5.5 * 1.1 + 3 * 1.0 * 0.1 + 20) / (1 - 0.15 * 5.5))


# --- soundness of the certified regions ------------------------------------------------------


def test_theorem_4_1_region_is_sound_and_tight() -> None:
    loop = _scalar_loop(B=1.0, Lam=1.0, u_min=-2.0, u_max=2.0)
    region = theorem_4_1(loop, r_max=0.2, k_max=1.5)
    assert region.conditions_hold and region.x_max == pytest.approx(2.0)
    radii = [0.5, 1.0, 1.5, 1.9, 1.97, 2.03, 2.1, 2.5]
    kw = dict(radii=radii, gain_error=0.4, n_directions=6, t_final=15.0, dt=0.01)
    found = empirical_region(loop, region, Constant(0.2), divergence_bound=50.0, **kw)
    assert found.certified.sum() >= 20 and found.diverged.sum() >= 10
    assert found.violations == 0
    assert found.certified_radius == pytest.approx(2.0)
    assert found.certified_radius <= found.diverged_radius
    assert found.empirical_radius == pytest.approx(1.97)
    # the check can fail: a region 5 % too large certifies starts that diverge
    inflated = replace(region, x_max=2.1)
    found_bad = empirical_region(loop, inflated, Constant(0.2), divergence_bound=50.0, **kw)
    assert found_bad.violations > 0


def test_theorems_refuse_a_law_whose_gain_error_v_does_not_bound() -> None:
    """A fixed k_x 4.5 above k_x* = -4 (a_p + b k_x = +1.5): x(0) = 0.5 diverges, but V (4.20) only
    weighs adapted entries, so the old check certified the start (V(t0) = p x0^2 <= k_max^2 / 2)."""
    B, a_p, a_m = 1.0, 1.0, 3.0
    theta0 = np.array([[-(a_m + a_p) / B + 4.5, a_m / B, 0.0]])
    fixed = adaptive_gains(
        B_s=[[B]], n_commands=1, Q=1.0, Gamma_u=2.0, Gamma=[1.0, 1.0, 0.5], Gamma_lambda=4.0,
        lambda_hat0=1.0, tsh=True, adapted=[False, True, True], Theta0=theta0,
    )  # fmt: skip
    sat = saturation("rectangular", 1, u_min=-2.0, u_max=2.0)
    loop = closed_loop(linear_plant([[a_p]], [[B]], x0=[0.5]), adaptive_law(ReferenceModel([[-a_m]], [[a_m]]), fixed,
                                                                           sat=sat))  # fmt: skip
    ds = simulate(loop, Constant(0.2), [], t_final=15.0, dt=0.01, divergence_bound=50.0)
    assert ds.diverged.values[0]  # the start the theorem must not certify
    with pytest.raises(ModelError, match="adapts every gain"):
        theorem_4_1(loop, r_max=0.2, k_max=1.5)
    sigma = replace(_scalar_loop().law.gains, modification=modification("sigma", sigma=0.1))
    with pytest.raises(ModelError, match="sigma modification"):
        theorem_4_1(closed_loop(_scalar_loop().plant, replace(_scalar_loop().law, gains=sigma)), r_max=0.2, k_max=0.5)


def test_theorem_4_2_region_is_sound() -> None:
    loop = _diagonal_loop([-10.0, -10.0], [0.1, 0.1], 1.0, 10.0)
    region = theorem_4_2(loop, r_max=0.1, K_max=5.5)
    assert region.conditions_hold
    radii = [4.0, 8.0, 12.0, 16.0, 24.0, 48.0, 80.0, 120.0]
    found = empirical_region(
        loop, region, Constant([0.1, 0.0]), radii=radii, gain_error=2.0, n_directions=6,
        t_final=30.0, dt=0.02, divergence_bound=300.0,
    )  # fmt: skip
    assert found.certified.sum() >= 20 and found.diverged.sum() >= 10
    assert found.violations == 0
    assert 0 < found.certified_radius <= found.empirical_radius
    assert 0 < found.conservatism < 1
