"""Issue 8 (beyond the thesis): each method checked against simulation or a case built by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest
import strict_json
from scipy.linalg import solve_continuous_lyapunov

from vadapt.analysis.design import (
    UncertaintyBox,
    corner_margins,
    corner_theta_xc,
    design_json,
    synthesise,
    verify_design,
)
from vadapt.analysis.flying_qualities import get_spec
from vadapt.analysis.frequency import command_response, content, frequency_check, settled_gain_error
from vadapt.analysis.geometry import angle_series, decay_rate, geometry
from vadapt.analysis.lyapunov import lyapunov
from vadapt.analysis.rlas import estimate_theta_xc, verify
from vadapt.analysis.theta_bounds import admissible_set, compare_with_iterated, worst_modes
from vadapt.control.commands import Constant, Schedule
from vadapt.control.nominal import ideal_gains
from vadapt.experiments.beyond import severe_family
from vadapt.plants.short_period import ShortPeriodDerivatives, ShortPeriodUncertainty, short_period_matrices
from vadapt.plants.transport_aircraft import load_transport, thesis_failure
from vadapt.scenario.transport import adaptive_loop
from vadapt.sim.case import FailureCase
from vadapt.sim.simulate import simulate


def test_synthesised_design_meets_spec_on_worst_corner_in_simulation(sp):
    """The worst corner, simulated: RLAS mismatch falls away and the measured mode meets the spec."""
    spec = get_spec("thesis-3.10", tau_max=2.0)
    box = UncertaintyBox({"lambda_alpha": (-1.0, -1.0), "lambda_delta": (0.5, 1.0)}, [0.1], severe_family)
    corners = box.corners()
    shipped = corner_margins(sp.loop, spec, corners, corner_theta_xc(sp.loop, corners, sp.dt)).min()
    design = synthesise(sp.loop, spec, box, dt=sp.dt, maxiter=15, popsize=6, outer=3)
    assert design.margin > 0.1 and design.margin > shipped + 0.1
    assert np.all(np.linalg.eigvalsh(design.loop.law.P) > 0) and np.all(np.diag(design.loop.law.gains.Q) > 0)
    check = verify_design(design, dt=sp.dt, t1=[1.0, 3.0, 6.0, 10.0], window=4.0, fit=(6.0, 12.0))
    mism = [w["relative_mismatch"] for w in check["windows"]]
    assert mism[-1] < 0.01 and mism[-1] < mism[1] < mism[0], mism
    assert not check["diverged"]
    pred, meas = check["predicted_dominant"], check["measured_dominant"]
    assert meas["kind"] == pred["kind"]
    assert abs(complex(*meas["eigenvalue"]) - complex(*pred["eigenvalue"])) < 0.02 * np.hypot(*pred["eigenvalue"])
    assert check["measured_margin"] > 0


def test_design_json_margin_matches_a_hand_built_rlas(sp):
    """The reported margin, rebuilt from the plant data: (2.15) by hand, its modes, (3.10)'s limits."""
    out = design_json(sp.case, get_spec("thesis-3.10", tau_max=3.0), commands=sp.rlas.delta_c,
                      verify_t1=[2.0, 5.0], verify_window=4.0, dt=sp.dt, name=sp.name, maxiter=3)  # fmt: skip
    assert strict_json.loads(json.dumps(out, allow_nan=False))["scenario"] == sp.name
    d = out["design"]
    # (3.1) after the severe failure of 3.4: only lambda_delta = 0.7 and b enter the RLAS (2.15)
    _, b = short_period_matrices(ShortPeriodDerivatives(), ShortPeriodUncertainty(-1.0, 0.9, 0.7, 0.1))
    lam = 0.7
    A_m, b_m = sp.loop.law.reference.A_m, sp.loop.law.reference.B_m[:, 0]
    P = solve_continuous_lyapunov(A_m.T, -np.diag(d["Q_diag"]))
    r_c = d["worst_corner"]["r_c"][0]
    omega_mc = np.r_[-np.linalg.solve(A_m, b_m * r_c), r_c, 1.0]  # [x_mc; delta_c; 1] of (3.9)
    gamma = omega_mc @ np.diag(d["Gamma_omega_diag"]) @ omega_mc
    theta_xc = np.array(d["worst_corner"]["theta_xc"])[0]
    M = np.block([[A_m + lam * np.outer(b, theta_xc), lam * b[:, None]], [-gamma * (b @ P)[None, :], np.zeros((1, 1))]])
    eig = np.linalg.eigvals(M)
    pair, real = eig[eig.imag > 1e-9], eig[np.abs(eig.imag) <= 1e-9].real
    assert pair.size == 1 and real.size == 1  # this design: one oscillatory pair and one real root
    zeta, wn, sigma = -pair[0].real / abs(pair[0]), abs(pair[0]), -real[0]
    hand = {"zeta >= 0.35": zeta / 0.35 - 1, "zeta <= 1.35": 1 - zeta / 1.35, "omega_n >= 0.653 rad/s": wn / 0.653 - 1,
            "omega_n <= 8.39 rad/s": 1 - wn / 8.39, "tau <= 3 s": 3.0 * sigma - 1}  # fmt: skip
    assert d["margin"] == pytest.approx(min(hand.values()), rel=1e-9, abs=1e-12)
    assert [c.split(": ")[1] for c in d["binding_constraints"]] == [min(hand, key=hand.get)]
    worst = {md["kind"]: md for md in d["worst_modes"]}
    assert worst["oscillatory"]["zeta"] == pytest.approx(zeta)
    assert worst["first_order"]["tau"] == pytest.approx(1 / sigma)


