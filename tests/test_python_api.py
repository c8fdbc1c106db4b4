"""The Python API as a python-control user meets it: StateSpace plants, lqr's sign, the reference
model from the nominal loop, RLAS.to_ss, the typed verification result, units and plots.

Expected values come from python-control, closed forms or matrix exponentials, never from the
function under test.
"""

import control
import matplotlib
import numpy as np
import pytest
import xarray as xr
from scipy.linalg import expm

import vadapt as va
from vadapt.errors import ModelError, NotHurwitzError
from vadapt.sim.result import filled

matplotlib.use("Agg")

A = np.array([[0.0, 1.0], [2.0, -0.5]])  # unstable: eigenvalues 1.19 and -1.69
B = np.array([[0.0], [1.5]])
C = np.array([[1.0, 0.0]])
D = np.zeros((1, 1))


def test_state_space_plant_equals_the_array_plant():
    sys = control.ss(A, B, C, D, states=["y", "v"], inputs=["F"])
    from_sys = va.linear_plant(sys, Lambda=0.8, x0=[0.1, 0.0])
    from_arrays = va.linear_plant(A, B, Lambda=0.8, x0=[0.1, 0.0], state_names=["y", "v"], input_names=["F"])
    for name in ("A", "B", "E", "Lambda", "f", "d", "x0"):
        np.testing.assert_array_equal(getattr(from_sys, name), getattr(from_arrays, name))
    assert from_sys.state_names == ("y", "v") and from_sys.input_names == ("F",)
    # the same loop around either plant gives the same trajectory, bit for bit
    K, _, _ = control.lqr(A, B, np.eye(2), 1.0)
    nominal = va.NominalGains.from_lqr(K, va.tracking_feedforward(from_arrays, -K, C))
    ref = va.reference_from_nominal(from_arrays, nominal)
    gains = va.adaptive_gains(B_s=B, n_commands=1, Q=1.0, Gamma=[5.0, 5.0, 5.0, 1.0])
    runs = [va.simulate(va.closed_loop(p, va.adaptive_law(ref, gains, nominal)), va.Step(0.5, 0.2), t_final=5.0,
                        dt=0.005) for p in (from_sys, from_arrays)]  # fmt: skip
    np.testing.assert_array_equal(runs[0].x.values, runs[1].x.values)
    np.testing.assert_array_equal(runs[0].theta.values, runs[1].theta.values)


def test_state_space_labels_are_overridable_and_wrong_systems_refused():
    sys = control.ss(A, B, C, D)
    assert va.linear_plant(sys, state_names=["a", "b"]).state_names == ("a", "b")
    with pytest.raises(ModelError, match="give the system alone"):
        va.linear_plant(sys, B)
    with pytest.raises(ModelError, match=r"control\.ss"):
        va.linear_plant(control.tf([1.0], [1.0, 1.0]))
    with pytest.raises(ModelError, match="discrete-time"):
        va.linear_plant(control.ss(A, B, C, D, dt=0.1))
    with pytest.raises(ModelError, match="needs B"):
        va.linear_plant(A)


def test_lqr_gain_sign_and_closed_loop_poles():
    # SciPy's solver: with slycot installed (the MIMO disk margins need it) python-control's default
    # lqr returns E in single precision
    K, _, E = control.lqr(A, B, np.diag([2.0, 1.0]), 1.0, method="scipy")
    nominal = va.NominalGains.from_lqr(K, [[0.0]])
    np.testing.assert_array_equal(nominal.K_x, -K)  # u = -K x  <=>  u = K_x x with K_x = -K
    # python-control's closed-loop eigenvalues E are those of A + B K_x
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A + B @ nominal.K_x)), np.sort_complex(E),
                               rtol=1e-9)  # fmt: skip
    # and vadapt's own LQ (SciPy's Riccati solver, thesis convention) gives the same K_x
    np.testing.assert_allclose(va.lq_state_feedback(A, B, [2.0, 1.0], 1.0), nominal.K_x, rtol=1e-9)


def test_tracking_feedforward_gives_unit_dc_gain():
    plant = va.linear_plant(A, B)
    K, _, _ = control.lqr(A, B, np.eye(2), 1.0)
    K_r = va.tracking_feedforward(plant, -K, C)
    # python-control's DC gain of the nominal loop from r to y = C x
    assert control.dcgain(control.ss(A - B @ K, B @ K_r, C, 0.0)) == pytest.approx(1.0, rel=1e-12)
    # section 3.2's alpha feed-forward is its C = [1, 0] case: k_delta = 1/g_alpha by hand
    g = -np.linalg.solve(A - B @ K, B[:, 0])
    assert float(K_r[0, 0]) == pytest.approx(1.0 / g[0], rel=1e-12)
    with pytest.raises(ModelError, match="cannot all be held"):
        va.tracking_feedforward(plant, -K, np.eye(2))  # two outputs, one input


