"""The RLAS, the theta_xc iteration, Theorem 2.2 and the Lyapunov function on the chapter-3 example."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vadapt.analysis.flying_qualities import get_spec
from vadapt.analysis.lyapunov import lyapunov
from vadapt.analysis.modes import modal_table
from vadapt.analysis.rlas import estimate_theta_xc, las_eigenvalues, rlas, verify
from vadapt.control.commands import Constant
from vadapt.control.nominal import ideal_gains, lq_state_feedback
from vadapt.plants.short_period import (
    ShortPeriodDerivatives,
    ShortPeriodUncertainty,
    short_period_matrices,
    theta_star,
)
from vadapt.sim.simulate import simulate


def test_lq_gains_match_thesis_magnitudes():
    A, b = short_period_matrices(ShortPeriodDerivatives(), ShortPeriodUncertainty())
    k_x = lq_state_feedback(A, b, [2.0, 1.0], 1.0)[0]
    np.testing.assert_allclose(np.abs(k_x), [0.2816, 0.7434], atol=5e-5)  # thesis 3.2, ERRATA 7


def test_theta_star_closed_form_matches_reference_model(sp):
    """(3.8)'s printed formulas make the failed loop equal the reference model exactly."""
    der = ShortPeriodDerivatives()
    unc = ShortPeriodUncertainty(-1.0, 0.9, 0.7, 0.1)
    law = sp.loop.law
    k_x, k_d = law.nominal.K_x[0], float(law.nominal.K_r[0, 0])
    th = theta_star(der, unc, k_x, k_d)
    A_f, b = short_period_matrices(der, unc)
    ld = unc.lambda_delta
    np.testing.assert_allclose(A_f + ld * np.outer(b, k_x + th[:2]), law.reference.A_m, atol=1e-12)
    np.testing.assert_allclose(ld * b * (k_d + th[2]), law.reference.B_m[:, 0], atol=1e-12)
    assert ld * (th[3] + unc.d_trm) == pytest.approx(0.0)
    np.testing.assert_allclose(ideal_gains(sp.case.final_plant, law.reference, law.nominal)[0], th, atol=1e-12)


@pytest.mark.parametrize("delta_c", [0.05, 0.1, 0.3])
def test_rlas_eigenvalues_are_the_las_nonzero_ones(sp, delta_c):
    plant = sp.case.final_plant
    theta_xc = np.array([[-1.3, 0.4]])
    r = np.sort_complex(rlas(sp.loop, delta_c, plant=plant, theta_xc=theta_xc).eigenvalues)
    las = las_eigenvalues(sp.loop, delta_c, plant=plant, theta_xc=theta_xc)
    nonzero = np.sort_complex(las[np.abs(las) > 1e-8])
    assert las.size == 2 + 4 and nonzero.size == 3  # 2n + 2 eigenvalues, n + 1 stable (2.11)
    np.testing.assert_allclose(nonzero, r, atol=1e-8)


def test_gamma_is_omega_mc_gamma_omega_mc(sp):
    model = rlas(sp.loop, 0.1)
    A_m, b_m = sp.loop.law.reference.A_m, sp.loop.law.reference.B_m[:, 0]
    omega = np.r_[-np.linalg.solve(A_m, b_m * 0.1), 0.1, 1.0]  # (3.9)
    assert model.gamma == pytest.approx(omega @ np.diag([100.0, 100.0, 100.0, 1.0]) @ omega)


def test_modal_table_of_known_second_order_system():
    zeta, wn, tau = 0.5, 2.0, 4.0
    eigs = np.r_[np.roots([1.0, 2 * zeta * wn, wn**2]), -1.0 / tau]
    modes = modal_table(eigs)
    osc = next(m for m in modes if m.kind == "oscillatory")
    first = next(m for m in modes if m.kind == "first_order")
    assert osc.zeta == pytest.approx(zeta) and osc.omega_n == pytest.approx(wn)
    assert first.tau == pytest.approx(tau)


