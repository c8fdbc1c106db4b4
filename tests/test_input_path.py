"""The input path of the simulator (input gain, exact input delay) and its swappable solver,
against closed forms: the method of steps for a delayed scalar loop, the matrix exponential."""

from __future__ import annotations

import math
from types import MappingProxyType

import numpy as np
import pytest
from scipy.linalg import expm
from typer.testing import CliRunner

from vadapt.cli import app
from vadapt.control.commands import Constant
from vadapt.control.law import adaptive_law
from vadapt.errors import ModelError
from vadapt.models.gains import NominalGains, adaptive_gains
from vadapt.models.plant import ReferenceModel, linear_plant
from vadapt.scenario import load_scenario
from vadapt.sim.closed_loop import closed_loop
from vadapt.sim.simulate import simulate
from vadapt.sim.solver import get_solver

A_S, B_S, K_S = -0.5, 2.0, -1.5  # x' = a x + b g u(t - tau), u = k x


def _scalar_loop(x0: float = 1.0, adaptive: bool = False):
    ref = ReferenceModel([[-2.0]], [[2.0]])
    gains = adaptive_gains(B_s=[[1.0]], n_commands=1, Q=1.0, adaptive=adaptive)
    law = adaptive_law(ref, gains, NominalGains([[K_S]], [[0.0]]))
    return closed_loop(linear_plant([[A_S]], [[B_S]], x0=[x0]), law)