def test_multi_input_rlas_mismatch_falls_with_window_start():
    """Theorem 2.2's check for the multi-input law on the chapter-5 transport after failure 1."""
    model = load_transport("corrected")
    loop = adaptive_loop(model, tsh=True)
    fail = thesis_failure(model, 1)
    r = [0.0, 0.05, 0.05, 0.02]
    case = FailureCase(loop, (fail,))
    est = estimate_theta_xc(case, r, dt=0.01, max_iter=4)
    t1 = [7.0, 14.0, 20.0, 30.0]
    res = verify(case, r, t1=t1, window=5.0, dt=0.01, theta_xc=est.theta_xc)
    assert float(res.trajectory.saturated_fraction.max()) == 0.0  # the RLAS ignores saturation
    mism = res.relative_mismatch
    assert mism[0] > mism[1] > mism[2] > mism[3] and mism[3] < 0.01, mism
    zero = verify(case, r, t1=[30.0], window=5.0, dt=0.01, theta_xc=np.zeros_like(est.theta_xc),
                  trajectory=res.trajectory)  # fmt: skip
    assert zero.relative_mismatch[0] > 5 * mism[3]


def test_theta_set_contains_the_limits_and_bounds_the_iterated_modes(sp):
    plant = sp.case.final_plant
    aset = admissible_set(sp.case, 0.1)
    ds = simulate(sp.loop, Constant(0.1), list(sp.failures), t_final=150.0, dt=sp.dt, save_every=10)
    V = lyapunov(sp.case, ds).values
    assert aset.level == pytest.approx(V[0], rel=1e-9)  # V(t0) of (2.10), computed independently
    theta_c = ds.theta[0, -1].values - ideal_gains(plant, sp.loop.law.reference, sp.loop.law.nominal)
    assert abs(float(theta_c[0] @ aset.omega_mc)) < 1e-8
    assert 0.3 < aset.radius(theta_c) <= 1.0  # inside, and the bound is not vacuous
    assert aset.radius(theta_c) ** 2 == pytest.approx(V[-1] / V[0], rel=1e-6)
    worst = worst_modes(aset, sp.case, samples=600)
    est = estimate_theta_xc(sp.case, 0.1, dt=sp.dt)
    cmp = compare_with_iterated(aset, worst, sp.case, theta_xc=est.theta_xc)
    assert cmp["inside"] and cmp["residual"] < 1e-9
    assert cmp["bounded"] and all(cmp["bounded"].values())
    assert worst["omega_n_min"]["value"] < cmp["iterated"]["omega_n_min"] < worst["omega_n_max"]["value"]
    for z in aset.sample(50, 3):
        assert abs(float(aset.theta_c(z)[0] @ aset.omega_mc)) < 1e-10 and aset.radius(aset.theta_c(z)) <= 1 + 1e-9