def test_spec_limits():
    spec = get_spec("thesis-3.10")
    eigs = np.roots([1.0, 2 * 0.3 * 3.0, 9.0])  # zeta 0.3 < 0.35
    assert not spec.check(modal_table(eigs))["pass"]
    eigs = np.roots([1.0, 2 * 0.5 * 3.0, 9.0])
    assert spec.check(modal_table(eigs))["pass"]
    a1 = get_spec("mil-f-8785c-A1", n_alpha=20.0)  # CAP 0.28..3.6 1/(s^2 g)
    assert a1.omega_min == pytest.approx(np.sqrt(0.28 * 20.0))
    assert a1.zeta_max == 1.30
    for lower, upper in (("mil-f-8785c-a1", "mil-f-8785c-A1"), ("mil-f-8785c-iii-c1", "mil-f-8785c-III-C1"),
                         ("mil-f-8785c-ii-l-c2", "mil-f-8785c-II-L-C2")):  # fmt: skip
        assert get_spec(lower, n_alpha=20.0) == get_spec(upper, n_alpha=20.0)  # either case, as before


def test_theorem_2_2_mismatch_falls_below_5_percent(sp):
    est = estimate_theta_xc(sp.case, 0.1, dt=sp.dt)
    assert est.converged
    res = verify(sp.case, 0.1, t1=[1.0, 5.0, 8.0, 12.0], window=5.0, dt=sp.dt,
                 theta_xc=est.theta_xc)  # fmt: skip
    mism = res.relative_mismatch
    assert all(m < 0.05 for m in mism[1:]), mism
    assert mism[0] > mism[1] > mism[2] > mism[3]
    # theta_xc = 0 does much worse here: the RLAS is sensitive to theta_xc (issue 2's note)
    res0 = verify(sp.case, 0.1, t1=[5.0], window=5.0, dt=sp.dt,
                  theta_xc=np.zeros((1, 2)), trajectory=res.trajectory)  # fmt: skip
    assert res0.relative_mismatch[0] > 10 * mism[1]


def test_theta_xc_limit_is_orthogonal_to_omega_mc(sp):
    """Proof of Theorem 2.2: the gain error converges to theta_c with omega_mc^T theta_c = 0."""
    plant = sp.case.final_plant
    ds = simulate(sp.loop, Constant(0.1), list(sp.failures), t_final=120.0, dt=sp.dt, save_every=100)
    th_c = ds.theta[0, -1, 0].values - ideal_gains(plant, sp.loop.law.reference, sp.loop.law.nominal)[0]
    model = rlas(sp.loop, 0.1, plant=plant)
    assert abs(model.omega_mc @ th_c) < 1e-8
    assert np.linalg.norm(th_c) > 0.1


def test_lyapunov_non_increasing(sp):
    ds = simulate(sp.loop, sp.command, list(sp.failures), t_final=40.0, dt=sp.dt)
    V = lyapunov(sp.case, ds).values
    assert V[0] > 0
    assert np.diff(V).max() <= 1e-10 * V[0]
    assert V[-1] < 0.5 * V[0]


def test_lyapunov_derivative_is_minus_eQe(sp):
    """V_dot = -e^T Q e (Theorem 2.1), by finite differences along the trajectory."""
    ds = simulate(sp.loop, sp.command, list(sp.failures), t_final=10.0, dt=0.001)
    V = lyapunov(sp.case, ds).values
    e = (ds.x - ds.x_m)[0].values
    Q = sp.loop.law.gains.Q
    vdot = (V[2:] - V[:-2]) / 0.002
    expected = -np.einsum("ti,ij,tj->t", e[1:-1], Q, e[1:-1])
    # skip the samples next to command switches (every 5 s), where V_dot jumps
    t = ds.time.values[1:-1]
    keep = np.abs((t + 2.5) % 5.0 - 2.5) > 0.01
    np.testing.assert_allclose(vdot[keep], expected[keep], atol=1e-5 + 1e-3 * np.abs(expected).max())


