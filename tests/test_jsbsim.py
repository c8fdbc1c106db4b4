"""The JSBSim B747 plant and the nonlinear chapter-3 design (thesis 3.5-3.7), on the real aircraft."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from vadapt.analysis.aircraft import modes_json, trim_json
from vadapt.experiments.chapter3_nonlinear import DOUBLETS, SEVERE, T_DOUBLETS, T_FAIL, make_design
from vadapt.plants.jsbsim_plant import JSBSimModelError, JSBSimPlant, TrimError
from vadapt.plants.short_period import ShortPeriodDerivatives, ShortPeriodUncertainty
from vadapt.sim.jsbsim_loop import run_jsbsim
from vadapt.sim.simulate import trajectory_metrics


@pytest.fixture()
def plant() -> JSBSimPlant:
    """A B747 trimmed at Mach 0.3, 1000 m (about 10 ms to build)."""
    p = JSBSimPlant("B747")
    p.trim(0.3, 1000.0)
    return p


def test_trim_succeeds_and_holds_hands_off(plant: JSBSimPlant) -> None:
    trim = plant.trim_point
    assert 0.13 < trim.alpha_rad < 0.17
    assert -0.35 < trim.elevator_rad < 0.0
    assert 0.3 < trim.throttle < 0.6
    assert plant.time == 0.0
    alpha, q = [], []
    while plant.time < 60.0:
        plant.step(0.0)
        alpha.append(plant.short_period_state()[0])
        q.append(plant.short_period_state()[1])
    assert np.abs(alpha).max() < 1e-3  # rad
    assert np.abs(q).max() < 1e-3  # rad/s
    assert abs(plant.altitude_m - 1000.0) < 10.0


def test_trim_failure_and_unknown_aircraft_are_typed_errors() -> None:
    with pytest.raises(TrimError, match="could not trim"):
        JSBSimPlant("B747").trim(0.05, 1000.0)
    with pytest.raises(JSBSimModelError, match="no aircraft"):
        JSBSimPlant("no-such-aircraft")
    with pytest.raises(TrimError, match="not trimmed"):
        _ = JSBSimPlant("B747").identified


def test_linearisation_matches_fglinearization_and_a_smaller_step(plant: JSBSimPlant) -> None:
    own = plant.identified
    ref = plant.jsbsim_linearisation()
    np.testing.assert_allclose(own.A, ref.A, atol=1e-4)
    np.testing.assert_allclose(own.B, ref.B, atol=1e-4)
    half = plant.linearise(steps=(0.25, 5e-4, 5e-4, 5e-4, 5e-4))
    np.testing.assert_allclose(half.A, own.A, atol=1e-4)
    sp = own.short_period
    assert sp.M_alpha == pytest.approx(-0.70, abs=0.02)
    assert sp.M_q == pytest.approx(-0.57, abs=0.02)
    assert sp.M_delta == pytest.approx(-0.65, abs=0.02)
    assert sp.L_alpha == pytest.approx(0.52, abs=0.02)
    modes = modes_json(own)
    assert modes["phugoid"]["omega_n"] == pytest.approx(0.11, abs=0.01)
    assert 0.5 < modes["short_period"]["omega_n"] < 1.5


def test_linear_model_predicts_a_small_elevator_step(plant: JSBSimPlant) -> None:
    """Time-domain check of the finite differences: 3 s of a 0.005 rad elevator step."""
    lin, x0, delta = plant.identified, plant.state(), 0.005
    M = np.zeros((5, 5))
    M[:4, :4], M[:4, 4] = lin.A, lin.B[:, 0] * delta
    for _ in range(360):
        plant.step(delta)
    predicted = expm(M * plant.time)[:4, 4]
    measured = plant.state() - x0
    np.testing.assert_allclose(measured[1:], predicted[1:], rtol=0.05, atol=2e-4)


def test_injected_lambda_delta_halves_the_measured_m_delta(plant: JSBSimPlant) -> None:
    base = plant.identified.short_period
    plant.apply_failure(ShortPeriodUncertainty(lambda_alpha=-0.226, lambda_q=-1.0, lambda_delta=0.5))
    failed = plant.linearise().short_period
    assert failed.M_delta / base.M_delta == pytest.approx(0.5, rel=1e-3)
    assert failed.M_alpha / base.M_alpha == pytest.approx(-0.226, rel=1e-3)
    assert failed.M_q / base.M_q == pytest.approx(-1.0, rel=1e-3)
    assert failed.L_alpha == pytest.approx(base.L_alpha, rel=1e-6)


def test_failure_trim_offset_is_the_perturbation_models(plant: JSBSimPlant) -> None:
    """delta_e - delta_trim = lambda_delta (delta + d_trm), as in (3.1), from the scheduled time on."""
    trim = plant.trim_point.elevator_rad
    plant.schedule_failure(ShortPeriodUncertainty(lambda_delta=0.5, d_trm=-0.1), time=0.5)
    plant.step(0.02)
    assert plant.elevator_rad - trim == pytest.approx(0.02, abs=1e-9)
    while plant.time < 0.5:
        plant.step(0.02)
    plant.step(0.02)
    assert plant.elevator_rad - trim == pytest.approx(0.5 * (0.02 - 0.1), abs=1e-9)


def test_matched_variant_has_the_target_pitch_row(plant: JSBSimPlant) -> None:
    target = ShortPeriodDerivatives()  # the thesis's aircraft, section 3.2
    plant.match_pitch_row(target)
    got = plant.linearise().short_period
    want = (target.M_alpha, target.M_q, target.M_delta)
    assert (got.M_alpha, got.M_q, got.M_delta) == pytest.approx(want, rel=1e-6)
    assert got.L_alpha == pytest.approx(plant.identified.short_period.L_alpha, rel=1e-6)


def test_trim_json_has_the_cli_keys() -> None:
    out = trim_json("B747", 0.3, 1000.0)
    assert {"alpha_rad", "elevator_rad", "throttle", "short_period", "modes"} <= set(out)
    assert set(out["short_period"]) == {"L_alpha", "L_q", "M_alpha", "M_q", "M_delta"}
    assert out["modes"]["phugoid"]["kind"] == "oscillatory"


def test_severe_failure_nominal_diverges_adaptive_tracks(plant: JSBSimPlant) -> None:
    design = make_design(plant)
    nominal = run_jsbsim(plant, design.nominal, DOUBLETS, T_DOUBLETS, (T_FAIL, SEVERE))
    assert int(nominal.diverged[0]) == 1
    assert T_FAIL < float(nominal.t_diverged[0]) < T_DOUBLETS
    fresh = JSBSimPlant("B747")
    fresh.trim(0.3, 1000.0)
    adaptive = run_jsbsim(fresh, design.adaptive, DOUBLETS, T_DOUBLETS, (T_FAIL, SEVERE))
    assert int(adaptive.diverged[0]) == 0
    e = (adaptive.x - adaptive.x_m).sel(state="alpha")[0]
    assert float(np.abs(e.sel(time=slice(T_FAIL, None))).max()) < 0.05  # rad, bounded through the failure
    assert float(np.abs(e.sel(time=slice(T_DOUBLETS - 5.0, None))).max()) < 2e-3  # rad, last 5 s
    assert float(np.abs(adaptive.u).max()) < 0.35  # rad of elevator perturbation
    # the one result builder gives the flight the simulator's metrics, counted from the failure
    met = trajectory_metrics(adaptive, T_FAIL)
    for key in ("error_rms", "error_max", "error_final"):
        assert float(adaptive[key][0]) == pytest.approx(met[key], rel=1e-12), key
    assert float(adaptive.metrics_from[0]) == T_FAIL and float(adaptive.saturated_fraction[0, 0]) == 0.0


def test_figs_3_16_3_17_are_flagged_not_reproduced_on_the_b747(plant: JSBSimPlant) -> None:
    """At 80-85 s the RLAS tracks the design model's adaptive alpha once the window clears the
    switch (below 50 % from 80.5 s on) but not the B747's at any start; the same loop on the B747's
    4-state linearisation (phugoid) loses it too, on its short-period part it does not: the verdict
    row says so and names the phugoid."""
    from vadapt.analysis.rlas import theta_xc_readout
    from vadapt.experiments.chapter3_nonlinear import SQUARE, late_window_check, same_loop_runs
    from vadapt.sim.case import FailureCase
    from vadapt.sim.simulate import simulate

    design = make_design(plant)
    fail0 = design.failure(SEVERE, 0.0)
    t_final = 86.0
    ds_lin = simulate(design.adaptive, SQUARE, [fail0], t_final=t_final, dt=design.dt)
    theta_xc = theta_xc_readout(FailureCase(design.adaptive, (fail0,)), ds_lin, t_final)[:, :3]
    runs = same_loop_runs(design, ds_lin, t_final)
    check = late_window_check(design, runs, fail0, theta_xc)
    assert check["row"][2].startswith("NOT reproduced on the B747")
    assert "phugoid" in check["row"][3]
    assert min(check["b747"]) > 1.0 and max(check["model"][1:]) < 0.5  # starts 80, 80.5, 81, 82 s
    assert min(check["longitudinal"]) > 1.0 and max(check["short_period"][1:]) < 0.5
    # the cause: the B747's alpha error differs from the design model's by most of its size (an
    # independent read of the two trajectories over 80-85 s), from its linearisation's by less
    ad = runs["b747"]
    t = ad.time.values
    w = (t >= 80.0) & (t <= 85.0)
    e_b = (ad.x - ad.x_m).sel(state="alpha")[0].values[w]
    e_m = (ds_lin.x - ds_lin.x_m).sel(state="alpha")[0].values[np.isin(ds_lin.time.values, t[w])]
    assert e_m.size == e_b.size
    assert np.linalg.norm(e_b - e_m) / np.linalg.norm(e_b) == pytest.approx(check["gap"], rel=1e-6)
    assert check["gap"] > 0.5 and check["theta_gap"] < 0.2
    assert check["gap_longitudinal"] < 0.5 * check["gap"]


def test_the_design_law_on_the_longer_linearisation_is_the_design_law(plant: JSBSimPlant) -> None:
    """linearised_case puts the design's law on the 5-state [alpha, q, e_I, V, theta] model; with the
    coupling of V and theta (and the elevator's lift) removed the loop is the design model's beside two
    decoupled states, and the linear simulator's run equals the design model's run (to 1e-12)."""
    from vadapt.experiments.chapter3_nonlinear import SQUARE, design_view, linearised_case
    from vadapt.sim.simulate import simulate

    design = make_design(plant)
    ds = simulate(design.adaptive, SQUARE, [design.failure(SEVERE, 0.0)], t_final=20.0, dt=design.dt)
    case = linearised_case(design, "longitudinal", SEVERE, 0.0, phugoid_coupling=False)
    assert case.loop.plant.state_names == ("alpha", "q", "e_I", "V", "theta")
    long = design_view(simulate(case.loop, SQUARE, list(case.failures), t_final=20.0, dt=design.dt))
    for v in ("x", "x_m", "theta", "u"):
        np.testing.assert_allclose(long[v].values, ds[v].values, rtol=0, atol=1e-12, err_msg=v)
    # with the coupling, the 4-state model's (alpha, q, V, theta) block is the identified linearisation
    A = linearised_case(design, "longitudinal", SEVERE, 0.0).loop.plant.A
    order = [1, 3, 0, 2]  # alpha, q, V, theta in Linearisation's [V, alpha, theta, q]
    np.testing.assert_array_equal(A[np.ix_([0, 1, 3, 4], [0, 1, 3, 4])], design.linear.A[np.ix_(order, order)])