def test_theta_set_after_a_late_failure_starts_from_v_at_the_failure(sp):
    """Initial gains at the failed plant's Theta*: V of the failed plant is 0 at t = 0, but the law adapts on
    the healthy plant until the failure at 5 s, and the limit is not 0. The old default (V at t = 0)
    gave a one-point set and called the iterated limit inside it."""
    from dataclasses import replace

    from vadapt.errors import ModelError
    from vadapt.sim.closed_loop import closed_loop

    failure = replace(sp.failures[0], time=5.0)
    case = FailureCase(sp.loop, [failure])
    law = case.loop.law
    case = case.with_loop(closed_loop(case.loop.plant, replace(law, gains=replace(law.gains, Theta0=case.theta_star))))
    with pytest.raises(ModelError, match="last failure acts at t = 5 s"):
        admissible_set(case, 0.1)
    ds = simulate(case.loop, Constant(0.1), [failure], t_final=150.0, dt=sp.dt, save="full", save_every=10)
    V = lyapunov(case, ds).values  # each segment against its own plant's Theta*
    k = int(np.argmin(np.abs(ds.time.values - 5.0)))
    at = ds.isel(scenario=0, time=k)
    aset = admissible_set(case, 0.1, e0=(at.x - at.x_m).values, theta0=at.theta.values)
    assert aset.level == pytest.approx(V[k], rel=1e-9) and aset.level > 1e-4
    assert np.all(np.diff(V[k:]) <= 1e-12 * aset.level)  # non-increasing from the failure on (Theorem 2.1)
    theta_c = ds.theta[0, -1].values - case.theta_star
    assert 0.1 < aset.radius(theta_c) <= 1.0
    est = estimate_theta_xc(case, 0.1, dt=sp.dt)
    assert np.abs(est.theta_xc).max() > 0.05
    point = admissible_set(FailureCase(case.loop, [replace(failure, time=0.0)]), 0.1)  # level 0: one point
    cmp = compare_with_iterated(point, {}, case, theta_xc=est.theta_xc)
    assert point.level == 0.0 and cmp["residual"] > 0.05 and not cmp["inside"]


def test_predicted_frequency_content_matches_fft_of_simulation(sp):
    """A small step after settling: predicted peak frequency and energy of each signal (e_alpha in
    rad, e_q in rad/s, delta_ad_delta in rad, each alone: the energy summed states of different
    units) vs the FFT and the time-domain integral of y^2 of the simulation. The model is first order
    in step / delta_c: at 0.002 rad the energy of the small e_alpha is 5.5 % off, at 0.001 rad half that."""
    level, step, t_step = 0.1, 0.001, 120.0
    theta_c = settled_gain_error(sp.case, level, dt=sp.dt, t_settle=t_step)
    pred = content(command_response(sp.case, level, theta_c=theta_c), [step],
                   actuator_bandwidth=20.0, structural_modes=[12.6])  # fmt: skip
    ds = simulate(sp.loop, Schedule([0.0, t_step], [level, level + step]), list(sp.failures),
                  t_final=t_step + 60.0, dt=sp.dt)  # fmt: skip
    k = ds.time.values >= t_step - 1e-9
    x, r = ds.x[0].values[k], ds.r[0].values[k]
    omega = np.hstack([x, r, np.ones((x.shape[0], 1))])
    signals = {"e": (ds.x - ds.x_m)[0].values[k], "delta_ad": np.einsum("tip,tp->ti", ds.theta[0].values[k], omega)}
    size = 2**16
    w = 2 * np.pi * np.fft.rfftfreq(size, sp.dt)
    names = {"e": [f"e_{s}" for s in sp.loop.plant.state_names], "delta_ad": ["delta_ad_delta"]}
    assert sorted(pred) == sorted(["e_alpha", "e_q", "delta_ad_delta", "u_delta"])
    units = {"e_alpha": ("rad", "rad^2 s"), "e_q": ("rad/s", "(rad/s)^2 s"), "delta_ad_delta": ("rad", "rad^2 s")}
    for group, y in signals.items():
        y = y - y[-1]
        for j, name in enumerate(names[group]):
            Y = np.abs(np.fft.rfft(y[:, j], n=size))
            peak = w[1:][np.argmax(Y[1:])]
            assert pred[name]["group"] == group and (pred[name]["unit"], pred[name]["energy_unit"]) == units[name]
            assert pred[name]["peak_frequency_rad_s"] == pytest.approx(peak, rel=0.05), name
            assert pred[name]["energy"] == pytest.approx((y[:, j] ** 2).sum() * sp.dt, rel=0.05), name