def test_lq_gain_agrees_with_python_control():
    import control as ct

    A, b = short_period_matrices(ShortPeriodDerivatives(), ShortPeriodUncertainty(), integrator=True)
    K, _, _ = ct.lqr(A, b.reshape(-1, 1), np.diag([1.0, 1.0, 10.0]), 1.0)
    np.testing.assert_allclose(lq_state_feedback(A, b, [1.0, 1.0, 10.0], 1.0), -K, rtol=1e-9)


def test_rlas_eigenvalue_sum_is_independent_of_gamma(sp):
    """ERRATA 28: sum of the RLAS (2.15) eigenvalues = trace(A_m) + lambda_delta M_delta theta_xc,q.

    Reference values from the thesis's data, not from the RLAS code: A_m = A + b k_x^T with the
    printed LQ gains |k_x| = [0.2816, 0.7434] (sign of ERRATA 7), M_delta = -3.6764, lambda_delta = 0.7.
    """
    from vadapt.analysis.design import with_diagonal_gains

    A, b = short_period_matrices(ShortPeriodDerivatives(), ShortPeriodUncertainty())
    trace_am = A[0, 0] + A[1, 1] + b[1] * 0.7434
    assert trace_am == pytest.approx(-4.865, abs=1e-3)
    plant = sp.case.final_plant
    gammas = []
    for scale in (0.01, 1.0, 100.0):  # Gamma scaled, delta_c in rad or read as degrees
        loop = with_diagonal_gains(sp.loop, scale * np.array([100.0, 100.0, 100.0, 1.0]), np.array([2.0, 1.0]))
        for delta_c in (0.1, np.degrees(0.1)):
            for th_q in (0.0, 0.211, -0.3):
                model = rlas(loop, [delta_c], plant=plant, theta_xc=np.array([[0.5, th_q]]))
                gammas.append(model.gamma)
                expected = trace_am + 0.7 * -3.6764 * th_q
                assert model.eigenvalues.sum().real == pytest.approx(expected, abs=2e-4)
    assert max(gammas) / min(gammas) > 1e5  # gamma varied over five decades
    # the printed 3.4 modes (zeta 0.518, omega_n 4.95 rad/s, tau 3.57 s) need a sum of -5.408 1/s
    assert -2 * 0.518 * 4.95 - 1 / 3.57 == pytest.approx(trace_am + 0.7 * -3.6764 * 0.211, abs=2e-3)


def test_rlas_skill_on_the_design_model_is_the_closed_form():
    """Theorem 2.2 on the B747's design model (3.11), constant command, severe failure: at t1 = 40 s
    the RLAS predicts every state (skill above 0.99), and the reference model alone (x = x_m) errs by
    what the RLAS's free response says in closed form: ||e||^2 over the window is z0^T W z0 with
    W = int_0^T e^{M^T s} c c^T e^{M s} ds from the Lyapunov equation
    M^T W + W M = e^{M^T T} c c^T e^{M T} - c c^T, per state."""
    from scipy.linalg import expm, solve_continuous_lyapunov

    from vadapt.analysis.rlas import predict_window
    from vadapt.experiments import chapter3_nonlinear as c3
    from vadapt.sim.case import FailureCase

    design = c3.make_design(c3.trimmed_plant())
    fail0 = design.failure(c3.SEVERE, 0.0)
    case = FailureCase(design.adaptive, (fail0,))
    model = rlas(case, c3.STEP.value, theta_xc=estimate_theta_xc(case, c3.STEP.value, dt=0.01).theta_xc)
    ds = simulate(design.adaptive, c3.STEP, [fail0], t_final=45.0, dt=design.dt)
    pred = predict_window(model, ds, case.theta_star, 40.0, 5.0)
    assert np.all(pred.skill > 0.99)
    z0 = np.r_[pred.e_sim[0], (ds.theta[0].sel(time=pred.time[0]).values - case.theta_star) @ model.omega_mc]
    M, T = model.matrix, pred.time[-1] - pred.time[0]
    E = expm(M * T)
    for j in range(model.n):
        c = np.eye(M.shape[0])[:, [j]]
        W = solve_continuous_lyapunov(M.T, E.T @ c @ c.T @ E - c @ c.T)
        sampled = pred.reference_error[j] * np.sqrt(design.dt)  # sum over samples -> integral over the window
        assert sampled == pytest.approx(np.sqrt(z0 @ W @ z0), rel=0.01)