def _method_of_steps(t: float, tau: float, c: float, x0: float = 1.0) -> float:
    """``x' = a x + c x(t - tau)``, ``x(t) = x0`` at 0 and the delayed term 0 before ``t = tau``:
    ``x(t) = x0 sum_j c^j (t - j tau)^j / j! e^{a (t - j tau)}`` over ``j tau <= t`` (the method
    of steps, one interval of length ``tau`` per term)."""
    return x0 * sum(c**j * (t - j * tau) ** j / math.factorial(j) * math.exp(A_S * (t - j * tau))
                    for j in range(int(t // tau + 1e-9) + 1))  # fmt: skip


def test_delay_matches_method_of_steps_at_fourth_order_in_one_batch():
    """A batch of three delays (and one undelayed lane) in one run; the error falls 16x per halving."""
    loop, g = _scalar_loop(), 0.8
    taus = [0.3, 0.5, 1.0, 0.0]
    errs = []
    for dt in (0.02, 0.01):
        ds = simulate(loop, Constant(0.0), t_final=4.0, dt=dt, input_delay=taus, input_gain=g)
        assert ds.sizes["scenario"] == 4 and ds.input_delay.attrs["units"] == "s"
        t = ds.time.values
        err = []
        for i, tau in enumerate(taus[:3]):
            exact = np.array([_method_of_steps(tk, tau, B_S * g * K_S) for tk in t])
            err.append(np.abs(ds.x[i, :, 0].values - exact).max())
        errs.append(np.array(err))
        no_delay = np.exp((A_S + B_S * g * K_S) * t)  # the undelayed lane, exactly
        np.testing.assert_allclose(ds.x[3, :, 0].values, no_delay, atol=1e-6)
    assert np.all(errs[1] < 1e-8)
    np.testing.assert_array_less(12.0, errs[0] / errs[1])  # fourth order: 16


def test_undelayed_lane_of_a_delayed_kernel_equals_the_undelayed_kernel():
    loop = _scalar_loop(adaptive=True)
    plain = simulate(loop, Constant(0.2), t_final=3.0, dt=0.01)
    mixed = simulate(loop, Constant(0.2), t_final=3.0, dt=0.01, input_delay=[0.0, 0.2])
    np.testing.assert_array_equal(mixed.x[0].values, plain.x[0].values)
    np.testing.assert_array_equal(mixed.theta[0].values, plain.theta[0].values)
    assert np.abs(mixed.x[1].values - plain.x[0].values).max() > 1e-3


def test_held_input_before_the_delay():
    """``u = u0`` before ``t = tau``: ``x' = a x + b u0`` there, exactly."""
    loop, tau, u0 = _scalar_loop(x0=0.0), 0.5, 0.3
    ds = simulate(loop, Constant(0.0), t_final=tau, dt=0.01, input_delay=tau, input_hold=u0)
    t = ds.time.values
    np.testing.assert_allclose(ds.x[0, :, 0].values, B_S * u0 / A_S * (np.exp(A_S * t) - 1.0), atol=1e-10)


def test_input_gain_per_input_against_matrix_exponential():
    """Two inputs, gains (0.5, 2): ``x' = (A + B diag(g) K) x``."""
    A = np.array([[-0.5, 1.0], [-2.0, -0.3]])
    B = np.array([[1.0, 0.0], [0.3, 1.5]])
    K = np.array([[-0.4, 0.1], [0.2, -0.6]])
    ref = ReferenceModel(A + B @ K, np.zeros((2, 1)))
    law = adaptive_law(ref, adaptive_gains(B_s=B, n_commands=1, Q=1.0, adaptive=False), NominalGains(K, [[0.0], [0.0]]))
    loop = closed_loop(linear_plant(A, B, x0=[0.1, -0.2]), law)
    g = np.array([0.5, 2.0])
    ds = simulate(loop, Constant(0.0), t_final=2.0, dt=0.01, input_gain=g)
    exact = expm((A + B @ np.diag(g) @ K) * 2.0) @ np.array([0.1, -0.2])
    np.testing.assert_allclose(ds.x[0, -1].values, exact, atol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [({"input_delay": -0.1}, ">= 0 s"), ({"input_delay": 0.0123}, "nearest are 0.01 s (2 steps) and 0.015 s"),
     ({"input_gain": [1.0, 2.0]}, "input_gain has shape (2,)"), ({"solver": "dopri5"}, "solver 'dopri5' is unknown"),
     ({"solver": object()}, "tableau")],
)  # fmt: skip
def test_bad_input_path_is_one_line_error(kwargs, words):
    with pytest.raises(ModelError) as err:
        simulate(_scalar_loop(), Constant(0.0), t_final=1.0, dt=0.005, **kwargs)
    assert words in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(("line", "words"), [("input_delay_s = -0.1", "negative"),
                                             ("input_delay_s = 0.0123", "nearest are 0.01 s"),
                                             ("input_gain = 0.0", "must be > 0")])  # fmt: skip
def test_scenario_input_path_keys(tmp_path, line, words):
    from vadapt.scenario import example

    text = example("short_period_severe").read_text()
    text = text.replace('model = "short_period"', f'model = "short_period"\n{line}')
    path = tmp_path / "s.toml"
    path.write_text(text)
    res = CliRunner().invoke(app, ["simulate", str(path), "--json"])
    assert res.exit_code == 2 and words in res.output and "plant.input_" in res.output
    assert res.output.strip().count("\n") == 0


def test_scenario_input_path_runs(tmp_path):
    from vadapt.scenario import example

    text = example("short_period_severe").read_text()
    path = tmp_path / "s.toml"
    path.write_text(text.replace('model = "short_period"', 'model = "short_period"\ninput_delay_s = 0.05\n'
                                 "input_gain = 0.9").replace("t_final = 100.0", "t_final = 2.0"))  # fmt: skip
    sc = load_scenario(path)
    assert sc.input_path.delay_s == 0.05
    ds = sc.run()
    assert float(ds.input_delay[0]) == pytest.approx(0.05) and float(ds.input_gain[0, 0]) == pytest.approx(0.9)


class _Heun:
    """Heun's second-order method, a tableau the kernel can generate (a solver added by a user)."""

    name = "heun"
    c = MappingProxyType({2: 1.0})
    b = MappingProxyType({1: 0.5, 2: 0.5})

    @staticmethod
    def step(f, y, h, k1=None):
        k1 = f(y) if k1 is None else k1
        return y + 0.5 * h * (k1 + f(y + h * k1))

    @staticmethod
    def amplification(z):
        z = np.asarray(z, dtype=complex)
        return np.abs(1 + z + z**2 / 2)


def test_another_solver_generates_its_kernel_at_its_order():
    """Heun on ``x' = (a + b k) x``: second order (errors fall 4x per halving), RK4 far below."""
    loop = _scalar_loop()
    lam = A_S + B_S * K_S
    errs = {}
    for dt in (0.02, 0.01):
        ds = simulate(loop, Constant(0.0), t_final=2.0, dt=dt, solver=get_solver(_Heun()))
        errs[dt] = abs(float(ds.x[0, -1, 0]) - math.exp(lam * 2.0))
    assert 3.5 < errs[0.02] / errs[0.01] < 4.5
    rk4 = simulate(loop, Constant(0.0), t_final=2.0, dt=0.01, solver="rk4")
    assert abs(float(rk4.x[0, -1, 0]) - math.exp(lam * 2.0)) < errs[0.01] / 100