def test_frequency_check_flags_bandwidth_and_structural_modes(sp):
    case = command_response(sp.case, 0.1, theta_c=settled_gain_error(sp.case, 0.1, dt=sp.dt))
    peak = content(case, [0.01], actuator_bandwidth=20.0, structural_modes=[])["delta_ad_delta"]["peak_frequency_rad_s"]
    slow = frequency_check([case], [0.01], actuator_bandwidth=0.5 * peak, structural_modes=[peak, 50.0 * peak],
                           command_bandwidth=6.0)  # fmt: skip
    assert not slow["actuator_ok"]
    assert slow["structural"][0]["excited"] and not slow["structural"][1]["excited"]
    fast = frequency_check([case], [0.01], actuator_bandwidth=50.0, structural_modes=[], command_bandwidth=6.0)
    assert fast["actuator_ok"]


def test_angle_on_a_hand_built_case():
    t = np.linspace(0.0, 1.0, 5)
    omega_e = np.zeros((5, 4))
    omega_e[:, 0] = [2.0, 1.0, -1.0, 0.0, 3.0]  # e_alpha; e_q = 0
    theta_a = np.zeros((5, 2, 4))
    theta_a[:, 0] = [1.0, 0.0, 1.0, 0.0]  # 45 deg from [1, 0, 0, 0]
    theta_a[:, 1] = [0.0, 1.0, 0.0, 1.0]  # perpendicular
    ang = angle_series(theta_a * np.exp(-t)[:, None, None], omega_e)
    np.testing.assert_allclose(ang[[0, 1, 4], 0], 45.0)
    assert ang[2, 0] == pytest.approx(135.0)
    np.testing.assert_allclose(ang[[0, 1, 2, 4], 1], 90.0)
    assert np.isnan(ang[3]).all()  # omega_e = 0: no angle


def test_decay_rate_of_a_known_signal():
    t = np.linspace(0.0, 10.0, 20001)
    assert decay_rate(t, np.exp(-3.0 * t) * np.cos(5.0 * t)) == pytest.approx(3.0, rel=0.02)
    assert decay_rate(t, np.exp(-0.5 * t) * np.sin(2.0 * t) ** 2, t_from=1.0) == pytest.approx(0.5, rel=0.02)


def test_geometry_nonlinear_terms_against_simulation(sp):
    """f is what is left of the simulated e_dot once the RLAS's linear part is removed; it decays faster."""
    ds = simulate(sp.loop, Constant(0.1), list(sp.failures), t_final=60.0, dt=sp.dt)
    geo = geometry(sp.case, ds, r_c=0.1)
    assert 1.5 < geo["rate_ratio_f"] < 2.5 and 1.5 < geo["rate_ratio_g"] < 2.5
    law, plant = sp.loop.law, sp.case.final_plant
    t = ds.time.values
    e = (ds.x - ds.x_m)[0].values
    e_dot = np.gradient(e, t, axis=0)
    tilde = ds.theta[0].values - ideal_gains(plant, law.reference, law.nominal)
    theta_c = tilde[-1]
    BL = plant.B * plant.Lambda
    omega_mc = np.r_[law.reference.steady_state([0.1]), 0.1, 1.0]
    linear = e @ (law.reference.A_m + BL @ theta_c[:, :2]).T + ((tilde - theta_c) @ omega_mc) @ BL.T
    omega_m = np.hstack([ds.x_m[0].values, ds.r[0].values, np.ones((t.size, 1))])
    reference_transient = np.einsum("tip,tp->ti", tilde, omega_m - omega_mc) @ BL.T  # x_m -> x_mc
    rows = (t > 1.0) & (t < 8.0)
    residual = np.linalg.norm(e_dot - linear - reference_transient, axis=1)[rows]
    np.testing.assert_allclose(residual, geo["f"][rows], rtol=0.05, atol=1e-3 * geo["f"][rows].max())
    assert geo["t_trust_s"] < 10.0


