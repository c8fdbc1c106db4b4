"""Robustness modifications of the one adaptive law (docs/modifications.md): sigma, e, projection,
dead zone. The law's one-lane evaluation against the formulas written out here, the generated
kernel against RK4 written out on the whole state, closed forms and invariants along simulations,
and bad input."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import control as ct
import numpy as np
import pytest
from typer.testing import CliRunner

from vadapt.analysis.lyapunov import lyapunov, modification_check
from vadapt.analysis.margins import predicted_margins
from vadapt.analysis.rlas import leakage_las
from vadapt.cli import app
from vadapt.control.commands import Constant
from vadapt.control.law import adaptive_law
from vadapt.control.saturation import saturation
from vadapt.errors import ModelError
from vadapt.models.gains import NominalGains, adaptive_gains, modification
from vadapt.models.plant import ReferenceModel, linear_plant
from vadapt.plants.failures import ParameterChange
from vadapt.scenario import example, load_scenario
from vadapt.sim.case import FailureCase
from vadapt.sim.closed_loop import closed_loop
from vadapt.sim.simulate import simulate

A_M = np.array([[-1.0, 0.5], [0.0, -2.0]])
B_S = np.array([[1.0, 0.2], [0.1, 0.8]])
GU, GL = np.array([0.3, 0.7]), np.array([0.4, 0.9])
K_X, K_R = np.array([[0.1, 0.2], [0.3, -0.1]]), 0.5 * np.eye(2)
LIMITS = saturation("rectangular", 2, u_min=[-0.3, -1.0], u_max=[0.4, 1.0])


def _gw() -> np.ndarray:
    G = np.random.default_rng(3).normal(size=(5, 5))
    return G @ G.T + np.eye(5)


def _law(mod, Theta0=None, lambda_hat0=1.0):
    gains = adaptive_gains(B_s=B_S, n_commands=2, Q=[1.0, 3.0], Gamma=_gw(), Gamma_u=GU, Gamma_lambda=GL,
                           tsh=True, Theta0=Theta0, lambda_hat0=lambda_hat0, modification=mod)  # fmt: skip
    return adaptive_law(ReferenceModel(A_M, np.eye(2)), gains, NominalGains(K_X, K_R), LIMITS)


def _projected(theta, rate, Gamma, bound, eps):
    """Lavretsky & Wise's Gamma-projection of ``rate`` (= Gamma y) at ``theta``, written from its
    definition with f(theta) = ((1 + eps)|theta|^2 - bound^2) / (eps bound^2) and its gradient."""
    f = ((1 + eps) * theta @ theta - bound**2) / (eps * bound**2)
    grad = 2 * (1 + eps) * theta / (eps * bound**2)
    if f > 0 and grad @ rate > 0:
        return rate - f * (Gamma @ grad) * (grad @ rate) / (grad @ Gamma @ grad)
    return rate


def _rates(law, x, r, xm, ed, Th, lh):
    """The modified law's derivatives, from the formulas of docs/modifications.md."""
    g, mod = law.gains, law.gains.modification
    omega = np.r_[x, r, 1.0]
    uc = K_X @ x + K_R @ r + Th @ omega
    du = np.clip(uc, [-0.3, -1.0], [0.4, 1.0]) - uc
    e_u = x - xm - ed
    s = B_S.T @ law.P @ e_u
    Gu, Gw, Gl = np.diag(GU), g.Gamma_omega, np.diag(GL)
    dth = -Gu @ np.outer(s, omega) @ Gw
    dlh = Gl @ (du * s)
    if mod.kind in ("sigma", "e"):
        c = mod.sigma if mod.kind == "sigma" else mod.mu * np.linalg.norm(e_u)
        dth = -Gu @ (np.outer(s, omega) + c * (Th - g.Theta0)) @ Gw
        dlh = Gl @ (du * s - c * (lh - g.lambda_hat0))
    elif mod.kind == "dead_zone" and e_u @ law.P @ e_u < mod.e0**2:
        dth, dlh = 0 * dth, 0 * dlh
    elif mod.kind == "projection":
        dth = np.array([_projected(Th[i], dth[i], Gw, mod.theta_max[i], mod.tolerance) for i in range(2)])
        if np.isfinite(mod.lambda_max):
            dlh = _projected(lh, dlh, Gl, mod.lambda_max, mod.tolerance)
    return dth, dlh