def _last_theta(case, t_final: float, dt: float = 0.05, r_c: float = 1.0) -> np.ndarray:
    """Theta (m x p) at ``t_final`` (s, rounded to whole steps) of a constant command under the
    case's failures, where the iteration reads each run."""
    ds = simulate(case.loop, Constant(r_c), list(case.failures), t_final=t_final, dt=dt)
    assert abs(float(ds.time[-1]) - t_final) <= dt / 2
    return ds.theta.isel(scenario=0, time=-1).values


def test_theta_xc_iteration_runs_for_the_loops_slowest_mode():
    """A slow loop: x_dot = -x + u following x_m_dot = -2 x_m + 2 r, Q = 2 (P = 1/2), Gamma = 1e-3 I.
    Its RLAS is [[-2 + theta_xc, 1], [-gamma/2, 0]], gamma = 1e-3 (x_mc^2 + r_c^2 + 1), x_mc = r_c:
    the slow root's time constant is 500-700 s at r_c = 1, and doubling from 60 s (to 1920 s)
    cannot see the limit. The runs must cover 5 of it, and the estimate must meet the limit's
    condition of Theorem 2.2's proof, Theta_c omega_mc = 0 (B Lambda of full rank)."""
    import vadapt as va
    from vadapt.sim.case import FailureCase

    ref = va.ReferenceModel([[-2.0]], [[2.0]])
    law = va.adaptive_law(ref, va.adaptive_gains(B_s=[[1.0]], n_commands=1, Q=2.0, Gamma=1e-3 * np.eye(3)))
    case = FailureCase(va.closed_loop(va.linear_plant([[-1.0]], [[1.0]]), law))
    est = estimate_theta_xc(case, 1.0, dt=0.05)
    assert est.converged and est.reason == ""
    for run in est.history:  # the RLAS's slow root at each run's estimate, in closed form
        a, gamma = -2.0 + run["theta_xc"][0], 1e-3 * 3.0
        assert run["slowest_tau_s"] == pytest.approx(-2.0 / (a + np.sqrt(a * a - 2.0 * gamma)), rel=1e-9)
    assert est.history[1]["t_final_s"] >= 5 * est.history[0]["slowest_tau_s"] > 1920.0
    w = case.omega_mc([1.0])
    theta_c = _last_theta(case, est.history[-1]["t_final_s"]) - case.theta_star
    start = float(np.abs(-case.theta_star @ w).max())  # Theta(0) = 0
    assert float(np.abs(theta_c @ w).max()) < 1e-3 * start
    np.testing.assert_allclose(est.theta_xc, theta_c[:, :1], rtol=1e-9)
    # what the former schedule read at its last run (1920 s) is still far from that condition
    assert float(np.abs((_last_theta(case, 1920.0) - case.theta_star) @ w).max()) > 0.05 * start


def test_theta_xc_iteration_says_what_did_not_converge():
    """With too few runs for the slow mode the estimate is refused with the runs, the change, the
    tolerance and the time constant, in seconds and gain units, and what to change."""
    import vadapt as va
    from vadapt.sim.case import FailureCase

    ref = va.ReferenceModel([[-2.0]], [[2.0]])
    law = va.adaptive_law(ref, va.adaptive_gains(B_s=[[1.0]], n_commands=1, Q=2.0, Gamma=1e-3 * np.eye(3)))
    case = FailureCase(va.closed_loop(va.linear_plant([[-1.0]], [[1.0]]), law))
    est = estimate_theta_xc(case, 1.0, dt=0.05, max_iter=2)
    assert not est.converged
    tau = est.history[0]["slowest_tau_s"]
    assert f"runs of the constant command to t = 60, {5 * tau:.6g} s" in est.reason
    assert f"time constant of {est.history[1]['slowest_tau_s']:.4g} s" in est.reason and "gain units" in est.reason
    assert "give theta_xc, or another constant command" in est.reason