def test_synthesise_returns_the_best_verified_pass_not_the_last(sp):
    """Default design of the severe failure: pass 4's re-estimated theta_xc drops the margin below 0.

    The passes' margins (with theta_xc re-estimated by simulation) are +0.289, +0.263, +0.301,
    -0.181: the design returned must be pass 3's, and the worst corner simulated with it must show
    a dominant mode inside (3.10) (measured from the trajectory, independent of the RLAS).
    """
    spec = get_spec("thesis-3.10")
    box = UncertaintyBox({"lambda_scale": (1.0, 1.0)}, [sp.rlas.delta_c], lambda v: sp.failures[0])
    design = synthesise(sp.loop, spec, box, dt=sp.dt)
    margins = [it["margin"] for it in design.iterations]
    assert len(margins) == 4 and margins[-1] < 0 < max(margins)  # the case the issue reports
    assert design.chosen_pass == int(np.argmax(margins)) + 1 == 3
    assert design.margin == pytest.approx(max(margins), rel=1e-12)
    best = design.iterations[2]
    assert np.diag(design.loop.law.gains.Gamma_omega) == pytest.approx(10.0 ** np.array(best["log10_Gamma_omega"]))
    check = verify_design(design, dt=sp.dt, t1=[5.0, 10.0], window=5.0, fit=(10.0, 15.0))
    meas = check["measured_dominant"]
    assert meas["kind"] == "oscillatory" and 0.35 <= meas["zeta"] <= 1.35 and 0.653 <= meas["omega_n"] <= 8.39


def test_error_terms_with_tsh_match_the_simulated_derivatives():
    """With TSH and saturation (section 4.4) the decomposition holds in e_u: the simulated e_u_dot is
    the linear part (with the hedge term) plus f, and Theta_dot its linear part plus g (s from e_u)."""
    from vadapt.analysis.geometry import error_terms
    from vadapt.experiments import chapter4

    case = FailureCase(chapter4.example_loop(tsh=True, kind="rectangular"))
    r_c = list(chapter4.COMMAND)
    ds = simulate(case.loop, Constant(r_c), t_final=30.0, dt=0.002)
    theta_c = ds.theta[0, -1].values - case.theta_star
    terms = error_terms(case, ds, r_c=r_c, theta_c=theta_c)
    sel = ds.isel(scenario=0)
    t = ds.time.values
    law, plant = case.loop.law, case.final_plant
    BL = plant.B * plant.Lambda
    omega_mc = case.omega_mc(r_c)
    omega_m = np.hstack([sel.x_m.values, sel.r.values, np.ones((t.size, 1))])
    tilde = sel.theta.values - case.theta_star
    saturated = np.any(sel.u.values != sel.u_c.values, axis=1)
    # central differences away from the samples where an input enters or leaves its limit
    smooth = np.convolve(np.diff(saturated.astype(int), prepend=0) != 0, np.ones(7), "same") == 0
    rows = smooth & (t > 0.05) & (t < 29.9)
    assert np.count_nonzero(rows & saturated) > 100 and np.abs(sel.e_delta.values).max() > 0.1
    e_u_dot = np.gradient(terms["e_u"], t, axis=0)
    moving_reference = np.einsum("tip,tp->ti", tilde, omega_m - omega_mc) @ BL.T  # x_m -> x_mc
    # Theta_c omega_mc, zero at an exact limit (Theorem 2.2), is what the 30 s run leaves of it
    residual = e_u_dot - terms["linear"] - terms["f"] - moving_reference - BL @ (theta_c @ omega_mc)
    scale = np.linalg.norm(e_u_dot[rows], axis=1).max()
    assert np.linalg.norm(residual[rows], axis=1).max() < 1e-3 * scale
    theta_dot = np.gradient(sel.theta.values, t, axis=0)
    s = terms["e_u"] @ (law.gains.Gamma_u @ law.BsTP).T
    moving = -np.einsum("ti,tp->tip", s, (omega_m - omega_mc) @ law.gains.Gamma_omega)
    residual = theta_dot - terms["theta_linear"] - terms["g"] - moving
    scale = np.abs(theta_dot[rows]).max()
    assert np.abs(residual[rows]).max() < 1e-3 * scale