def test_reference_from_nominal_is_the_nominal_loop():
    plant = va.linear_plant(A, B, state_names=["y", "v"])
    K, _, _ = control.lqr(A, B, np.eye(2), 1.0)
    K_r = va.tracking_feedforward(plant, -K, C)
    nominal = va.NominalGains.from_lqr(K, K_r)
    ref = va.reference_from_nominal(plant, nominal, ["y_c"])
    np.testing.assert_allclose(ref.A_m, A - B @ K, rtol=1e-15)
    np.testing.assert_allclose(ref.B_m, B @ K_r, rtol=1e-15)
    assert ref.command_names == ("y_c",)
    assert ref.steady_state([0.3])[0] == pytest.approx(0.3, rel=1e-12)  # y follows the command
    # matching (2.7): the healthy plant under its nominal loop needs no adaptive correction
    np.testing.assert_allclose(va.ideal_gains(plant, ref, nominal), 0.0, atol=1e-12)
    with pytest.raises(NotHurwitzError):
        va.reference_from_nominal(plant, va.NominalGains(np.zeros((1, 2)), [[0.0]]))  # open loop: unstable


@pytest.fixture(scope="module")
def short_period_rlas():
    sc = va.load_scenario(va.example("short_period_severe"))
    theta_xc = np.array([[0.05, -0.12]])
    return va.rlas(sc.case, 0.1, theta_xc=theta_xc)


def test_rlas_to_ss_poles_and_responses(short_period_rlas):
    model = short_period_rlas
    sys = model.to_ss()
    M, n = model.matrix, model.n
    np.testing.assert_allclose(np.sort_complex(sys.poles()), np.sort_complex(np.linalg.eigvals(M)), rtol=1e-10)
    osc = next(md for md in model.modes if md.kind == "oscillatory")
    wn = np.abs(sys.poles())
    assert np.min(np.abs(wn - osc.omega_n)) < 1e-9  # the modal table's omega_n is a pole's modulus
    assert sys.state_labels == ["e_alpha", "e_q", "delta_a_delta"] and sys.input_labels == ["w_delta"]
    Bw = np.r_[M[:n, n:], np.zeros((1, 1))]
    # frequency response: C (j w I - M)^-1 B, solved directly
    for w in (0.3, 2.0, 9.0):
        expected = np.linalg.solve(1j * w * np.eye(n + 1) - M, Bw)
        np.testing.assert_allclose(sys(1j * w), expected, rtol=1e-10)
    # step response: y(t) = int_0^t e^{M s} ds B, from the exponential of [[M, B], [0, 0]] t
    T = np.linspace(0.0, 6.0, 61)
    step = control.step_response(sys, T).outputs[:, 0, :]
    big = np.zeros((n + 2, n + 2))
    big[: n + 1, : n + 1], big[: n + 1, n + 1 :] = M, Bw
    expected = np.array([expm(big * t)[: n + 1, n + 1] for t in T]).T
    np.testing.assert_allclose(step, expected, atol=1e-7)
    # free response: python-control's initial response is RLAS.propagate's
    # the plot marks every eigenvalue where it is
    fig = model.plot()
    lines = [ln for ln in fig.axes[0].lines if ln.get_marker() == "x"]
    marked = np.concatenate([ln.get_xdata() + 1j * ln.get_ydata() for ln in lines])
    np.testing.assert_allclose(np.sort_complex(marked), np.sort_complex(np.linalg.eigvals(M)), rtol=1e-12)
    z0 = np.array([0.02, -0.01, 0.005])
    free = control.initial_response(sys, T, z0).outputs
    np.testing.assert_allclose(free[:n].T, model.propagate(z0[:n], z0[n:], T), atol=1e-9)


def test_verify_returns_a_typed_result():
    sc = va.load_scenario(va.example("short_period_severe"))
    th = np.array([[0.05, -0.12]])
    res = va.verify(sc.case, 0.1, t1=[2.0, 6.0], window=3.0, dt=sc.dt, theta_xc=th)
    assert isinstance(res, va.VerificationResult) and isinstance(res.rlas, va.RLAS)
    np.testing.assert_array_equal(res.theta_xc, th)
    np.testing.assert_allclose(res.t1, [2.0, 6.0], atol=1e-9)
    assert res.window_s == 3.0 and len(res.windows) == 2
    for k, w in enumerate(res.windows):
        mismatch = np.linalg.norm(w.e_sim - w.e_rlas) / np.linalg.norm(w.e_sim)
        assert res.relative_mismatch[k] == pytest.approx(mismatch, rel=1e-12)
        # the simulated error is read from the trajectory itself
        e = (res.trajectory.x - res.trajectory.x_m).isel(scenario=0).sel(time=w.time, method="nearest").values
        np.testing.assert_array_equal(w.e_sim, e)
    d = res.as_dict()
    assert d["window_s"] == 3.0 and d["theta_xc"] == [0.05, -0.12]
    assert [w["relative_mismatch"] for w in d["windows"]] == res.relative_mismatch.tolist()
    fig = res.plot(window=1)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "time [s]"
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "e_alpha simulated [rad]" in labels and "e_q simulated [rad/s]" in labels