def _window(e_sim, e_rlas, x_m):
    from vadapt.analysis.rlas import WindowPrediction

    e_sim, e_rlas, x_m = (np.asarray(a, dtype=float) for a in (e_sim, e_rlas, x_m))
    return WindowPrediction(np.arange(e_sim.shape[0], dtype=float), e_sim, e_rlas, x_m)


def test_window_skill_by_hand():
    """Three samples, two states. alpha: e = [3, 4, 0], the RLAS [3, 4, 1], so ||x - x_rlas|| = 1 and
    ||x - x_m|| = 5: skill 1 - 1/5 = 0.8. q: e = [0, 0, 2], the RLAS 0: skill 1 - 2/2 = 0. The
    mismatch over both states: sqrt(1 + 4) / sqrt(25 + 4)."""
    w = _window([[3.0, 0.0], [4.0, 0.0], [0.0, 2.0]], [[3.0, 0.0], [4.0, 0.0], [1.0, 0.0]], np.ones((3, 2)))
    np.testing.assert_allclose(w.skill, [0.8, 0.0], rtol=0, atol=1e-15)
    assert w.relative_mismatch == pytest.approx(np.sqrt(5.0 / 29.0), rel=1e-15)
    assert not np.any(w.at_rounding)


@pytest.mark.parametrize("relative", [0.0, 1e-16])
def test_window_skill_is_undefined_where_x_is_x_m_to_rounding(relative):
    """x = x_m exactly, or x - x_m of 1e-16 of x_m (below one rounding), while the RLAS predicts an
    error of 0.1: the ratio would be 1 - 0.1 / 1e-16 = -1e15 (or 0/0); it is NaN, not a number."""
    x_m = np.array([[1.0, -2.0], [1.5, -2.5], [2.0, -3.0]])
    w = _window(relative * x_m, np.full((3, 2), 0.1), x_m)
    assert np.all(w.at_rounding)
    assert np.all(np.isnan(w.skill)) and np.isnan(w.relative_mismatch)


def test_window_skill_just_above_rounding_is_a_number():
    """An error of 1e-10 of x_m (far above rounding, 1e-13 relative and below) is a result: with the
    RLAS predicting it exactly but for one sample, the skill is worked out by hand."""
    x_m = np.ones((4, 1))
    e = 1e-10 * np.array([[1.0], [2.0], [2.0], [4.0]])  # ||e|| = 5e-10
    e_rlas = e.copy()
    e_rlas[3] = 0.0  # ||e - e_rlas|| = 4e-10
    w = _window(e, e_rlas, x_m)
    assert not w.at_rounding[0]
    assert w.skill[0] == pytest.approx(1.0 - 4.0 / 5.0, rel=1e-12)
    assert w.rounding_level[0] == pytest.approx(1e3 * np.finfo(float).eps * 2.0 * (1.0 + 1e-10), rel=1e-9)


def test_window_with_one_state_at_rounding_keeps_the_other():
    """alpha follows x_m to rounding, q does not: alpha's skill is undefined, q's and the mismatch are not."""
    x_m = np.ones((2, 2))
    w = _window([[0.0, 3.0], [1e-17, 4.0]], [[0.5, 3.0], [0.5, 4.0 - 2.5]], x_m)
    assert w.at_rounding.tolist() == [True, False]
    assert np.isnan(w.skill[0]) and w.skill[1] == pytest.approx(1.0 - 2.5 / 5.0, rel=1e-15)
    assert w.relative_mismatch == pytest.approx(np.sqrt(0.25 + 0.25 + 2.5**2) / np.hypot(5.0, 1e-17), rel=1e-12)