STATE = {"x": np.array([0.3, -0.4]), "r": np.array([1.5, -2.5]), "xm": np.array([0.1, 0.2]),
         "ed": np.array([0.02, -0.01]), "lh": np.array([0.9, 1.1]),
         "Th": np.array([[0.5, -0.3, 0.2, 0.1, -0.4], [-0.2, -0.6, 0.5, -0.3, -0.1]])}  # fmt: skip
ROW_NORMS = np.linalg.norm(STATE["Th"], axis=1)
MODS = {
    "sigma": modification("sigma", sigma=0.3),
    "e": modification("e", mu=2.0),
    # row norms in the tolerance band (f between 0 and 1), lambda_hat too
    "projection": modification(
        "projection", m=2, theta_max=ROW_NORMS * 1.02, lambda_max=1.43, projection_tolerance=0.2
    ),
    "dead_zone": modification("dead_zone", e0=0.1),
    "dead_zone_closed": modification("dead_zone", e0=10.0),
}


@pytest.mark.parametrize("name", list(MODS))
def test_law_evaluation_against_the_formulas(name):
    law = _law(MODS[name], Theta0=0.9 * STATE["Th"] if name == "projection" else None)
    st = STATE
    _, _, d = law.evaluate(st["x"], st["r"], np.r_[st["xm"], st["ed"], st["Th"].ravel(), st["lh"]])
    dth, dlh = _rates(law, **st)
    np.testing.assert_allclose(d[4:14].reshape(2, 5), dth, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(d[14:], dlh, rtol=1e-12, atol=1e-13)
    plain, plain_lh = _rates(_law(None), **st)
    active = not np.allclose(dth, plain)
    assert active == (name != "dead_zone")  # each modification changes the update here, the open zone not
    if name == "projection":  # both rows and lambda_hat in the band, moving outwards: all projected
        assert np.all(np.abs(dth - plain).max(axis=1) > 1e-3) and np.all(dlh != plain_lh)
    if name == "dead_zone_closed":
        assert not np.any(dth) and not np.any(dlh)


@pytest.mark.parametrize("name", ["sigma", "e", "projection", "dead_zone"])
def test_kernel_step_is_textbook_rk4_with_a_modification(name):
    """The generated step of a modified law (Theta's stage values formed, or the dead zone's
    rank one) equals RK4 written out on the whole state around the law's one-lane evaluation."""
    Theta0 = 0.9 * STATE["Th"] if name == "projection" else 0.1 * STATE["Th"]
    law = _law(MODS[name], Theta0=Theta0)
    plant = linear_plant(np.array([[0.2, 1.0], [-1.0, -0.5]]), np.array([[1.0, 0.3], [0.0, 1.0]]),
                         E=np.zeros((2, 2)), x0=[0.3, -0.2])  # fmt: skip
    loop = closed_loop(plant, law)
    fail = ParameterChange(0.5, A=plant.A + 0.3, Lambda=np.array([0.6, 1.0]), f=np.array([0.05, 0.0]))
    r, dt, steps = np.array([0.7, -0.2]), 0.01, 100
    ds = simulate(loop, Constant(r), [fail], t_final=steps * dt, dt=dt, check_dt=False)

    def f(t, z):
        pl = fail.apply(plant) if t >= 0.5 - 1e-12 else plant
        u, _, d_law = law.evaluate(z[:2], r, z[2:])
        return np.r_[pl.A @ z[:2] + pl.B @ (pl.Lambda * u + pl.f) + pl.E @ r + pl.d, d_law]

    z = loop.initial_state()
    for k in range(steps):
        t = k * dt
        k1 = f(t, z)
        k2 = f(t, z + 0.5 * dt * k1)
        k3 = f(t, z + 0.5 * dt * k2)
        k4 = f(t, z + dt * k3)
        z = z + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    got = np.r_[ds.x[0, -1].values, ds.x_m[0, -1].values, ds.e_delta[0, -1].values,
                ds.theta[0, -1].values.ravel(), ds.lambda_hat[0, -1].values]  # fmt: skip
    assert np.abs(got - z).max() < 1e-11 * max(1.0, np.abs(z).max())
    assert np.abs(z[6:16] - Theta0.ravel()).max() > 1e-3  # Theta did adapt


def test_sigma_leakage_matches_its_closed_form():
    """A scalar loop whose input does not reach the plant (B = 0): the plant is the reference model,
    so e = x0 e^{a t} with r = 0, and sigma-modification's Theta_dot = -gamma (b P e omega + sigma Theta)
    integrates in closed form (Gamma = gamma I, Theta0 = 0):

        theta_x(t) = -gamma b P x0^2 (e^{2 a t} - e^{-sigma gamma t}) / (2 a + sigma gamma)
        theta_f(t) = -gamma b P x0   (e^{a t}   - e^{-sigma gamma t}) / (a + sigma gamma)

    and theta_r stays 0 (r = 0). With sigma -> 0 these are the unmodified law's limits."""
    a, b, gamma, sigma, x0, q = -1.0, 2.0, 3.0, 0.2, 0.5, 1.0
    P = q / (-2 * a)  # a P + P a = -q
    for sg in (sigma, None):
        mod = modification("sigma", sigma=sg) if sg else None
        gains = adaptive_gains(B_s=[[b]], n_commands=1, Q=q, Gamma=gamma, modification=mod)
        law = adaptive_law(ReferenceModel([[a]], [[1.0]]), gains)
        loop = closed_loop(linear_plant([[a]], [[0.0]], E=[[1.0]], x0=[x0]), law)
        ds = simulate(loop, Constant(0.0), t_final=6.0, dt=0.001, check_dt=False)
        t, th = ds.time.values, ds.theta[0, :, 0, :].values
        c = (sg or 0.0) * gamma
        k = gamma * b * P
        np.testing.assert_allclose(
            th[:, 0], -k * x0**2 * (np.exp(2 * a * t) - np.exp(-c * t)) / (2 * a + c), atol=1e-11
        )
        np.testing.assert_allclose(th[:, 2], -k * x0 * (np.exp(a * t) - np.exp(-c * t)) / (a + c), atol=1e-11)
        assert not np.any(th[:, 1])
    # with sigma the bias decays as e^{-sigma gamma t} once e has: at t = 6 s, e^{a t} is 2e-3 of it
    assert abs(th[-1, 2]) > 0.05


def test_projection_keeps_every_row_inside_its_bound():
    """The thesis's severe short-period failure (3.4) with 10x its adaptation rates: the unmodified
    gains leave the ball ||Theta|| <= theta_max; projected they never do, and the ideal gains lie
    inside the inner ball (f(Theta*) <= 0), so tracking is kept. The check of (M.9) flags the
    unmodified run."""
    theta_max, eps = 2.95, 0.05
    mod = modification("projection", theta_max=theta_max, projection_tolerance=eps)
    runs = {}
    for name in ("none", "projection"):
        sc, loop, case = _severe(mod if name == "projection" else modification(), scale=10.0)
        ds = simulate(loop, sc.command, sc.failures, t_final=60.0, dt=0.002)
        runs[name] = (np.linalg.norm(ds.theta[0, :, 0, :].values, axis=1), float(ds.error_rms[0]), ds)
    assert np.linalg.norm(case.theta_star) <= theta_max / np.sqrt(1 + eps)
    assert runs["none"][0].max() > 1.1 * theta_max  # the unmodified law leaves the bound
    assert runs["projection"][0].max() <= theta_max * (1 + 1e-9)
    assert runs["projection"][0].max() > theta_max / np.sqrt(1 + eps)  # the operator did act
    assert runs["projection"][1] < 2 * runs["none"][1]  # and the loop still tracks
    assert modification_check(case, runs["projection"][2]).holds
    assert not modification_check(case, runs["none"][2]).holds


def test_modification_refuses_bad_parameters():
    with pytest.raises(ModelError, match="'modification' = 'leak'"):
        modification("leak")
    with pytest.raises(ModelError, match=r"'sigma' = -0.1 must be finite and > 0"):
        modification("sigma", sigma=-0.1)
    with pytest.raises(ModelError, match="'mu' is a parameter of modification = 'e'"):
        modification("sigma", sigma=0.1, mu=1.0)
    with pytest.raises(ModelError, match="'theta_max' has 3 values"):
        modification("projection", m=2, theta_max=[1.0, 2.0, 3.0])
    with pytest.raises(ModelError, match="'theta_max' = 1 is below the norm of the initial gains"):
        adaptive_gains(B_s=[[1.0]], n_commands=1, Q=1.0, Theta0=[1.0, 1.0, 0.0],
                       modification=modification("projection", theta_max=1.0))  # fmt: skip
    with pytest.raises(ModelError, match="diagonal Gamma_u"):
        adaptive_gains(B_s=np.eye(2), n_commands=1, Q=1.0, Gamma_u=[[1.0, 0.1], [0.1, 1.0]],
                       modification=modification("projection", m=2, theta_max=1.0))  # fmt: skip


BASE = Path(example("short_period_severe")).read_text()
BAD = {
    "unknown modification": ('modification = "leak"', "'adaptive.modification'"),
    "negative sigma": ('modification = "sigma"\nsigma = -0.5', "'adaptive.sigma'"),
    "sigma missing": ('modification = "sigma"', "'adaptive.sigma'"),
    "zero mu": ('modification = "e"\nmu = 0.0', "'adaptive.mu'"),
    "bound below Theta0": (
        'Theta0 = [1.0, 1.0, 0.0, 0.0]\nmodification = "projection"\ntheta_max = 1.0',
        "'adaptive.theta_max'",
    ),
    "wrong modification's parameter": ('modification = "projection"\ntheta_max = 5.0\nsigma = 0.1', "'adaptive.sigma'"),
    "parameter without modification": ("e0 = 0.01", "'adaptive.e0'"),
    "bound as text": ('modification = "projection"\ntheta_max = "5"', "'adaptive.theta_max'"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_modification_is_one_line_error(tmp_path, case):
    add, key = BAD[case]
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace("Gamma = [100.0, 100.0, 100.0, 1.0]", f"Gamma = [100.0, 100.0, 100.0, 1.0]\n{add}"))
    res = CliRunner().invoke(app, ["simulate", str(path), "--json"])
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and key in lines[0], res.stderr


def _severe(mod, scale: float = 1.0):
    """The thesis's severe short-period failure (3.4) with ``mod`` and ``scale`` x its rates."""
    sc = load_scenario(example("short_period_severe"))
    base = sc.loop.law
    g = replace(base.gains, Gamma_omega=scale * base.gains.Gamma_omega, modification=mod)
    loop = closed_loop(sc.loop.plant, adaptive_law(base.reference, g, base.nominal, base.saturation))
    return sc, loop, FailureCase(loop, sc.failures)


@pytest.mark.parametrize("name", ["sigma", "e"])
def test_leakage_enters_v_dot_as_derived(name):
    """The Lyapunov identity of sigma- and e-modification (docs/modifications.md, (M.2)): along a
    matched, unsaturated run, V_dot = -e^T Q e - 2 c Tr(Theta_tilde^T Lambda (Theta - Theta0)) with
    c = sigma or mu ||e||; V's increments equal the integral of that rate (Simpson's rule)."""
    mod = modification("sigma", sigma=0.05) if name == "sigma" else modification("e", mu=2.0)
    sc, loop, case = _severe(mod)
    ds = simulate(loop, Constant(0.1), sc.failures, t_final=20.0, dt=0.005)
    V = lyapunov(case, ds).values
    e = (ds.x - ds.x_m)[0].values
    tilde = ds.theta[0].values - case.theta_star
    c = mod.sigma if name == "sigma" else mod.mu * np.linalg.norm(e, axis=1)
    lam = case.final_plant.Lambda
    rate = -np.einsum("ti,ij,tj->t", e, loop.law.gains.Q, e) - 2 * c * np.einsum(
        "tij,i,tij->t", tilde, lam, ds.theta[0].values - loop.law.gains.Theta0
    )
    dt = 0.005
    simpson = dt / 3 * (rate[:-2:2] + 4 * rate[1:-1:2] + rate[2::2])  # over [t_2k, t_2k+2]
    np.testing.assert_allclose(V[2::2] - V[:-2:2], simpson, atol=1e-9 * V[0])
    assert np.abs(simpson).max() > 1e-4 * V[0]  # V does change here


@pytest.mark.parametrize(
    ("name", "mod"),
    [("none", None), ("sigma", modification("sigma", sigma=0.01)), ("e", modification("e", mu=0.5)),
     ("projection", modification("projection", theta_max=3.0, projection_tolerance=0.05)),
     ("dead_zone", modification("dead_zone", e0=0.01))],
)  # fmt: skip
def test_lyapunov_bound_of_each_modification_holds(name, mod):
    sc, loop, case = _severe(mod or modification())
    ds = simulate(loop, sc.command, sc.failures, t_final=40.0, dt=sc.dt)
    check = modification_check(case, ds)
    assert check.kind == name and check.holds, (check.statement, check.worst)
    if name == "projection":
        assert check.conditions["ideal_gains_inside"] and check.conditions["V_nonincreasing"]


def test_sigma_asymptote_and_its_las():
    """leakage_las: the equilibrium is where a long simulation ends, and the LAS is the Jacobian of
    the closed loop (plant + the law's one-lane evaluation) there, by central differences."""
    sc, loop, case = _severe(modification("sigma", sigma=0.002))
    las = leakage_las(case, 0.1)
    ds = simulate(loop, Constant(0.1), sc.failures, t_final=600.0, dt=0.005, save="full", save_every=1000)
    np.testing.assert_allclose(ds.x[0, -1].values, las.x_eq, atol=1e-9)
    np.testing.assert_allclose(ds.theta[0, -1].values, las.theta_eq, atol=1e-9)
    # the margins' saturation check reads the actuator command there, not Theta*'s (x_mc, Theta*)
    from vadapt.analysis.margins import operating_input

    u_end = ds.u_c[0, -1].values
    np.testing.assert_allclose(predicted_margins(case, 0.1).operating_input, u_end, atol=1e-9)
    assert np.abs(operating_input(case, np.array([0.1])) - u_end).max() > 1e-6
    law, pl = loop.law, case.final_plant
    x_m = law.reference.steady_state(np.array([0.1]))

    def f(z):
        u, _, d = law.evaluate(z[:2], [0.1], np.r_[x_m, np.zeros(2), z[2:], law.gains.lambda_hat0])
        return np.r_[pl.A @ z[:2] + pl.B @ (pl.Lambda * u + pl.f) + pl.d, d[4:8]]

    z0 = np.r_[las.x_eq, las.theta_eq.ravel()]
    assert np.abs(f(z0)).max() < 1e-12
    J = np.column_stack([(f(z0 + h) - f(z0 - h)) / 2e-6 for h in 1e-6 * np.eye(6)])
    np.testing.assert_allclose(las.matrix, J, atol=1e-8)
    assert las.eigenvalues.real.max() < 0  # the leak leaves no zero eigenvalue


def test_sigma_margins_are_those_of_its_las():
    """The loop broken at the plant input closes into the LAS of the leak; at the predicted delay
    margin a Pade-delayed loop has a pair on the imaginary axis."""
    _, _, case = _severe(modification("sigma", sigma=0.0005))
    mg = predicted_margins(case, 0.1)
    las = leakage_las(case, 0.1)
    np.testing.assert_allclose(np.sort_complex(mg.adaptive.poles), np.sort_complex(las.eigenvalues), atol=1e-8)
    tau, w = mg.adaptive.delay_margin_s, mg.adaptive.crossover_rad_s
    num, den = ct.pade(tau, 14)
    p = ct.feedback(ct.series(ct.tf(num, den), mg.loop), 1).poles()
    k = np.argmin(np.abs(p - 1j * w))
    assert abs(p[k].real) < 1e-6 and abs(p[k].imag - w) < 1e-6
    # the unmodified law's margin at its own asymptote is close: the leak is slow beside the crossover
    plain = predicted_margins(load_scenario(example("short_period_severe")).case, 0.1, [[-2.262, 0.0829]])
    assert tau == pytest.approx(plain.adaptive.delay_margin_s, rel=0.2)


@pytest.mark.parametrize("name", ["e", "dead_zone", "projection"])
def test_margins_of_modified_laws(name):
    mods = {"e": modification("e", mu=0.5), "dead_zone": modification("dead_zone", e0=0.01),
            "projection": modification("projection", theta_max=2.95, projection_tolerance=0.05)}  # fmt: skip
    _, _, case = _severe(mods[name])
    th = np.array([[-2.262, 0.0829]])
    if name != "projection":
        with pytest.raises(ModelError, match=r"e-modification|dead zone"):
            predicted_margins(case, 0.1, th)
        return
    with pytest.raises(ModelError, match="band"):  # ||Theta* + theta_c|| = 3.0 here, 1.06 below
        predicted_margins(case, 0.1, [[0.3, 0.0]])
    plain = predicted_margins(load_scenario(example("short_period_severe")).case, 0.1, th)
    assert predicted_margins(case, 0.1, th).adaptive.delay_margin_s == plain.adaptive.delay_margin_s


def test_gust_drift_example():
    """The example of docs/modifications.md: under an unmatched gust the thesis's law drifts
    (||Theta|| still growing after 500 s); sigma, e and the dead zone of (M.12)'s width stop growing,
    the projection stays at its bound."""
    sc = load_scenario(example("short_period_gust_drift"))
    base = sc.loop.law
    norms = {}
    for name, mod in (("none", modification()), ("sigma", modification("sigma", sigma=0.001)),
                      ("e", modification("e", mu=1.0)), ("projection", modification("projection", theta_max=1.5)),
                      ("dead_zone", modification("dead_zone", e0=0.41))):  # fmt: skip
        loop = closed_loop(sc.loop.plant, adaptive_law(base.reference, replace(base.gains, modification=mod),
                                                       base.nominal, base.saturation))  # fmt: skip
        ds = simulate(loop, sc.command, sc.failures, t_final=1000.0, dt=sc.dt, save_every=200)
        norms[name] = (ds.time.values, np.linalg.norm(ds.theta[0].values[:, 0, :], axis=1))
    t, nrm = norms["none"]
    assert nrm[-1] > 1.15 * nrm[np.searchsorted(t, 500.0)] and nrm[-1] > 4.5
    for name in ("sigma", "e", "dead_zone"):
        t, nrm = norms[name]
        late = t >= 500.0
        assert nrm[late].max() <= nrm[~late].max() * (1 + 1e-9) and nrm.max() < 2.5, name
    assert norms["projection"][1].max() <= 1.5 * (1 + 1e-9)


def test_transport_controller_takes_a_modification(tmp_path):
    text = (
        Path(example("transport_failure1"))
        .read_text()
        .replace("tsh = true", 'tsh = true\nmodification = "sigma"\nsigma = 0.01')
    )
    path = tmp_path / "t.toml"
    path.write_text(text)
    sc = load_scenario(path)
    assert sc.loop.law.gains.modification.sigma == 0.01 and sc.baseline.law.gains.modification.kind == "none"
    path.write_text(text.replace('kind = "adaptive"', 'kind = "nominal"'))
    res = CliRunner().invoke(app, ["simulate", str(path), "--json"])
    assert res.exit_code == 2 and "'controller.modification'" in res.stderr