def test_design_verification_row_of_a_window_before_the_failure(tmp_path):
    """The design example's verification cells print a window where x = x_m to rounding (before a
    late failure: the verify JSON writes its mismatch as null) as n/a and why, not a TypeError; a
    window after the failure as its mismatch in %, here recomputed from the window's samples."""
    import re

    from vadapt.experiments.beyond import mismatch_cells
    from vadapt.experiments.chapter3 import example_path
    from vadapt.scenario import load_scenario

    path = tmp_path / "late.toml"
    path.write_text(example_path().read_text().replace("time = 0.0", "time = 12.0"))
    sc = load_scenario(path)
    res = verify(sc.case, 0.1, t1=[0.0, 15.0], window=5.0, dt=sc.dt, theta_xc=[[-2.262, 0.0829]])
    windows = strict_json.loads(json.dumps(res.as_dict()))["windows"]  # as verify --json writes them
    assert windows[0]["relative_mismatch"] is None
    text = mismatch_cells(windows)
    assert text.startswith("n/a (x = x_m to rounding) at t1 = 0 s, ")
    late = res.windows[1]
    mismatch = np.linalg.norm(late.e_sim - late.e_rlas) / np.linalg.norm(late.e_sim)
    shown = re.fullmatch(r".*, (\S+) % at t1 = 15 s", text)
    assert shown is not None and float(shown.group(1)) == pytest.approx(100 * mismatch, rel=5e-3)


def test_frequency_content_refuses_what_it_cannot_compute_and_has_no_peak_without_a_transient(sp):
    """A structural mode beyond a given grid got the grid's end level (np.interp holds it), 0 rad/s
    an infinite spectrum, a zero bandwidth an empty check: each refused in one line."""
    from vadapt.errors import ModelError

    case = command_response(sp.case, 0.1, theta_c=np.zeros((1, 4)))
    grid = np.logspace(-2, 1, 200)
    with pytest.raises(ModelError, match=r"structural mode 31.4 rad/s lies outside the frequency grid \[0.01, 10\]"):
        content(case, [0.01], actuator_bandwidth=20.0, structural_modes=[31.4], omega=grid)
    with pytest.raises(ModelError, match="omega must be increasing finite frequencies > 0"):
        content(case, [0.01], actuator_bandwidth=20.0, structural_modes=[], omega=np.r_[0.0, grid])
    with pytest.raises(ModelError, match="must be finite frequencies > 0"):
        content(case, [0.01], actuator_bandwidth=0.0, structural_modes=[12.6])
    with pytest.raises(ModelError, match=r"step = \[0.01, 0.02\] must be 1 finite command changes"):
        content(case, [0.01, 0.02], actuator_bandwidth=20.0, structural_modes=[])
    # Theta_c = 0: the loop matches the model exactly (module docstring), so e has no transient at all:
    # no peak frequency (NaN, not the grid's first point), levels -inf dB (a 0/0 division gave NaN)
    got = content(case, [0.01], actuator_bandwidth=20.0, structural_modes=[5.0], omega=grid)
    assert set(got) == {"e_alpha", "e_q", "delta_ad_delta", "u_delta"}
    for name in ("e_alpha", "e_q"):
        assert np.isnan(got[name]["peak_frequency_rad_s"]) and got[name]["energy"] == 0.0, got[name]
        assert got[name]["structural_level_db"] == [-np.inf]
    assert got["delta_ad_delta"]["energy"] > 0 and np.isfinite(got["delta_ad_delta"]["structural_level_db"][0])