def test_figure_caveat_of_a_window_at_rounding():
    """A zoom's caveat names a window where x = x_m to rounding instead of printing 'nan%'."""
    from vadapt.experiments.chapter3 import rlas_caveat

    assert rlas_caveat(float("nan")) == "x = x_m to rounding here: no error for the RLAS to predict"
    assert rlas_caveat(0.2) == "" and "60%" in rlas_caveat(0.6)


def _one_state_case(gamma: float):
    """x_dot = -x + u following x_m_dot = -2 x_m + 2 r, Q = 2 (P = 1/2), Gamma = gamma I."""
    import vadapt as va
    from vadapt.sim.case import FailureCase

    ref = va.ReferenceModel([[-2.0]], [[2.0]])
    law = va.adaptive_law(ref, va.adaptive_gains(B_s=[[1.0]], n_commands=1, Q=2.0, Gamma=gamma * np.eye(3)))
    return FailureCase(va.closed_loop(va.linear_plant([[-1.0]], [[1.0]]), law))


def test_theta_xc_batch_is_each_case_alone(monkeypatch):
    """fig 2-1 for a batch of one-state loops with slow and fast adaptation and several commands:
    two converge, two do not within 3 runs (their second runs have other horizons), one diverges
    (x_m = r_c = 1500 is past the divergence bound of 1e3) and one the step check refuses (its
    RLAS at r_c = 1e4 is too fast for dt). Each run of the iteration is one batched simulation, each
    case to its own horizon, a refused batch again case by case; each case gets what it gets alone (bit for bit:
    the lanes of the batched kernel equal the one-lane kernel), and each run's estimate is
    Theta - Theta* at the end of a simulation of that case alone, with the RLAS's slow time
    constant in closed form (roots of s^2 - a s + gamma/2, a = -2 + theta_xc, gamma = Gamma (2 r_c^2 + 1))."""
    from vadapt.analysis import rlas as rlas_module
    from vadapt.analysis.rlas import estimate_theta_xc_batch
    from vadapt.errors import StepSizeError

    slow, fast = _one_state_case(1e-3), _one_state_case(1.0)
    mixed = [(slow, 1.0, 1e-3), (fast, 1.0, 1.0), (fast, 0.5, 1.0), (slow, 1500.0, 1e-3), (slow, 2.0, 1e-3)]
    calls = []

    def counted(*args, **kw):
        calls.append((kw["t_final"], len(args[0])))
        return simulate(*args, **kw)

    monkeypatch.setattr(rlas_module, "simulate", counted)
    batch = estimate_theta_xc_batch([c for c, _, _ in mixed], [r for _, r, _ in mixed], dt=0.05, max_iter=3)
    monkeypatch.undo()
    # run 1 of all five together; run 2: the four that did not diverge (the fast ones to 120 s); run 3: the slow
    assert [n for _, n in calls] == [5, 4, 2] and calls[1][0][1:3] == [120.0, 120.0]
    assert [e.converged for e in batch] == [False, True, True, False, False]
    assert "diverged (run 1, 60 s)" in batch[3].reason and batch[3].sensitivity == []
    for (case, r_c, gamma), got in zip(mixed, batch, strict=True):
        alone = estimate_theta_xc(case, r_c, dt=0.05, max_iter=3)
        assert (got.converged, got.reason, got.history, got.saturated) == (
            alone.converged, alone.reason, alone.history, alone.saturated)  # fmt: skip
        np.testing.assert_array_equal(got.theta_xc, alone.theta_xc)
        np.testing.assert_array_equal(got.theta_end, alone.theta_end)
        assert got.sensitivity == alone.sensitivity
        for run in got.history:
            if run.get("diverged"):
                continue
            theta_c = _last_theta(case, run["t_final_s"], r_c=r_c) - case.theta_star
            assert run["theta_xc"] == theta_c[:, :1].ravel().tolist()
            a = -2.0 + run["theta_xc"][0]
            slowest = min(-np.roots([1.0, -a, gamma * (2 * r_c**2 + 1) / 2]).real)
            assert run["slowest_tau_s"] == pytest.approx(1.0 / slowest, rel=1e-9)
    # the refused case in a batch: its error (as alone), the others' estimates unchanged
    calls.clear()
    monkeypatch.setattr(rlas_module, "simulate", counted)
    refused = estimate_theta_xc_batch([fast, *(c for c, _, _ in mixed)], [1e4, *(r for _, r, _ in mixed)], dt=0.05,
                                      max_iter=3)  # fmt: skip
    monkeypatch.undo()
    assert [n for _, n in calls] == [6, 1, 1, 1, 1, 1, 1, 4, 2]  # run 1 refused together: again case by case
    with pytest.raises(StepSizeError) as alone:
        estimate_theta_xc(fast, 1e4, dt=0.05, max_iter=3)
    assert isinstance(refused[0], StepSizeError) and str(refused[0]) == str(alone.value)
    for got, want in zip(refused[1:], batch, strict=True):
        assert (got.history, got.reason, got.sensitivity) == (want.history, want.reason, want.sensitivity)
        np.testing.assert_array_equal(got.theta_xc, want.theta_xc)


