"""Issue 8 (beyond the thesis): each method checked against simulation or a case built by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vadapt.analysis.design import (
    UncertaintyBox,
    corner_margins,
    corner_theta_xc,
    design_json,
    spec_margin,
    synthesise,
    verify_design,
)
from vadapt.analysis.frequency import command_response, content, frequency_check, settled_gain_error
from vadapt.analysis.geometry import angle_series, decay_rate, geometry
from vadapt.analysis.lyapunov import lyapunov
from vadapt.analysis.modes import modal_table
from vadapt.analysis.rlas import estimate_theta_xc, final_plant, verify
from vadapt.analysis.specs import get_spec
from vadapt.analysis.theta_bounds import admissible_set, compare_with_iterated, worst_modes
from vadapt.control.commands import Constant, Schedule
from vadapt.control.nominal import ideal_gains
from vadapt.experiments.beyond import severe_family
from vadapt.plants.transport import adaptive_loop, load_transport, thesis_failure
from vadapt.sim.simulate import simulate


def test_spec_margin_sign_agrees_with_spec_check():
    spec = get_spec("thesis-3.10", tau_max=2.0)
    rng = np.random.default_rng(0)
    for _ in range(300):
        zeta, wn, sigma = rng.uniform(-0.2, 1.5), rng.uniform(0.1, 12.0), rng.uniform(-0.5, 3.0)
        eig = np.r_[np.roots([1.0, 2 * zeta * wn, wn**2]), -sigma]
        modes = modal_table(eig)
        assert (spec_margin(spec, modes) >= 0) == spec.check(modes)["pass"]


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


def test_design_json_is_json_ready(sp):
    out = design_json(sp, get_spec("thesis-3.10", tau_max=3.0), maxiter=3, verify_t1=[2.0, 5.0], window=4.0)
    text = json.dumps(out)
    assert "worst_corner" in text and out["design"]["margin"] == pytest.approx(
        min(c["margin"] for c in out["design"]["corners"])
    )


def test_multi_input_rlas_mismatch_falls_with_window_start():
    """Theorem 2.2's check for the multi-input law on the chapter-5 transport after failure 1."""
    model = load_transport("corrected")
    loop = adaptive_loop(model, tsh=True)
    fail = thesis_failure(model, 1)
    r = [0.0, 0.05, 0.05, 0.02]
    est = estimate_theta_xc(loop, r, [fail], dt=0.01, max_iter=4)
    t1 = [7.0, 14.0, 20.0, 30.0]
    res = verify(loop, r, [fail], t1=t1, window=5.0, dt=0.01, theta_xc=est.theta_xc)
    assert float(res["trajectory"].saturated_fraction.max()) == 0.0  # the RLAS ignores saturation
    mism = [w["relative_mismatch"] for w in res["windows"]]
    assert mism[0] > mism[1] > mism[2] > mism[3] and mism[3] < 0.01, mism
    zero = verify(loop, r, [fail], t1=[30.0], window=5.0, dt=0.01, theta_xc=np.zeros_like(est.theta_xc),
                  trajectory=res["trajectory"])  # fmt: skip
    assert zero["windows"][0]["relative_mismatch"] > 5 * mism[3]


def test_theta_set_contains_the_limits_and_bounds_the_iterated_modes(sp):
    plant = final_plant(sp.loop, sp.failures)
    aset = admissible_set(sp.loop, 0.1, plant=plant)
    ds = simulate(sp.loop, Constant(0.1), list(sp.failures), t_final=150.0, dt=sp.dt, save_every=10)
    V = lyapunov(sp.loop, ds, sp.failures).values
    assert aset.level == pytest.approx(V[0], rel=1e-9)  # V(t0) of (2.10), computed independently
    theta_c = ds.theta[0, -1].values - ideal_gains(plant, sp.loop.law.reference, sp.loop.law.nominal)
    assert abs(float(theta_c[0] @ aset.omega_mc)) < 1e-8
    assert 0.3 < aset.radius(theta_c) <= 1.0  # inside, and the bound is not vacuous
    assert aset.radius(theta_c) ** 2 == pytest.approx(V[-1] / V[0], rel=1e-6)
    worst = worst_modes(aset, sp.loop, plant=plant, samples=600)
    est = estimate_theta_xc(sp.loop, 0.1, sp.failures, dt=sp.dt)
    cmp = compare_with_iterated(aset, worst, sp.loop, plant=plant, theta_xc=est.theta_xc)
    assert cmp["inside"] and cmp["residual"] < 1e-9
    assert cmp["bounded"] and all(cmp["bounded"].values())
    assert worst["omega_n_min"]["value"] < cmp["iterated"]["omega_n_min"] < worst["omega_n_max"]["value"]
    for z in aset.sample(50, 3):
        assert abs(float(aset.theta_c(z)[0] @ aset.omega_mc)) < 1e-10 and aset.radius(aset.theta_c(z)) <= 1 + 1e-9


def test_predicted_frequency_content_matches_fft_of_simulation(sp):
    """A small step after settling: predicted peak frequency and energy of e and delta_ad vs the FFT."""
    plant = final_plant(sp.loop, sp.failures)
    level, step, t_step = 0.1, 0.002, 120.0
    theta_c = settled_gain_error(sp.loop, level, sp.failures, dt=sp.dt, t_settle=t_step)
    pred = content(command_response(sp.loop, level, plant=plant, theta_c=theta_c), [step],
                   actuator_bandwidth=20.0, structural_modes=[12.6])  # fmt: skip
    ds = simulate(sp.loop, Schedule([0.0, t_step], [level, level + step]), list(sp.failures),
                  t_final=t_step + 60.0, dt=sp.dt)  # fmt: skip
    k = ds.time.values >= t_step - 1e-9
    x, r = ds.x[0].values[k], ds.r[0].values[k]
    omega = np.hstack([x, r, np.ones((x.shape[0], 1))])
    signals = {"e": (ds.x - ds.x_m)[0].values[k], "delta_ad": np.einsum("tip,tp->ti", ds.theta[0].values[k], omega)}
    size = 2**16
    w = 2 * np.pi * np.fft.rfftfreq(size, sp.dt)
    for name, y in signals.items():
        y = y - y[-1]
        Y = np.sqrt((np.abs(np.fft.rfft(y, n=size, axis=0)) ** 2).sum(axis=1))
        peak = w[1:][np.argmax(Y[1:])]
        assert pred[name]["peak_frequency_rad_s"] == pytest.approx(peak, rel=0.05), name
        assert pred[name]["energy"] == pytest.approx((y**2).sum() * sp.dt, rel=0.05), name


def test_frequency_check_flags_bandwidth_and_structural_modes(sp):
    plant = final_plant(sp.loop, sp.failures)
    case = command_response(sp.loop, 0.1, plant=plant, theta_c=settled_gain_error(sp.loop, 0.1, sp.failures, dt=sp.dt))
    peak = content(case, [0.01], actuator_bandwidth=20.0, structural_modes=[])["delta_ad"]["peak_frequency_rad_s"]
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
    geo = geometry(sp.loop, ds, sp.failures, r_c=0.1)
    assert 1.5 < geo["rate_ratio_f"] < 2.5 and 1.5 < geo["rate_ratio_g"] < 2.5
    law, plant = sp.loop.law, final_plant(sp.loop, sp.failures)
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