def test_trajectory_units_survive_netcdf_and_label_the_plot(tmp_path):
    sc = va.load_scenario(va.example("short_period_severe"))
    ds = va.simulate(sc.loop, va.Step(1.0, 0.1), sc.failures, t_final=4.0, dt=sc.dt, save_every=4)
    path = tmp_path / "traj.nc"
    va.save_trajectory(ds, str(path))
    back = va.load_trajectory(str(path))
    assert back.time.attrs["units"] == "s"
    assert list(back.state_units.values) == ["rad", "rad/s"]
    assert list(back.input_units.values) == ["rad"] and list(back.command_units.values) == ["rad"]
    assert back.theta_units.sel(regressor="q").item() == "rad/(rad/s)"
    for name in ("x", "x_m", "e_delta", "u", "u_c", "r", "lambda_hat", "t_diverged", "saturated_fraction"):
        assert back[name].attrs["units"], name
    fig = back.vadapt.plot()
    ylabels = [ax.get_ylabel() for ax in fig.axes]
    assert ylabels[:2] == ["alpha [rad]", "q [rad/s]"]
    assert fig.axes[-1].get_xlabel() == "time [s]"
    # the plotted lines are the trajectory's samples
    np.testing.assert_array_equal(fig.axes[0].lines[0].get_ydata(), ds.x.sel(state="alpha")[0].values)


def test_units_given_to_a_plant_reach_the_trajectory():
    plant = va.linear_plant([[-1.0]], [[1.0]], state_names=["v"], state_units=["m/s"], input_units=["N"])
    ref = va.ReferenceModel([[-2.0]], [[2.0]], command_units=("m/s",))
    loop = va.closed_loop(plant, va.adaptive_law(ref, va.adaptive_gains(B_s=[[1.0]], n_commands=1, Q=1.0)))
    ds = va.simulate(loop, va.Step(0.0, 1.0), t_final=1.0, dt=0.01)
    assert ds.x.attrs["units"] == "m/s" and ds.u.attrs["units"] == "N" and ds.r.attrs["units"] == "m/s"
    assert list(ds.theta_units.values[0]) == ["N/(m/s)", "N/(m/s)", "N"]
    with pytest.raises(ModelError, match="state units"):
        va.linear_plant([[-1.0]], [[1.0]], state_units=["m", "s"])


def test_trajectories_of_one_structure_share_nothing_a_user_can_change():
    """Datasets of one loop structure are copies of one template (coordinates built once): each
    has its own data and attributes, the shared coordinates are read-only, and other units give
    other labels."""
    sc = va.load_scenario(va.example("short_period_severe"))
    a, b = (va.simulate(sc.loop, va.Step(0.0, amp), sc.failures, t_final=1.0, dt=sc.dt) for amp in (0.1, 0.2))
    assert not np.array_equal(a.x.values, b.x.values)
    np.testing.assert_allclose(b.r.values[0, -1], [0.2])  # each its own command samples
    a.attrs["note"] = "mine"
    a.x.attrs["units"] = "changed"
    a.time.attrs["units"] = "ms"  # a coordinate's attributes too
    a.input_units.attrs["note"] = "mine"
    assert b.time.attrs["units"] == "s" and "note" not in b.input_units.attrs
    a.x.values[0, 0, 0] = 123.0
    assert "note" not in b.attrs and b.x.attrs["units"] == "alpha: rad, q: rad/s" and b.x.values[0, 0, 0] != 123.0
    with pytest.raises(ValueError, match="read-only"):
        a.state_units.values[0] = "deg"
    a["state_units"] = ("state", ["deg", "deg/s"])  # replacing a coordinate is the way, and stays local
    assert list(b.state_units.values) == ["rad", "rad/s"]
    for ds in (a, b):  # what filled() builds is what xarray's copy of the template gives
        data = {k: v.values for k, v in ds.data_vars.items()}
        template = ds.drop_vars(list(data)).assign({k: (v.dims, np.zeros(v.shape, v.dtype), v.attrs)
                                                    for k, v in ds.data_vars.items()})  # fmt: skip
        xr.testing.assert_identical(filled(template, data), template.copy(deep=False, data=data))
    for units in (["m/s"], ["ft/s"]):
        plant = va.linear_plant([[-1.0]], [[1.0]], state_names=["v"], state_units=units, input_units=["N"])
        ref = va.ReferenceModel([[-2.0]], [[2.0]], command_units=tuple(units))
        loop = va.closed_loop(plant, va.adaptive_law(ref, va.adaptive_gains(B_s=[[1.0]], n_commands=1, Q=1.0)))
        ds = va.simulate(loop, va.Step(0.0, 1.0), t_final=1.0, dt=0.01)
        assert ds.x.attrs["units"] == units[0] and list(ds.state_units.values) == units