def test_mismatch_text_of_an_undefined_mismatch():
    """A mismatch undefined because x = x_m to rounding (NaN; None as the verify JSON writes it) prints
    as n/a with the reason in every format the summary uses, not 'nan %' or a TypeError; a defined one
    by hand: 0.012345 is 1.23 % (3 significant digits), 1.2 % (2), 1.2% ('.1%')."""
    from vadapt.analysis.rlas import UNDEFINED_MISMATCH, mismatch_text

    x_m = np.ones((3, 1))
    undefined = _window(np.zeros((3, 1)), np.full((3, 1), 0.1), x_m).relative_mismatch  # x = x_m exactly
    for value in (undefined, None):
        assert mismatch_text(value) == mismatch_text(value, ".3g", percent=True) == UNDEFINED_MISMATCH
    assert UNDEFINED_MISMATCH == "n/a (x = x_m to rounding)"
    assert mismatch_text(0.012345, ".3g", percent=True) == "1.23 %"
    assert mismatch_text(0.012345, ".2g", percent=True) == "1.2 %"
    assert mismatch_text(0.012345) == "1.2%" and mismatch_text(0.5, ".0%") == "50%"


def test_theta_xc_batch_over_failure_times_runs_together():
    """Cases whose failures (a loss of effectiveness, a bias) come at different times, and so have
    runs of other horizons from the first (60 s after each last failure), run together: one
    batched simulation per run of the iteration, each case bitwise as alone, each run's estimate
    Theta - Theta* at the end of a simulation of that case alone to that run's horizon."""
    from vadapt.analysis import rlas as rlas_module
    from vadapt.analysis.rlas import estimate_theta_xc_batch
    from vadapt.plants.failures import ParameterChange
    from vadapt.sim.case import FailureCase

    base = _one_state_case(1e-2).loop
    cases = [FailureCase(base, (ParameterChange(t, Lambda=np.array([lam]), f=np.array([0.1])),))
             for t, lam in ((1.0, 0.5), (7.35, 0.7), (15.55, 0.4), (0.0, 0.9))]  # fmt: skip
    calls = []

    def counted(*args, **kw):
        calls.append(kw["t_final"])
        return simulate(*args, **kw)

    monkeypatch = pytest.MonkeyPatch()
    monkeypatch.setattr(rlas_module, "simulate", counted)
    batch = estimate_theta_xc_batch(cases, [1.0] * 4, dt=0.05, max_iter=3)
    monkeypatch.undo()
    assert [e.history[0]["t_final_s"] for e in batch] == pytest.approx([61.0, 67.35, 75.55, 60.0], rel=1e-15)
    assert len(calls) == max(len(e.history) for e in batch) and len(calls[0]) == 4
    assert len(calls[1]) > 1  # the later runs (horizons from each RLAS) together too
    for case, got in zip(cases, batch, strict=True):
        alone = estimate_theta_xc(case, 1.0, dt=0.05, max_iter=3)
        assert (got.converged, got.reason, got.history, got.saturated) == (
            alone.converged, alone.reason, alone.history, alone.saturated)  # fmt: skip
        np.testing.assert_array_equal(got.theta_xc, alone.theta_xc)
        np.testing.assert_array_equal(got.theta_end, alone.theta_end)
        for run in got.history:
            theta = _last_theta(case, run["t_final_s"])
            assert run["theta_xc"] == (theta - case.theta_star)[:, :1].ravel().tolist()
        np.testing.assert_array_equal(got.theta_end, _last_theta(case, got.history[-1]["t_final_s"]))


