"""The batched RK4 simulator against independent solutions: matrix exponential and solve_ivp."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from vadapt.control.commands import Constant, Doublets, Schedule, SquareWave, Step
from vadapt.control.law import adaptive_law
from vadapt.control.saturation import saturation
from vadapt.errors import ModelError
from vadapt.models.gains import NominalGains, adaptive_gains
from vadapt.models.plant import ReferenceModel, linear_plant
from vadapt.plants.failures import ParameterChange
from vadapt.sim.closed_loop import closed_loop
from vadapt.sim.simulate import load_trajectory, save_trajectory, simulate, trajectory_metrics

A = np.array([[-0.5, 1.0], [-2.0, -0.3]])
B = np.array([[0.0], [1.5]])
A_M = np.array([[-1.0, 1.0], [-4.0, -2.0]])
B_M = np.array([[0.0], [2.0]])


def _loop(adaptive: bool, Gamma=(5.0, 5.0, 5.0, 1.0), sat=None, K_x=((0.3, -0.2),)):
    ref = ReferenceModel(A_M, B_M)
    g = adaptive_gains(B_s=B, n_commands=1, Q=[1.0, 2.0], Gamma=list(Gamma), adaptive=adaptive)
    law = adaptive_law(ref, g, NominalGains(np.array(K_x), [[0.4]]), sat)
    return closed_loop(linear_plant(A, B, Lambda=0.8, f=0.05, x0=[0.1, -0.2]), law)


def test_fixed_gain_loop_matches_matrix_exponential():
    """Adaptation off: the closed loop is LTI, solved exactly by expm (augmented with r, 1)."""
    loop = _loop(False)
    ds = simulate(loop, Constant(0.3), t_final=4.0, dt=0.01)
    K_x, K_r = np.array([[0.3, -0.2]]), 0.4
    lam, f = 0.8, 0.05
    # state [x, x_m, 1]: x_dot = (A + lam B K_x) x + B (lam K_r r + f)
    F = np.zeros((5, 5))
    F[:2, :2] = A + lam * B @ K_x
    F[:2, 4] = (B * (lam * K_r * 0.3 + f)).ravel()
    F[2:4, 2:4] = A_M
    F[2:4, 4] = (B_M * 0.3).ravel()
    z0 = np.r_[0.1, -0.2, 0.0, 0.0, 1.0]
    for t in (0.5, 2.0, 4.0):
        exact = expm(F * t) @ z0
        k = round(t / 0.01)
        np.testing.assert_allclose(ds.x[0, k].values, exact[:2], atol=1e-9)
        np.testing.assert_allclose(ds.x_m[0, k].values, exact[2:4], atol=1e-9)


def _reference_rhs(t, z, r_of_t, Gamma, P, sat_max):
    """The adaptive law re-derived from (2.4)-(2.6) for this test, independently of vadapt."""
    x, xm, th = z[:2], z[2:4], z[4:8]
    r = r_of_t(t)
    omega = np.r_[x, r, 1.0]
    u_c = 0.3 * x[0] - 0.2 * x[1] + 0.4 * r + th @ omega
    u = np.clip(u_c, -sat_max, sat_max)
    e = x - xm
    dx = A @ x + B[:, 0] * (0.8 * u + 0.05)
    dxm = A_M @ xm + B_M[:, 0] * r
    dth = -np.diag(Gamma) @ omega * (B[:, 0] @ P @ e)
    return np.r_[dx, dxm, dth]


@pytest.mark.parametrize("sat_max", [np.inf, 0.35])
def test_adaptive_loop_matches_solve_ivp(sat_max):
    sat = None if np.isinf(sat_max) else saturation("rectangular", 1, u_max=sat_max)
    loop = _loop(True, sat=sat)
    dt = 0.002
    ds = simulate(loop, Step(1.0, 0.5), t_final=6.0, dt=dt)
    P = loop.law.P
    Gamma = np.array([5.0, 5.0, 5.0, 1.0])
    r_of_t = lambda t: 0.5 if t >= 1.0 else 0.0  # noqa: E731
    sol = solve_ivp(_reference_rhs, (0.0, 6.0), np.r_[0.1, -0.2, 0, 0, np.zeros(4)],
                    args=(r_of_t, Gamma, P, sat_max), rtol=1e-10, atol=1e-12, max_step=0.01,
                    t_eval=[2.0, 4.0, 6.0])  # fmt: skip
    for i, t in enumerate(sol.t):
        k = round(t / dt)
        np.testing.assert_allclose(ds.x[0, k].values, sol.y[:2, i], atol=1e-6)
        np.testing.assert_allclose(ds.theta[0, k, 0].values, sol.y[4:, i], atol=1e-6)


def test_p_solves_lyapunov_equation():
    P = _loop(True).law.P
    np.testing.assert_allclose(A_M.T @ P + P @ A_M, -np.diag([1.0, 2.0]), atol=1e-12)


def test_divergence_is_flagged_and_batch_continues():
    stable = _loop(False)
    unstable = _loop(False, K_x=((3.0, 3.0),))  # A + 0.8 B K_x has a positive eigenvalue
    assert np.linalg.eigvals(A + 0.8 * B @ np.array([[3.0, 3.0]])).real.max() > 0
    ds = simulate([stable, unstable], Constant(0.1), t_final=30.0, dt=0.01, divergence_bound=100.0)
    assert ds.diverged.values.tolist() == [0, 1]
    assert np.isnan(ds.t_diverged[0])
    t_div = float(ds.t_diverged[1])
    assert 0 < t_div < 30.0
    x_at = ds.x[1].sel(time=t_div - 0.01, method="nearest").values
    assert np.isnan(ds.x[1, -1, 0]) and np.isfinite(x_at).all()
    assert np.isfinite(ds.x[0, -1]).all()


def test_divergence_bound_must_be_positive_and_inf_stops_only_on_overflow():
    """The driver compares |x|^2 with bound^2: a negative bound would act as its absolute value,
    NaN would stop every run at once; both are refused. With inf only a non-finite state stops a
    run, at the same step as with a bound of 1e200 that never trips (the test below)."""
    stable, unstable = _loop(False), _loop(False, K_x=((3.0, 3.0),))
    for bad in (-100.0, 0.0, float("nan")):
        with pytest.raises(ModelError, match=r"divergence_bound = .* must be a positive norm"):
            simulate(stable, Constant(0.1), t_final=1.0, dt=0.01, divergence_bound=bad)
    runs = [simulate([stable, unstable], Constant(0.1), t_final=400.0, dt=0.01, save="metrics", divergence_bound=b)
            for b in (float("inf"), 1e200)]  # fmt: skip
    assert runs[0].diverged.values.tolist() == [0, 1]
    np.testing.assert_array_equal(runs[0].t_diverged.values, runs[1].t_diverged.values)


def test_loops_that_differ_only_in_modification_or_mask_run_their_own_law_in_one_batch():
    """Scenarios share a kernel only when their laws are equal in every field: two sigma values,
    or the same law with one regressor entry not adapted, each run in a batch as alone (they ran
    with the first scenario's law before)."""
    from vadapt.models.gains import modification

    ref = ReferenceModel(A_M, B_M)

    def loop(mod=None, adapted=None):
        g = adaptive_gains(B_s=B, n_commands=1, Q=[1.0, 2.0], Gamma=[5.0, 5.0, 5.0, 1.0], modification=mod,
                           adapted=adapted)  # fmt: skip
        law = adaptive_law(ref, g, NominalGains(np.array([[0.3, -0.2]]), [[0.4]]))
        return closed_loop(linear_plant(A, B, Lambda=0.8, f=0.05, x0=[0.1, -0.2]), law)

    loops = [loop(modification("sigma", sigma=0.01)), loop(modification("sigma", sigma=2.0)), loop(),
             loop(adapted=[True, True, True, False])]  # fmt: skip
    cmd = SquareWave(0.1, 4.0, seed=1)
    both = simulate(loops, cmd, t_final=8.0, dt=0.01, lanes=1)  # the kernels of the runs alone: compiled once
    for k, lp in enumerate(loops):
        alone = simulate(lp, cmd, t_final=8.0, dt=0.01)
        np.testing.assert_allclose(both.theta[k].values, alone.theta[0].values, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(both.x[k].values, alone.x[0].values, rtol=1e-12, atol=1e-15)
    theta = both.theta.values[:, -1].reshape(4, -1)  # the laws differ, so do their gains
    assert np.abs(theta[0] - theta[1]).max() > 1e-2 and np.abs(theta[2] - theta[3]).max() > 1e-3
    assert theta[3][-1] == 0.0  # the bias entry, not adapted, stays at its initial 0


def test_overflow_is_flagged_when_the_bound_never_trips():
    """|x| (or Theta) grows past the largest double (the squared bound is inf): the first step whose
    new state is not finite ends the lane; its neighbours in the chunk run on untouched."""
    stable, unstable = _loop(False), _loop(False, K_x=((3.0, 3.0),))
    ds = simulate([stable, unstable, stable], Constant(0.1), t_final=400.0, dt=0.01, divergence_bound=1e200)
    assert ds.diverged.values.tolist() == [0, 1, 0]
    k = round(float(ds.t_diverged[1]) / 0.01)
    last = ds.x[1, k - 1].values
    assert np.isfinite(last).all() and np.abs(last).max() > 1e306  # one step from overflow
    assert np.isnan(ds.x[1, k:]).all()
    np.testing.assert_array_equal(ds.x[0].values, ds.x[2].values)
    assert np.isfinite(ds.x[0]).all()
    # with a magnitude limit, an overflowed Theta leaves u (and so x) finite: it must still end the lane
    sat = _loop(True, sat=saturation("rectangular", 1, u_max=0.5))
    ds = simulate(sat, Constant(0.1), [ParameterChange(0.5, A=2.0 * np.eye(2))], t_final=400.0, dt=0.01,
                  divergence_bound=1e300)  # fmt: skip
    k = round(float(ds.t_diverged[0]) / 0.01)
    theta = ds.theta[0].values.reshape(ds.time.size, -1)
    assert np.isfinite(theta[:k]).all() and np.abs(theta[k - 1]).max() > 1e300
    assert np.isfinite(ds.x[0, :k]).all() and np.isnan(theta[k:]).all()


def test_failure_event_applies_at_its_time():
    loop = _loop(False)
    fail = ParameterChange(2.0, Lambda=np.array([0.0]), f=np.array([0.0]))
    ds = simulate(loop, Constant(0.0), [fail], t_final=4.0, dt=0.01)
    # after t = 2 s the actuator is dead: x follows the open-loop A exactly
    k = 200
    x2 = ds.x[0, k].values
    np.testing.assert_allclose(ds.x[0, 400].values, expm(A * 2.0) @ x2, atol=1e-9)
    assert float(ds.metrics_from[0]) == 2.0


def test_batch_equals_individual_runs():
    loops = [_loop(True, Gamma=(g, g, g, 1.0)) for g in (1.0, 5.0, 20.0)]
    cmds = [SquareWave(0.2, 4.0, seed=s) for s in (1, 2, 3)]
    batch = simulate(loops, cmds, t_final=8.0, dt=0.005, save="metrics")
    for i in range(3):
        one = simulate(loops[i], cmds[i], t_final=8.0, dt=0.005, save="metrics")
        assert float(one.error_rms[0]) == pytest.approx(float(batch.error_rms[i]), rel=1e-12)


def test_netcdf_round_trip(tmp_path):
    ds = simulate(_loop(True), Constant(0.2), t_final=1.0, dt=0.01)
    path = tmp_path / "traj.nc"
    save_trajectory(ds, str(path))
    back = load_trajectory(str(path))
    np.testing.assert_array_equal(back.x.values, ds.x.values)
    assert back.attrs["dt_s"] == 0.01
    assert list(back.state.values) == list(ds.state.values)


def test_commands():
    sched = Schedule([0.0, 1.0, 3.0], [0.5, -0.5, 0.0])
    np.testing.assert_allclose(sched(np.array([0.0, 0.99, 1.0, 2.9, 3.5]))[:, 0],
                               [0.5, 0.5, -0.5, -0.5, 0.0])  # fmt: skip
    d = Doublets(0.2, 1.0, (1.0, 5.0)).to_schedule(10.0, 1)
    np.testing.assert_allclose(d(np.array([0.5, 1.5, 2.5, 3.5, 5.5, 6.5]))[:, 0],
                               [0, 0.2, -0.2, 0, 0.2, -0.2])  # fmt: skip
    a = SquareWave(0.1, 10.0, seed=7).to_schedule(50.0, 1)
    b = SquareWave(0.1, 10.0, seed=7).to_schedule(50.0, 1)
    c = SquareWave(0.1, 10.0, seed=8).to_schedule(50.0, 1)
    np.testing.assert_array_equal(a.values, b.values)
    assert not np.array_equal(a.values, c.values)
    assert np.all(np.sign(a.values[:, 0]) == (-1.0) ** np.arange(a.times.size))
    assert np.all(np.abs(a.values) <= 0.1) and np.all(np.abs(a.values) >= 0.025)


def test_one_step_law_evaluation_matches_kernel():
    loop = _loop(True, sat=saturation("rectangular", 1, u_max=0.2))
    ds = simulate(loop, Constant(0.4), t_final=1.0, dt=0.01)
    z = np.r_[ds.x[0, 50].values, ds.x_m[0, 50].values, ds.e_delta[0, 50].values,
              ds.theta[0, 50].values.ravel(), ds.lambda_hat[0, 50].values]  # fmt: skip
    u, u_c, _ = loop.law.evaluate(z[:2], [0.4], z[2:])
    assert u[0] == pytest.approx(float(ds.u[0, 50, 0]), abs=1e-12)
    assert u_c[0] == pytest.approx(float(ds.u_c[0, 50, 0]), abs=1e-12)
    assert abs(u[0]) <= 0.2


def test_multi_input_law_against_hand_formula():
    """One lane of the law, m = 2 with distinct Gamma_u, Gamma_omega, Gamma_lambda and TSH on,
    against (4.18)-(4.19)/(5.11)-(5.14) written out here."""
    rng = np.random.default_rng(1)
    A_m = np.array([[-1.0, 0.5], [0.0, -2.0]])
    B_m = np.eye(2)
    B_s = np.array([[1.0, 0.2], [0.1, 0.8]])
    Gu, Gw, Gl = np.diag([0.3, 0.7]), np.diag([1.0, 2.0, 3.0, 4.0, 5.0]), np.diag([0.4, 0.9])
    K_x, K_r = np.array([[0.1, 0.2], [0.3, -0.1]]), np.array([[0.5, 0.0], [0.0, 0.5]])
    law = adaptive_law(
        ReferenceModel(A_m, B_m),
        adaptive_gains(
            B_s=B_s,
            n_commands=2,
            Q=[1.0, 3.0],
            Gamma=np.diag(Gw),
            Gamma_u=np.diag(Gu),
            Gamma_lambda=np.diag(Gl),
            tsh=True,
        ),
        NominalGains(K_x, K_r),
        saturation("rectangular", 2, u_min=[-0.3, -1.0], u_max=[0.4, 1.0]),
    )
    x, r = rng.normal(size=2), np.array([0.7, -0.2])
    xm, ed, Th, lh = rng.normal(size=2), rng.normal(size=2) * 0.1, rng.normal(size=(2, 5)), np.array([0.9, 1.1])
    u, u_c, d = law.evaluate(x, r, np.r_[xm, ed, Th.ravel(), lh])
    omega = np.r_[x, r, 1.0]
    uc = K_x @ x + K_r @ r + Th @ omega
    uu = np.clip(uc, [-0.3, -1.0], [0.4, 1.0])
    du = uu - uc
    P = law.P
    np.testing.assert_allclose(A_m.T @ P + P @ A_m, -np.diag([1.0, 3.0]), atol=1e-12)
    s = B_s.T @ P @ (x - xm - ed)
    np.testing.assert_allclose(u_c, uc, atol=1e-12)
    np.testing.assert_allclose(u, uu, atol=1e-12)
    np.testing.assert_allclose(d[:2], A_m @ xm + B_m @ r, atol=1e-12)
    np.testing.assert_allclose(d[2:4], A_m @ ed + B_s @ (lh * du), atol=1e-12)
    np.testing.assert_allclose(d[4:14].reshape(2, 5), -np.outer(Gu @ s, Gw @ omega), atol=1e-12)
    np.testing.assert_allclose(d[14:], Gl @ (du * s), atol=1e-12)
    assert np.any(du != 0)  # the saturation is active in this case


def test_lanes_of_one_law_equal_individual_runs():
    """Scenarios sharing one law run as lanes of one chunk; failures at off-grid times."""
    loop = _loop(True, sat=saturation("rectangular", 1, u_max=0.5))
    fails = [
        [ParameterChange(t, Lambda=np.array([lam]), f=np.array([0.02]))]
        for t, lam in ((0.733, 0.5), (1.2049, 0.8), (2.5, 0.3))
    ]
    cmds = [SquareWave(0.3, 2.0, seed=s) for s in (4, 5, 6)]
    batch = simulate(loop, cmds, fails, t_final=6.0, dt=0.005, lanes=2)
    for i in range(3):
        one = simulate(loop, cmds[i], fails[i], t_final=6.0, dt=0.005)
        np.testing.assert_array_equal(one.x[0].values, batch.x[i].values)
        assert float(one.saturated_fraction[0, 0]) == float(batch.saturated_fraction[i, 0])
    assert float(batch.metrics_from[1]) == pytest.approx(1.2049)


def test_chunks_taken_by_any_thread_give_each_scenario_its_own_result():
    """A batch of 7 chunks (2 lanes each, the last of one) on two threads, which take the chunks
    as they come: each scenario's metrics are bitwise those of the batch reversed on one thread,
    where it runs in another chunk and lane, so no chunk is skipped, run twice or mixed up. The
    scenarios have 0, 1 or 2 failures and commands of different lengths, and match their runs
    alone."""
    import numba

    loop = _loop(True, sat=saturation("rectangular", 1, u_max=0.5))

    def lock(t, k):
        return ParameterChange(t, Lambda=np.array([0.4 + 0.04 * k]), f=np.array([0.02]))

    fails = [[lock(0.3 + 0.1 * k, k), lock(1.7, k + 1)][: k % 3] for k in range(13)]
    cmds = [SquareWave(0.3, 2.0, seed=k) if k % 2 else Step(0.4 + 0.1 * k, 0.2) for k in range(13)]
    run = {"t_final": 3.0, "dt": 0.005, "save": "metrics"}
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        both = simulate(loop, cmds, fails, lanes=2, **run)
        numba.set_num_threads(1)
        alone = simulate(loop, cmds[::-1], fails[::-1], lanes=2, **run)
    finally:
        numba.set_num_threads(threads)
    assert np.all(np.isfinite(both.error_rms.values)) and len(set(both.error_rms.values.tolist())) == 13
    for name in ("error_rms", "error_max", "error_final", "saturated_fraction"):
        np.testing.assert_array_equal(both[name].values, alone[name].values[::-1])
    for k in (0, 4, 11):  # no failure, one, two
        one = simulate(loop, cmds[k], fails[k], **run)
        assert float(one.error_rms[0]) == pytest.approx(float(both.error_rms[k]), rel=1e-12)
        assert float(one.metrics_from[0]) == float(both.metrics_from[k])


def test_metrics_summed_in_the_step_equal_those_of_the_saved_trajectory():
    """The step sums ||x - x_m||^2 and saturation counts from each lane's metrics_from on; the
    same numbers recomputed from every saved sample (plus a lane that diverges, whose final error
    is undefined)."""
    loop = _loop(True, sat=saturation("rectangular", 1, u_max=0.5))
    fails = [[ParameterChange(t, Lambda=np.array([lam]), f=np.array([0.02]))]
             for t, lam in ((0.733, 0.5), (1.2049, 0.8), (2.5, 0.3))]  # fmt: skip
    fails.append([ParameterChange(0.5, A=2.0 * np.eye(2))])  # unstable, beyond what u can hold
    cmds = [SquareWave(1.5, 2.0, seed=s) for s in (4, 5, 6, 7)]
    ds = simulate(loop, cmds, fails, t_final=6.0, dt=0.005, divergence_bound=5.0)
    assert ds.diverged.values.tolist() == [0, 0, 0, 1]
    for i in range(4):
        t0 = float(ds.metrics_from[i])
        want = trajectory_metrics(ds, t0, i)
        for key, value in want.items():
            assert float(ds[key][i]) == pytest.approx(value, rel=1e-12, nan_ok=True), key
        alive = (ds.time >= t0 - 1e-12) & np.isfinite(ds.u[i, :, 0])
        frac = float((ds.u[i, alive, 0] != ds.u_c[i, alive, 0]).mean())
        assert float(ds.saturated_fraction[i, 0]) == pytest.approx(frac, rel=1e-12)
    assert np.isnan(ds.error_final[3]) and float(ds.saturated_fraction[:3].max()) > 0.05
    # saturated for thousands of steps: the step's packed counts (10 bits a field) drained in time
    tight = _loop(True, sat=saturation("rectangular", 1, u_max=0.01))
    ds = simulate(tight, SquareWave(1.5, 2.0, seed=4), t_final=25.0, dt=0.005)
    frac = float((ds.u[0, :, 0] != ds.u_c[0, :, 0]).mean())
    assert float(ds.saturated_fraction[0, 0]) == pytest.approx(frac, rel=1e-12) and frac > 0.9


def test_empty_horizon_and_late_metrics():
    """A metrics_from after the horizon (of any scenario; the horizon as rounded to whole steps) left
    every error metric NaN without a word: refused in one line. A start at the horizon counts its
    last step: the RMS and the peak are then ||x - x_m|| at the final sample."""
    loop = _loop(False)
    with pytest.raises(ModelError, match="shorter than one step"):
        simulate(loop, Constant(0.1), t_final=0.001, dt=0.01)
    late = r"^metrics_from = 5 s is after the horizon t_final = 1 s, so no step would be counted and every error"
    with pytest.raises(ModelError, match=late + r" metric would be NaN: give metrics_from <= "):
        simulate(loop, Constant(0.1), t_final=1.0, dt=0.01, metrics_from=5.0)
    with pytest.raises(ModelError, match=r"metrics_from = 1.002 s is after the horizon t_final = 1 s"):
        simulate(loop, Constant(0.1), t_final=1.004, dt=0.01, metrics_from=1.002)  # 100 steps: 1 s
    with pytest.raises(ModelError, match=r"^metrics_from = 5 s of scenario 0 is after the horizon t_final = 2 s"):
        simulate([loop, loop], Constant(0.1), t_final=[2.0, 6.0], dt=0.01, metrics_from=5.0)
    # by default from the first failure: a run that ends before it has no metrics after it (documented NaN)
    ds = simulate(loop, Constant(0.1), [[ParameterChange(0.5, Lambda=0.5)], [ParameterChange(3.0, Lambda=0.5)]],
                  t_final=2.0, dt=0.01, save="metrics")  # fmt: skip
    assert np.isfinite(ds.error_rms[0]) and np.isnan(ds.error_rms[1]) and float(ds.metrics_from[1]) == 3.0
    for bad in (math.nan, [1.0, 2.0, 3.0], [[1.0]]):
        with pytest.raises(ModelError, match="give one finite time"):
            simulate([loop, loop], Constant(0.1), t_final=2.0, dt=0.01, metrics_from=bad)
    ds = simulate([loop, loop], Constant(0.1), t_final=[2.0, 6.0], dt=0.01, metrics_from=[2.0, 5.0])
    e_end = np.linalg.norm(ds.x[0, 200].values - ds.x_m[0, 200].values)  # scenario 0's sample at its horizon
    assert float(ds.error_rms[0]) == pytest.approx(e_end, rel=1e-12)
    assert float(ds.error_max[0]) == pytest.approx(e_end, rel=1e-12)
    for key, value in trajectory_metrics(ds, 5.0, 1).items():
        assert float(ds[key][1]) == pytest.approx(value, rel=1e-12), key
    with pytest.raises(ModelError, match="lanes = 0"):
        simulate(loop, Constant(0.1), t_final=1.0, dt=0.01, lanes=0)


def test_kernel_step_is_textbook_rk4_on_the_whole_state():
    """The generated step forms no stage values of Theta (rank-one updates, terms held over a step);
    it must equal RK4 written out on the whole closed-loop state, here with a full Gamma_omega
    (every weight depends on x), TSH, lambda adaptation, saturation and a failure mid-run."""
    rng = np.random.default_rng(3)
    A_m = np.array([[-1.0, 0.5], [0.0, -2.0]])
    G = rng.normal(size=(5, 5))
    law = adaptive_law(ReferenceModel(A_m, np.eye(2)),
                       adaptive_gains(B_s=np.array([[1.0, 0.2], [0.1, 0.8]]), n_commands=2, Q=[1.0, 3.0],
                                      Gamma=G @ G.T + np.eye(5), Gamma_u=[0.3, 0.7], Gamma_lambda=[0.4, 0.9],
                                      tsh=True),
                       NominalGains(np.array([[0.1, 0.2], [0.3, -0.1]]), np.eye(2) * 0.5),
                       saturation("rectangular", 2, u_min=[-0.3, -1.0], u_max=[0.4, 1.0]))  # fmt: skip
    plant = linear_plant(np.array([[0.2, 1.0], [-1.0, -0.5]]), np.array([[1.0, 0.3], [0.0, 1.0]]),
                         E=np.zeros((2, 2)), x0=[0.1, -0.2])  # fmt: skip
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
        t = k * dt  # parameters held over the step from its start, as the simulator does
        k1 = f(t, z)
        k2 = f(t, z + 0.5 * dt * k1)
        k3 = f(t, z + 0.5 * dt * k2)
        k4 = f(t, z + dt * k3)
        z = z + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    got = np.r_[ds.x[0, -1].values, ds.x_m[0, -1].values, ds.e_delta[0, -1].values,
                ds.theta[0, -1].values.ravel(), ds.lambda_hat[0, -1].values]  # fmt: skip
    assert np.abs(got - z).max() < 1e-11 * max(1.0, np.abs(z).max())
    assert np.abs(z[4:14] - law.gains.Theta0.ravel()).max() > 1e-3  # Theta did adapt


def test_kernel_cache_falls_back_when_its_folder_cannot_be_made(tmp_path, monkeypatch):
    """An unusable $VADAPT_KERNEL_CACHE (here a path below a file) must not stop a simulation."""
    from vadapt import codegen

    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("VADAPT_KERNEL_CACHE", str(blocker / "kernels"))
    folder = codegen.cache_dir()
    assert folder.is_dir() and blocker not in folder.parents
    monkeypatch.setenv("VADAPT_KERNEL_CACHE", str(tmp_path / "kc"))
    assert codegen.cache_dir() == tmp_path / "kc"


def test_wide_kernel_sets_its_llvm_attributes():
    """The attributes go in through llvmlite's internals: a llvmlite upgrade that drops them would
    only show as a slower simulator (without ``noalias`` on the arrays' data the AVX-512 step,
    which reads its gains inside the lane loop, is not vectorised at all), so check the IR of a
    function that calls the intrinsic."""
    import re

    import numba

    from vadapt import codegen

    @numba.njit
    def twice(x, out):
        codegen.wide_kernel(512)
        out[0] = 2.0 * x[0]

    out = np.zeros(1)
    twice(np.array([1.5]), out)
    assert out[0] == 3.0
    ir = next(iter(twice.inspect_llvm().values()))
    assert "alignstack=64" in ir and '"prefer-vector-width"="512"' in ir and "noinline" in ir
    for name in ("x", "out"):  # numba passes an array's data as argument 4 of its members
        assert re.search(rf'noalias[^%]*%"?arg\.{name}\.4\b', ir), f"no noalias on the data of {name}"


def test_unmarked_arrays_fall_back_to_gains_read_once(monkeypatch, tmp_path, caplog):
    """If numba names an array's members otherwise (simulated: a pattern that matches nothing),
    ``noalias`` cannot be set: the probe says so in one warning and the step reads each gain once,
    before the lane loop, even on a CPU whose arithmetic takes broadcast operands (with per-use
    gains and no ``noalias`` LLVM would not vectorise the step). The answer is kept per version."""
    import re

    from vadapt import codegen
    from vadapt.sim import kernel

    def gains_read_before_the_loop() -> list[str]:
        source, _ = kernel.step_source(_loop(True), lanes=8)
        return [line for line in source.splitlines() if re.fullmatch(r"\s*p_\d+ = par\[\d+\]", line)]

    wide = codegen.VectorTarget("probe", "AVX-512", 512, 8, broadcast_operands=True)
    monkeypatch.setattr(kernel, "vector_target", lambda: wide)
    monkeypatch.setenv("VADAPT_KERNEL_CACHE", str(tmp_path / "kc"))
    codegen.array_noalias_works.cache_clear()
    try:
        assert codegen.array_noalias_works()  # this numba: gains read where used
        assert gains_read_before_the_loop() == []
        monkeypatch.setenv("VADAPT_KERNEL_CACHE", str(tmp_path / "other"))
        monkeypatch.setattr(codegen, "_ARRAY_DATA", re.compile(r"no such argument"))
        codegen.array_noalias_works.cache_clear()
        with caplog.at_level("WARNING", logger="vadapt"):
            assert not codegen.array_noalias_works()
        assert len([r for r in caplog.records if "noalias" in r.getMessage()]) == 1
        assert [p.read_text() for p in (tmp_path / "other").glob(".noalias-*")] == ["0"]
        assert gains_read_before_the_loop(), "the gains are not read into scalars before the lane loop"
    finally:
        codegen.array_noalias_works.cache_clear()


def test_a_probe_answer_half_written_is_probed_again(monkeypatch, tmp_path):
    """A probe's answer file read empty (another process writing it) is no answer: the probe runs
    again, rather than taking it for "no" and compiling another kernel source than the others."""
    from vadapt import codegen

    monkeypatch.setenv("VADAPT_KERNEL_CACHE", str(tmp_path))
    calls = []
    marker = tmp_path / ".check-numba-{}-llvmlite-{}".format(__import__("numba").__version__,
                                                            __import__("llvmlite").__version__)  # fmt: skip
    marker.write_text("")
    assert codegen.probed("check", lambda: calls.append(1) or True, "refused") is True
    assert calls == [1] and marker.read_text() == "1"
    assert codegen.probed("check", lambda: calls.append(1) or False, "refused") is True  # answered: not again
    assert calls == [1] and sorted(p.name for p in tmp_path.iterdir()) == [marker.name]  # no temporary left


def test_refused_width_attribute_gives_a_working_kernel(monkeypatch, caplog):
    """If llvmlite refuses the attribute (simulated: one LLVM cannot parse), the kernel compiles
    without it, with one warning, and computes the same."""
    import numba

    from vadapt import codegen

    monkeypatch.setattr(codegen, "_width_attribute", lambda width: f'"prefer-vector-width={width}')
    codegen._width_attribute_works.cache_clear()
    try:
        with caplog.at_level("WARNING", logger="vadapt"):
            assert not codegen._width_attribute_works()

            @numba.njit
            def thrice(x):
                codegen.wide_kernel(256)
                return 3.0 * x

            assert thrice(1.5) == 4.5
        ir = next(iter(thrice.inspect_llvm().values()))
        assert "alignstack=64" in ir and "prefer-vector-width" not in ir
        assert len([r for r in caplog.records if "vector-width" in r.getMessage()]) == 1
    finally:
        codegen._width_attribute_works.cache_clear()


def test_vector_target_follows_the_cpu_named_to_numba():
    """NUMBA_CPU_NAME=haswell means AVX2 code even on an AVX-512 host (numba alone would keep the
    host's AVX-512 features); the lanes and width come from the target."""
    import platform
    import subprocess
    import sys

    if platform.machine().lower() not in ("x86_64", "amd64"):
        pytest.skip("x86 CPU names")
    code = ("import os; from vadapt.codegen import vector_target; t = vector_target(); "
            "print(t.isa, t.width, '+avx512f' in os.environ.get('NUMBA_CPU_FEATURES', ''))")  # fmt: skip
    env = {k: v for k, v in __import__("os").environ.items() if not k.startswith("NUMBA_CPU")}
    out = subprocess.run([sys.executable, "-c", code], env=env | {"NUMBA_CPU_NAME": "haswell"},
                         capture_output=True, text=True, check=True).stdout.split()  # fmt: skip
    assert out == ["AVX2", "256", "False"]


def test_kernel_memo_is_keyed_on_what_the_generator_reads():
    """An equal loop (another object) reuses the generated kernel; a changed gain value gets its
    own packed parameters; a changed sparsity pattern its own source."""
    from vadapt.sim import kernel

    fn1, par1 = kernel.compile_batch(_loop(True))
    fn2, par2 = kernel.compile_batch(_loop(True))
    assert fn1 is fn2 and np.array_equal(par1, par2)
    _, par3 = kernel.compile_batch(_loop(True, Gamma=(5.0, 5.0, 7.0, 1.0)))
    assert not np.array_equal(par1, par3) and 7.0 in par3
    fn4, _ = kernel.compile_batch(_loop(True, K_x=((0.3, 0.0),)))
    assert fn4 is not fn1
    # and the results follow the values: the memo never hands one loop's gains to another
    a = simulate(_loop(True), Constant(0.3), t_final=2.0, dt=0.01, save="metrics")
    b = simulate(_loop(True, Gamma=(5.0, 5.0, 7.0, 1.0)), Constant(0.3), t_final=2.0, dt=0.01, save="metrics")
    assert float(a.error_rms[0]) != float(b.error_rms[0])
    # each other input of the key (the plant's B and E, the lanes, the pattern of A) gets what a
    # fresh generation gives, and not the first loop's kernel
    base = _loop(True)
    variants = [
        (closed_loop(linear_plant(A, 2.0 * B, Lambda=0.8, f=0.05), base.law), 8, None),
        (closed_loop(linear_plant(A, B, Lambda=0.8, f=0.05, E=[[0.0], [0.5]]), base.law), 8, None),
        (base, 1, None),
        (base, 8, np.array([[True, False], [True, True]])),
    ]
    for loop, lanes, pattern in variants:
        got = kernel.compile_batch(loop, lanes, pattern)
        assert got[0] is not fn1 or not np.array_equal(got[1], par1)
        memo = dict(kernel._SOURCES)
        kernel._SOURCES.clear()
        try:
            fresh = kernel.compile_batch(loop, lanes, pattern)
        finally:
            kernel._SOURCES.clear()
            kernel._SOURCES.update(memo)
        assert got[0] is fresh[0] and np.array_equal(got[1], fresh[1])


def test_scheduled_statements_compute_what_the_source_order_computes():
    """codegen.schedule reorders the step's statements (for fewer spills; the benchmark measures
    it): run in plain Python (no contraction into fused multiply-adds), the chapter-5 step must
    give bitwise the same buffer in either order; and a body that reassigns a name and reads a
    cell after storing it keeps its meaning (values worked out by hand)."""
    import re

    from vadapt import codegen
    from vadapt.benchmark import cases
    from vadapt.control.saturation import clip, ellipse_scale, rate_limit
    from vadapt.sim import kernel

    body = ["a = buf[0 + b]", "c = buf[0 + b]*2.0", "buf[0 + b] = 5.0", "acc = a", "f = acc*10.0",
            "acc = acc + c", "buf[8 + b] = f + acc", "buf[16 + b] = buf[0 + b] + acc"]  # fmt: skip
    env = {"buf": [3.0] * 24, "b": 0}
    exec("\n".join(codegen.schedule(body)), env)
    assert env["buf"][0:17:8] == [5.0, 39.0, 14.0]  # a = 3, c = 6, f = 30, acc = 9

    loop, _ = cases(1)
    orders = {}
    for name, fn in (("source", lambda lines: lines), ("scheduled", codegen.schedule)):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(kernel, "schedule", fn)
            src, pk = kernel.step_source(loop, lanes=2)
        lines = src.split("\n")
        start = lines.index("def step(buf, par, h):")  # the step's body, less its LLVM attributes
        body_ = [t[4:] for t in lines[start + 1 :] if t.startswith("    ") and "wide_kernel" not in t]
        orders[name] = (body_, pk.values)
    (src_body, par), (sched_body, par2) = orders["source"], orders["scheduled"]
    assert src_body != sched_body and len(src_body) == len(sched_body)
    n_rows = 2 + max(int(k) for t in src_body for k in re.findall(r"buf\[(\d+) \+ b\]", t))  # 2 lanes
    buf0 = np.random.default_rng(5).uniform(-0.5, 0.5, n_rows)
    out = []
    for body_, par_ in ((src_body, par), (sched_body, par2)):
        env = {"buf": buf0.copy(), "par": par_, "h": 0.01, "np": np}
        env |= {f.__name__: f.py_func for f in (clip, ellipse_scale, rate_limit)}
        exec(compile("\n".join(body_), "step", "exec"), env)
        out.append(env["buf"])
    assert np.array_equal(out[0], out[1]) and not np.array_equal(out[0], buf0)


@pytest.mark.parametrize("sat_kind", ["rectangular", "elliptical"])
def test_report_writes_the_inputs_the_step_computes(sat_kind, tmp_path, monkeypatch):
    """rk4_batch reads u_c and u at a step's start (its samples, a lane's end) from the rows that
    the module's report(buf, par) writes before that step, from the state and the law's first
    stage: compiled, they are bitwise the u_c and u of the step itself (here a step given the
    stores back, in the same module), and the step leaves every other row as that step does."""
    import re

    from vadapt import codegen
    from vadapt.sim import kernel

    monkeypatch.setenv("VADAPT_KERNEL_CACHE", str(tmp_path))
    g = adaptive_gains(B_s=np.array([[0.0, 0.3], [1.0, 0.5]]), n_commands=2, Q=[1.0, 2.0],
                       Gamma=[5.0, 5.0, 5.0, 3.0, 1.0])  # fmt: skip
    law = adaptive_law(ReferenceModel(A_M, np.array([[0.0, 0.0], [4.0, 1.0]])), g,
                       NominalGains(np.array([[0.3, -0.2], [0.1, 0.7]]), [[0.4, 0.0], [0.2, -0.3]]),
                       saturation(sat_kind, 2, u_max=[0.05, 0.08]))  # fmt: skip
    plant = linear_plant(A, np.array([[0.0, 0.3], [1.0, 0.5]]), Lambda=[0.8, 0.6], E=np.zeros((2, 2)), x0=[0.1, -0.2])
    loop = closed_loop(plant, law)
    source, pk = kernel.step_source(loop, lanes=8)
    rows = kernel.out_rows(2)
    N = loop.layout.size
    stores = [f"        buf[{(N + rows[k] + i) * 8} + b] = {name}1_{i}" for k, name in (("uc", "uc"), ("u", "u"))
              for i in range(2)]  # fmt: skip
    with_stores = source.replace("def step(buf, par, h):", "def stored(buf, par, h):") + "\n".join(stores) + "\n"
    report = codegen.compile_source("test", source, entry="report").dispatcher  # compiled on import
    step = codegen.compile_source("test", source, entry="step").dispatcher
    stored = codegen.compile_source("test", with_stores, entry="stored").dispatcher
    n_rows = 8 + max(int(k) for k in re.findall(r"buf\[(\d+) \+ b\]", source))
    buf0 = np.random.default_rng(3).uniform(-0.5, 0.5, n_rows)
    ours, theirs, par = buf0.copy(), buf0.copy(), np.array(pk.values)
    report(ours, par)
    step(ours, par, 0.01)
    stored(theirs, par, 0.01)
    assert np.array_equal(ours, theirs)
    u = ours[(N + rows["u"]) * 8 : (N + rows["u"] + 2) * 8]
    assert not np.array_equal(u, buf0[(N + rows["u"]) * 8 : (N + rows["u"] + 2) * 8]) and np.abs(u).max() <= 0.08


def _horizon_batch():
    """Scenarios of one law with their own horizons: off-grid failures, saturation, a command
    switch at an end, a failure at an end, metrics that start after an end, a divergence."""
    loop = _loop(True, sat=saturation("rectangular", 1, u_max=0.5))
    fails = [[ParameterChange(t, Lambda=np.array([lam]), f=np.array([0.02]))]
             for t, lam in ((0.733, 0.5), (1.2049, 0.8), (2.5, 0.3), (1.0, 0.6), (3.0, 0.4), (0.2, 0.7),
                            (4.0, 0.5), (0.9, 0.9), (1.5, 0.6))]  # fmt: skip
    fails.append([ParameterChange(0.5, A=2.0 * np.eye(2))])  # unstable, beyond what u can hold
    cmds = [SquareWave(1.2, 1.0, seed=s) for s in range(10)]
    cmds[7] = Step(1.002, 0.8, initial=0.2)  # within half a step after its end: not taken at its last sample
    t_final = [6.0, 2.5, 3.7, 0.05, 6.0, 5.555, 4.0, 1.0, 0.835, 4.2]
    return loop, cmds, fails, t_final


@pytest.mark.parametrize("lanes", [8, 1])
def test_horizon_per_scenario_equals_each_run_alone(lanes):
    """One batch to the longest horizon, each scenario ending at its own: bitwise its run alone
    (samples, metrics, divergence), NaN samples after its end, and its state and inputs at its
    own end (x_end, ...) bitwise the last sample of its run alone saved at every step, also where
    the end is not a saved sample (save_every = 7) and with metrics only."""
    loop, cmds, fails, t_final = _horizon_batch()
    every = 7
    ds = simulate(loop, cmds, fails, t_final=t_final, dt=0.005, save_every=every, divergence_bound=5.0, lanes=lanes)
    met = simulate(loop, cmds, fails, t_final=t_final, dt=0.005, save="metrics", divergence_bound=5.0, lanes=lanes)
    assert float(ds.time[-1]) == pytest.approx(5.985) and ds.attrs["t_final_s"] == pytest.approx(6.0)
    assert ds.diverged.values.tolist() == [0] * 9 + [1] and ds.t_final.attrs["units"] == "s"
    for i, t in enumerate(t_final):
        one = simulate(loop, cmds[i], fails[i], t_final=t, dt=0.005, save_every=every, divergence_bound=5.0)
        exact = simulate(loop, cmds[i], fails[i], t_final=t, dt=0.005, divergence_bound=5.0)
        T = one.time.size
        assert float(ds.t_final[i]) == float(one.attrs["t_final_s"])
        for v in ("x", "x_m", "e_delta", "theta", "lambda_hat", "u", "u_c", "r"):
            np.testing.assert_array_equal(ds[v][i, :T].values, one[v][0].values, err_msg=f"{v} {i}")
            assert np.isnan(ds[v][i, T:].values).all(), (v, i)
        for v in ("error_rms", "error_max", "error_final", "saturated_fraction", "diverged", "t_diverged",
                  "metrics_from"):  # fmt: skip
            np.testing.assert_array_equal(ds[v][i].values, one[v][0].values, err_msg=f"{v} {i}")
            np.testing.assert_array_equal(met[v][i].values, one[v][0].values, err_msg=f"{v} {i}")
        for v in ("x", "x_m", "e_delta", "theta", "lambda_hat", "u", "u_c"):
            want = exact[v][0, -1].values if i < 9 else np.full(exact[v][0, -1].shape, np.nan)
            np.testing.assert_array_equal(ds[f"{v}_end"][i].values, want, err_msg=f"{v}_end {i}")
            np.testing.assert_array_equal(met[f"{v}_end"][i].values, want, err_msg=f"{v}_end {i}")
    assert np.isnan(ds.error_rms[3]) and float(ds.saturated_fraction[:9].max()) > 0.05  # metrics after its end


def test_a_batch_kernel_is_not_pickled_and_entries_take_their_own_types_only(sp):
    """A BatchKernel holds addresses of machine code in its process: pickling it (to another
    process, where they point nowhere) is refused. call_entry passes only the entries' own types:
    a float32 or strided array would be read through the pointer as contiguous float64."""
    import pickle

    import numba
    from numba.core.errors import TypingError

    from vadapt.sim import kernel

    fn, _ = kernel.compile_batch(sp.loop, lanes=1)
    with pytest.raises(TypeError, match="call compile_batch in the process that runs it"):
        pickle.dumps(fn)

    @numba.njit(kernel.STEP_SIGNATURE)
    def step(buf, par, h):
        buf[0] = buf[0] * par[0] + h

    @numba.njit
    def call(buf, par, entries):
        kernel.call_entry(entries[0], buf, par, 0.5)

    at = kernel.entry_addresses([step])
    buf = np.ones(1)
    call(buf, np.array([3.0]), at)
    assert buf[0] == 3.5
    for par in (np.array([3.0], dtype=np.float32), np.array([3.0, 0.0, 1.0, 0.0])[::2]):
        with pytest.raises(TypingError, match="float64 and 1-d C-contiguous float64 arrays only"):
            call(buf, par, at)


def test_entry_pointer_probe_says_once_when_numba_refuses(monkeypatch, tmp_path, caplog):
    """kernel.entry_pointers_work calls a throw-away function through its address: true with this
    numba (the answer kept in the cache folder); where numba's internals changed (simulated: the
    compiled entry's address cannot be found) false, with one warning line and no error."""
    from vadapt.sim import kernel

    monkeypatch.setenv("VADAPT_KERNEL_CACHE", str(tmp_path / "kc"))
    kernel.entry_pointers_work.cache_clear()
    try:
        assert kernel.entry_pointers_work()
        assert [p.read_text() for p in (tmp_path / "kc").glob(".entry-pointers-*")] == ["1"]
        monkeypatch.setenv("VADAPT_KERNEL_CACHE", str(tmp_path / "other"))

        def moved(functions):
            raise AttributeError("'CompileResult' object has no attribute 'library'")

        monkeypatch.setattr(kernel, "entry_addresses", moved)
        kernel.entry_pointers_work.cache_clear()
        with caplog.at_level("WARNING", logger="vadapt"):
            assert not kernel.entry_pointers_work()
        assert len([r for r in caplog.records if "through their addresses" in r.getMessage()]) == 1
        assert list((tmp_path / "other").glob(".entry-pointers-*")) == []  # raised: the next process probes again
    finally:
        kernel.entry_pointers_work.cache_clear()


_FALLBACK = """
import sys
sys.path.insert(0, sys.argv[1])
import numpy as np
from test_simulator import _horizon_batch, simulate
from vadapt.sim import kernel

loop, cmds, fails, t_final = _horizon_batch()


def run():
    return simulate(loop, cmds, fails, t_final=t_final, dt=0.005, save_every=3, divergence_bound=5.0)


shared = run()
kernel._SOURCES.clear()
kernel.entry_pointers_work = lambda: False  # as where numba refuses
own = run()
((fn, _),) = kernel._SOURCES.values()
assert fn.step is None and fn.driver is not kernel._shared_driver()
assert "prange" in fn.driver.dispatcher.py_func.__code__.co_names  # the driver, in the module
assert int(shared.diverged.sum()) == 1 and float(shared.saturated_fraction.max()) > 0.05
for v in shared.data_vars:
    np.testing.assert_array_equal(own[v].values, shared[v].values, err_msg=v)
print("ok")
"""


def test_a_driver_compiled_in_each_module_computes_what_the_shared_driver_does():
    """One driver, compiled once, calls each generated module's step through its address; where
    numba would not allow that (kernel.entry_pointers_work() false), the same driver source is
    compiled inside each module, calling its step directly. Both give bitwise the same outputs:
    horizons per scenario, failures, saturation counts, a divergence, samples every 3 steps. (In a
    process of its own: the two modules compile the same step source twice, which in a long
    test process was once seen to give other fused multiply-adds; docs/performance.md.)"""
    import subprocess
    import sys
    from pathlib import Path

    out = subprocess.run([sys.executable, "-c", _FALLBACK, str(Path(__file__).parent)], capture_output=True,
                         text=True, timeout=900)  # fmt: skip
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-3000:]


def test_horizon_per_scenario_is_checked():
    loop, cmds, fails, _ = _horizon_batch()
    with pytest.raises(ModelError, match="t_final has 3 horizons for a batch of 10; give 1 or 10"):
        simulate(loop, cmds, fails, t_final=[1.0, 2.0, 3.0], dt=0.01)
    with pytest.raises(ModelError, match=r"t_final = -1.0 s must be a positive time"):
        simulate(loop, cmds[:2], fails[:2], t_final=[1.0, -1.0], dt=0.01)
    with pytest.raises(ModelError, match="t_final = nan s must be a positive time"):
        simulate(loop, cmds[:2], fails[:2], t_final=[np.nan, 1.0], dt=0.01)
    with pytest.raises(ModelError, match=r"t_final = 0.004 s is shorter than one step \(dt = 0.01 s\)"):
        simulate(loop, cmds[:2], fails[:2], t_final=[1.0, 0.004], dt=0.01)
    with pytest.raises(ModelError, match=r"t_final has shape \(2, 1\)"):
        simulate(loop, cmds[:2], fails[:2], t_final=[[1.0], [2.0]], dt=0.01)
    with pytest.raises(ModelError, match="must be a time"):
        simulate(loop, cmds[:2], fails[:2], t_final="long", dt=0.01)
    ds = simulate(loop, cmds[0], fails[0], t_final=[1.0, 2.004], dt=0.01)  # rounded, as one horizon is; broadcast
    assert ds.t_final.values.tolist() == [1.0, 2.0] and ds.time.size == 201
    assert "x_end" not in simulate(loop, cmds[0], fails[0], t_final=1.0, dt=0.01)


THREADED = """
import json, threading, numba, numpy as np, vadapt as va
sc = va.load_scenario(va.example("short_period_severe"))
amps = [0.05, 0.1, 0.15, 0.2]
def run(a):
    ds = va.simulate([sc.loop] * 8, va.Step(a, 0.1), sc.failures, t_final=5.0, dt=sc.dt, save="metrics")
    return ds.error_rms.values
got = {}
def worker(i):
    for _ in range(3):
        got[i] = run(amps[i])
threads = [threading.Thread(target=worker, args=(i,)) for i in range(4)]
[t.start() for t in threads]
[t.join() for t in threads]
same = all(np.array_equal(got[i], run(amps[i])) for i in range(4))
print(json.dumps({"layer": numba.threading_layer(), "same": same, "runs": len(got)}))
"""


def test_simulate_from_several_threads_on_a_layer_that_is_not_thread_safe():
    """numba's workqueue layer aborted the process ("Concurrent access") when two Python threads ran
    simulate at once: the calls into the parallel kernel are serialised there, and each thread gets
    the numbers of a serial run, bitwise. The omp layer (the default) is thread safe: no lock."""
    import json
    import os
    import subprocess
    import sys

    import numba

    env = os.environ | {"NUMBA_THREADING_LAYER": "workqueue", "NUMBA_NUM_THREADS": "2"}
    res = subprocess.run([sys.executable, "-c", THREADED], env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert json.loads(res.stdout.splitlines()[-1]) == {"layer": "workqueue", "same": True, "runs": 4}
    from vadapt.sim.simulate import _SERIAL, parallel_guard

    simulate(_loop(False), Constant(0.1), t_final=0.1, dt=0.01)  # the layer is chosen by the first call
    layer = numba.threading_layer()
    assert (parallel_guard() is _SERIAL) == (layer == "workqueue"), layer


# Theta overflows in these runs (A = a I after the failure at 0.5 s, u held by a magnitude limit, so
# x and u stay finite and only the finiteness check sees it) at the end of step 17983, 17856 and
# 18015 of a single run: the last step of a window of 64 steps, the first, and one inside (the test
# below checks that this is where the windows of the deferred check fall)
_OVERFLOW_A = (2.0036, 2.018, 2.0)


def _window_loop(kind: str):
    if kind == "magnitude limit":
        return _loop(True, sat=saturation("rectangular", 1, u_max=0.5))
    from vadapt.models.gains import modification

    g = adaptive_gains(B_s=B, n_commands=1, Q=[1.0, 2.0], Gamma=[5.0, 5.0, 5.0, 1.0],
                       modification=modification("sigma", m=1, sigma=0.01))  # fmt: skip
    sat = saturation("rectangular", 1, u_max=0.5, rate_max=[2.0], rate_bandwidth=50.0)
    law = adaptive_law(ReferenceModel(A_M, B_M), g, NominalGains(np.array([[0.3, -0.2]]), [[0.4]]), sat)
    return closed_loop(linear_plant(A, B, Lambda=0.8, f=0.05, x0=[0.1, -0.2]), law)


@pytest.mark.parametrize("kind, lanes", [("magnitude limit", 8), ("magnitude limit", 1), ("rate limit, sigma", 8)])
def test_deferred_finiteness_check_equals_a_check_after_every_step(kind, lanes, monkeypatch):
    """The driver checks the finiteness of the state once per window of kernel.WINDOW steps and
    runs a window again, step by step, when that check or the bound fails: every output is
    bitwise what a check after every step gives (WINDOW = 1). Divergence by an overflowed Theta
    that a magnitude limit hides from u and x, and by |x| over the bound, at steps inside
    windows and at their ends; failures, horizons per scenario (some end before diverging),
    input delays of 0-4 steps, samples every 3 steps; a modified law (sigma: Theta's stages
    formed explicitly) with a rate-limited actuator."""
    from vadapt.sim import kernel

    loop = _window_loop(kind)
    a = [*_OVERFLOW_A, 2.01, 2.02, 2.03, 2.04, 2.05, 2.06, 2.07]
    fails = [[ParameterChange(0.5 + 0.0137 * i, A=v * np.eye(2))] for i, v in enumerate(a)]
    n = len(a)
    t_final = [200.0, 200.0, 180.1, 150.0, 200.0, 175.8, 200.0, 100.0, 200.0, 173.0]
    kw = dict(t_final=t_final, dt=0.01, save_every=3, input_delay=[0.01 * (i % 5) for i in range(n)], lanes=lanes)

    def runs():
        return [
            simulate([loop] * n, [Constant(0.1)] * n, fails, divergence_bound=bound, **kw) for bound in (1e300, 50.0)
        ]

    deferred = runs()
    memo = dict(kernel._SOURCES)
    kernel._SOURCES.clear()
    try:
        monkeypatch.setattr(kernel, "WINDOW", 1)
        each_step = runs()
    finally:
        kernel._SOURCES.clear()
        kernel._SOURCES.update(memo)
    assert 0 < int(deferred[0].diverged.sum()) < n and int(deferred[1].diverged.sum()) == n
    for d, e in zip(deferred, each_step, strict=True):
        for v in d.data_vars:
            np.testing.assert_array_equal(d[v].values, e[v].values, err_msg=f"{kind}, {lanes} lanes: {v}")


def test_overflow_ends_the_lane_at_the_step_that_overflowed_anywhere_in_a_window():
    """A Theta that overflows (u and x finite) ends the run at the step that made it: at the last
    step of a window of the deferred check, at its first, and inside one. Checked step by step:
    that step alone, run from the saved state before it, gives a non-finite state (diverged at
    dt), and the step before it gives that saved state, bitwise and finite. The same in a batch
    (the 8-lane kernel, whose windows start where an earlier lane's divergence left them)."""
    from vadapt.sim import kernel

    loop = _window_loop("magnitude limit")
    lay = loop.layout
    dt, steps = 0.01, set()
    t_div = []
    for a in _OVERFLOW_A:
        ds = simulate(loop, Constant(0.1), [ParameterChange(0.5, A=a * np.eye(2))], t_final=200.0, dt=dt,
                      divergence_bound=1e300)  # fmt: skip
        t_div.append(float(ds.t_diverged[0]))
        k = round(t_div[-1] / dt) - 1  # the step whose new state is not finite
        steps.add(k % kernel.WINDOW)
        failed = closed_loop(linear_plant(a * np.eye(2), B, Lambda=0.8, f=0.05), loop.law)

        def state(i, ds=ds):
            y = np.empty(lay.size)
            for name in ("x", "x_m", "e_delta", "theta", "lambda_hat"):
                y[getattr(lay, name)] = ds[name][0, i].values.ravel()
            return y

        assert np.isfinite(ds.x[0, k]).all() and np.abs(ds.theta[0, k].values).max() > 1e300
        assert np.isnan(ds.theta[0, k + 1]).all()
        one = [simulate(failed, Constant(0.1), t_final=dt, dt=dt, y0=state(i), divergence_bound=1e300)
               for i in (k - 1, k)]  # fmt: skip
        assert one[0].diverged.values.tolist() == [0] and one[1].diverged.values.tolist() == [1]
        assert float(one[1].t_diverged[0]) == pytest.approx(dt)
        for name in ("x", "x_m", "e_delta", "theta", "lambda_hat"):
            np.testing.assert_array_equal(one[0][name][0, 1].values, ds[name][0, k].values)
    assert steps == {kernel.WINDOW - 1, 0, 31}  # where the windows fall: the end, the start, inside
    fails = [[ParameterChange(0.5, A=a * np.eye(2))] for a in _OVERFLOW_A]
    batch = simulate(
        [loop] * 3, [Constant(0.1)] * 3, fails, t_final=200.0, dt=dt, save="metrics", divergence_bound=1e300
    )
    np.testing.assert_array_equal(batch.t_diverged.values, t_div)


def test_save_every_longer_than_the_horizon_is_refused():
    """save_every over a horizon's steps saved t = 0 only, silently: refused in one line naming the
    horizon in steps (with a horizon per scenario, the shortest's scenario). save_every equal to the
    steps saves t = 0 and the end (2 samples); metrics only save nothing, so any save_every runs."""
    loop = _loop(True)
    with pytest.raises(ModelError, match=r"save_every = 101 steps \(1.01 s\) is longer than the horizon t_final = "
                                         r"1 s \(100 steps of dt = 0.01 s\): only t = 0 would be saved"):  # fmt: skip
        simulate(loop, Constant(0.1), t_final=1.0, dt=0.01, save_every=101)
    with pytest.raises(ModelError, match=r"t_final = 0.5 s of scenario 1 \(50 steps"):
        simulate([loop] * 3, Constant(0.1), t_final=[1.0, 0.5, 2.0], dt=0.01, save_every=60)
    ds = simulate(loop, Constant(0.1), t_final=1.0, dt=0.01, save_every=100)
    assert ds.time.values.tolist() == [0.0, 1.0]
    simulate(loop, Constant(0.1), t_final=1.0, dt=0.01, save_every=1000, save="metrics")
    for save in ("full", "metrics"):  # below one step: refused whatever is saved
        with pytest.raises(ModelError, match=r"save_every = 0 must be a whole number of steps >= 1"):
            simulate(loop, Constant(0.1), t_final=1.0, dt=0.01, save_every=0, save=save)