def test_verify_refuses_windows_it_cannot_fill(sp):
    """A given trajectory shorter than the last window cut it short without a word (the mismatch of a
    one-sample window); a window length <= 0 s or no window start makes no verification: refused."""
    import vadapt as va
    from vadapt.errors import ModelError

    ds = va.simulate(sp.loop, va.Constant(0.1), list(sp.failures), t_final=6.0, dt=sp.dt)
    args = {"dt": sp.dt, "theta_xc": [[0.0, 0.0]]}
    with pytest.raises(ModelError, match=r"the trajectory ends at t = 6 s, before the last window ends \(9 s"):
        va.verify(sp.case, 0.1, t1=[1.0, 4.0], window=5.0, trajectory=ds, **args)
    for t1, window in (([1.0], 0.0), ([], 5.0), ([-1.0], 1.0), ([1.0], math.nan)):
        with pytest.raises(ModelError, match="give window start times >= 0 s"):
            va.verify(sp.case, 0.1, t1=t1, window=window, **args)
    res = va.verify(sp.case, 0.1, t1=[1.0], window=5.0, trajectory=ds, **args)  # inside: as before
    assert res.windows[0].time[-1] == pytest.approx(6.0)


def test_theta_xc_readout_refuses_a_time_outside_the_run():
    """The read-out at a time within the run is the saved sample there (read here by position: 1 s is
    sample 100 of dt = 0.01 s); a time after the horizon or before the start is refused in one line
    naming the run's span (it took the last sample, silently). With a horizon per scenario the span
    is the scenario's own."""
    import vadapt as va
    from vadapt.analysis.rlas import theta_xc_readout
    from vadapt.errors import ModelError
    from vadapt.sim.case import FailureCase

    ref = va.ReferenceModel([[-2.0]], [[2.0]])
    law = va.adaptive_law(ref, va.adaptive_gains(B_s=[[1.0]], n_commands=1, Q=2.0, Gamma=np.eye(3)))
    case = FailureCase(va.closed_loop(va.linear_plant([[-1.0]], [[1.0]]), law))
    ds = simulate([case.loop] * 2, Constant(1.0), [[], []], t_final=[2.0, 1.0], dt=0.01)
    got = theta_xc_readout(case, ds, 1.0)
    np.testing.assert_array_equal(got, ds.theta.values[0, 100] - case.theta_star)
    np.testing.assert_array_equal(theta_xc_readout(case, ds, 2.0), ds.theta.values[0, 200] - case.theta_star)
    for at, scenario, span in ((2.5, 0, "0 to 2 s"), (-0.1, 0, "0 to 2 s"), (1.5, 1, "0 to 1 s")):
        with pytest.raises(ModelError, match=f"at = {at} s lies outside the run, which spans {span}"):
            theta_xc_readout(case, ds, at, scenario=scenario)
    np.testing.assert_array_equal(theta_xc_readout(case, ds, 1.0, scenario=1),
                                  ds.theta.values[1, 100] - case.theta_star)  # fmt: skip
