"""Predicted stability margins (vadapt.analysis.margins) against independent checks, and the
simulated ones against the predicted.

The checks do not reuse the margin code: closed-form loops, the RLAS matrix (2.15), the
characteristic equation with the exact delay and a high-order Pade approximant closed with
python-control; the simulator's exact input delay and input gain at the predicted margins.
"""

from __future__ import annotations

import control as ct
import numpy as np
import pytest
import strict_json
from scipy.optimize import brentq

import vadapt as va
from vadapt.analysis.margins import (
    equilibrium_state,
    from_rest_delay_margin,
    local_delay_margin,
    loop_margins,
    loop_transfer,
    operating_input,
    predicted_margins,
)
from vadapt.analysis.rlas import rlas
from vadapt.campaign import CampaignError
from vadapt.campaign.specs import parse_specs
from vadapt.errors import ModelError

THETA_XC = np.array([[-2.262, 0.0829]])  # fig 2-1's estimate at delta_c = 0.1 rad (vadapt rlas)


@pytest.fixture(scope="module")
def severe():
    return va.load_scenario(va.example("short_period_severe"))


def test_undelayed_closed_loop_is_the_rlas(severe):
    mg = predicted_margins(severe.case, 0.1, THETA_XC)
    eig = rlas(severe.case, 0.1, theta_xc=THETA_XC).eigenvalues
    assert np.allclose(np.sort_complex(mg.adaptive.poles), np.sort_complex(eig), atol=1e-9)
    # the nominal loop alone on the failed plant: A + B Lambda K_x (unstable under the severe failure)
    pl, K = severe.case.final_plant, severe.loop.law.nominal.K_x
    assert np.allclose(np.sort(mg.nominal.poles.real), np.sort(np.linalg.eigvals(pl.A + pl.B * pl.Lambda @ K).real))
    assert not mg.nominal.stable and mg.nominal.delay_margin_s is None


def test_delay_margin_puts_a_pair_on_the_imaginary_axis(severe):
    mg = predicted_margins(severe.case, 0.1, THETA_XC)
    tau, w = mg.adaptive.delay_margin_s, mg.adaptive.crossovers[0].frequency_rad_s
    assert 0.3 < tau < 0.6
    L = mg.loop
    # characteristic equation with the exact delay at the crossover
    residual = abs(1.0 + complex(L(1j * w)) * np.exp(-1j * w * tau))
    assert residual < 1e-9

    # a 14th-order Pade delay closed with python-control: a pair at +/- j w, and stable just below tau
    def poles(t):
        num, den = ct.pade(t, 14)
        return ct.feedback(ct.series(ct.tf(num, den), L), 1).poles()

    p = poles(tau)
    k = np.argmin(np.abs(p - 1j * w))
    assert abs(p[k].real) < 1e-6 and abs(p[k].imag - w) < 1e-6
    assert poles(0.99 * tau).real.max() < 0 < poles(1.01 * tau).real.max()


def test_closed_form_loops():
    """L = diag(k1/s, k2/s): PM 90 deg at w = k, delay margin pi/(2k), disk alpha = 2 (|S - 1/2| = 1/2)."""
    L = ct.ss(np.zeros((2, 2)), np.eye(2), np.diag([1.0, 2.0]), np.zeros((2, 2)),
              inputs=["du_p_a", "du_p_b"], outputs=["du_a", "du_b"])  # fmt: skip
    mg = loop_margins(L, "test")
    assert mg.stable
    rows = {c.channel: c for c in mg.crossovers}
    assert rows["a"].frequency_rad_s == pytest.approx(1.0) and rows["b"].frequency_rad_s == pytest.approx(2.0)
    assert rows["a"].phase_margin_deg == pytest.approx(90.0)
    assert mg.delay_margin_s == pytest.approx(np.pi / 4)
    assert mg.disk["alpha"] == pytest.approx(2.0, rel=1e-6)
    assert mg.gain_margin_db == np.inf


@pytest.mark.parametrize("phi", [0.3, 0.5, 1.0])
def test_uniform_delay_margin_when_two_loci_cross_at_once(phi):
    """L = R(phi) / s (R a rotation): the eigenvalues e^{+/- j phi} / s both reach |l| = 1 at w = 1 rad/s;
    det(I + L(j) e^{-j tau}) = 0 needs j e^{j tau} = -e^{+/- j phi}, tau = pi/2 -/+ phi: the margin is
    pi/2 - phi (the locus nearer -1). One eigenvalue per crossing gave pi/2 + phi for phi = 0.3, 0.5."""
    R = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    L = ct.ss(np.zeros((2, 2)), np.eye(2), R, np.zeros((2, 2)), inputs=["du_p_a", "du_p_b"],
              outputs=["du_a", "du_b"])  # fmt: skip
    mg = loop_margins(L, "test")
    assert mg.delay_margin_all_inputs_s == pytest.approx(np.pi / 2 - phi, rel=1e-9)
    num, den = ct.pade(0.99 * (np.pi / 2 - phi), 10)
    delay = ct.append(ct.tf2ss(ct.tf(num, den)), ct.tf2ss(ct.tf(num, den)))
    assert ct.feedback(ct.series(delay, L), np.eye(2)).poles().real.max() < 0  # stable just below it
    num, den = ct.pade(1.01 * (np.pi / 2 - phi), 10)
    delay = ct.append(ct.tf2ss(ct.tf(num, den)), ct.tf2ss(ct.tf(num, den)))
    assert ct.feedback(ct.series(delay, L), np.eye(2)).poles().real.max() > 0  # unstable just above


def test_uniform_delay_margin_with_two_crossings_in_one_grid_interval():
    """L = diag(1/s, 1.01/s): crossovers 1 and 1.01 rad/s, margins pi/2 and pi/2.02 s, both inside one
    interval of the 400-point grid (0.988-1.023 rad/s). Stopping at the first crossing gave pi/2, more
    than the loop-at-a-time margin the same-delay margin can never exceed."""
    L = ct.ss(np.zeros((2, 2)), np.eye(2), np.diag([1.0, 1.01]), np.zeros((2, 2)), inputs=["du_p_a", "du_p_b"],
              outputs=["du_a", "du_b"])  # fmt: skip
    mg = loop_margins(L, "test")
    assert mg.delay_margin_all_inputs_s == pytest.approx(np.pi / 2.02, rel=1e-9)
    assert mg.delay_margin_s == pytest.approx(np.pi / 2.02, rel=1e-9)


def test_uniform_delay_margin_when_one_locus_leaves_as_another_enters():
    """L = diag(l1, l2), l1 = 2 / (s (s + 1)) (crossover w1 = sqrt((sqrt(17) - 1) / 2), margin
    (pi - pi/2 - atan(w1)) / w1 = 0.5401 s) and l2 a lightly damped peak whose modulus rises through 1
    at 1.004 w1: within one grid interval l1 leaves the unit circle as l2 enters it, so the count of
    eigenvalues outside it does not change. L is diagonal: the same delay at both inputs has the
    smaller channel margin. Following the count alone gave 1.03 s, about twice the margin."""
    s = ct.tf("s")
    w1 = np.sqrt((np.sqrt(17.0) - 1.0) / 2.0)
    peak = lambda wp: 0.5 * (s**2 + wp * s + wp**2) / (s**2 + 0.1 * wp * s + wp**2)  # noqa: E731
    rising = lambda wp: brentq(lambda w: abs(peak(wp)(1j * w)) - 1.0, 0.3 * wp, wp)  # noqa: E731
    wp = brentq(lambda wp: rising(wp) - 1.004 * w1, 1.0, 3.0)
    L = ct.append(ct.ss(2 / (s * (s + 1))), ct.ss(peak(wp)))
    L.input_labels, L.output_labels = ["du_p_a", "du_p_b"], ["du_a", "du_b"]
    mg = loop_margins(L, "test")
    expected = (np.pi / 2 - np.arctan(w1)) / w1
    assert mg.delay_margin_s == pytest.approx(expected, rel=1e-9)
    assert mg.delay_margin_all_inputs_s == pytest.approx(expected, rel=1e-9)


def _scalar_mrac_closed_form(r_c: float, theta_xc: float) -> tuple[float, float]:
    """Crossover (rad/s) and delay margin (s) of Astrom & Wittenmark's example 5.7 by hand.

    Plant ``x' = -x + 0.5 u`` (a = -1, b = 0.5), reference ``x_m' = -2 x_m + 2 r`` (x_mc = r_c),
    ``P = Q / (2 |a_m|) = 1``, ``B_s = 1``, k_x and k_r adapted with Gamma = 1: ``gamma = x_mc^2 +
    r_c^2``, ``k_eq = k_x* + theta_xc = -2 + theta_xc``. With the delay the characteristic
    equation is ``s (s - a) = b e^{-s tau} (k_eq s - gamma)``; at ``s = j w`` the moduli give
    ``W^2 + (a^2 - b^2 k_eq^2) W - b^2 gamma^2 = 0`` in ``W = w^2`` and the phases ``tau``.
    """
    a, b = -1.0, 0.5
    gamma, k_eq = 2.0 * r_c**2, -2.0 + theta_xc
    c1 = a * a - b * b * k_eq * k_eq
    w = np.sqrt((-c1 + np.sqrt(c1 * c1 + 4 * b * b * gamma * gamma)) / 2)
    s = 1j * w
    return w, float(np.remainder(-np.angle(s * (s - a) / (b * (k_eq * s - gamma))), 2 * np.pi) / w)


@pytest.mark.parametrize(("r_c", "theta_xc"), [(1.0, 0.0), (2.0, 0.0), (1.0, 0.5), (0.5, -1.0), (3.0, 1.2)])
def test_scalar_mrac_margins_against_the_closed_form(r_c, theta_xc):
    sc = va.load_scenario(va.example("mrac_astrom_wittenmark"))
    mg = predicted_margins(sc.case, r_c, [[theta_xc]]).adaptive
    w, tau = _scalar_mrac_closed_form(r_c, theta_xc)
    assert mg.stable
    assert mg.crossover_rad_s == pytest.approx(w, rel=1e-9)
    assert mg.delay_margin_s == pytest.approx(tau, rel=1e-9)
    # L = 0.5 (gamma - k_eq s) / (s (s + 1)) with k_eq < 0: its phase stays above -180 deg, so no
    # gain (reduction or increase) destabilises; at r_c = 1, theta_xc = 0 it is exactly L = 1/s.
    # The adaptive integrator's pole at s = 0 is no phase crossover (it gave -325 dB at 0 rad/s).
    assert mg.gain_margin_db == np.inf and mg.gain_margin_range_db == (None, None)
    if (r_c, theta_xc) == (1.0, 0.0):
        assert mg.phase_margin_deg == pytest.approx(90.0) and tau == pytest.approx(np.pi / 2)


def test_transport_loop_is_the_rlas_without_its_zero_modes():
    sc = va.load_scenario(va.example("transport_failure1"))
    dc = [0.0, 0.01, 0.0, 0.0]
    L = ct.minreal(loop_transfer(sc.case, dc), verbose=False)
    cl = np.sort_complex(ct.feedback(L, np.eye(L.ninputs)).poles())
    eig = rlas(sc.case, dc).eigenvalues
    eig = np.sort_complex(eig[np.abs(eig) > 1e-8])
    assert cl.size == eig.size == 10
    assert np.allclose(cl, eig, atol=1e-8)


def test_bad_input(severe):
    with pytest.raises(ModelError, match="theta_xc needs 2"):
        predicted_margins(severe.case, 0.1, [[1.0, 2.0, 3.0]])
    # the transport (rank(B Lambda) = 5 < 10): the throttles' command on the asymptote is the simulated gains'
    from vadapt.analysis.rlas import estimate_theta_xc

    tp = va.load_scenario(va.example("transport_failure1"))
    est = estimate_theta_xc(tp.case, [0.0, 0.1, 0.0, 0.0], dt=tp.dt)
    assert est.saturated == ("t1", "t2", "t3", "t4")
    with pytest.raises(ModelError, match="saturates input t1"):
        predicted_margins(tp.case, [0.0, 0.1, 0.0, 0.0], est.theta_xc, theta_eq=est.theta_end)
    assert "t1, t2, t3, t4, e1" in predicted_margins(tp.case, [0.0, 0.1, 0.0, 0.0]).saturation_note
    with pytest.raises(CampaignError, match=r"specs\.m\.required_s"):
        parse_specs({"m": {"kind": "margin", "required_s": -0.1}}, [])
    with pytest.raises(CampaignError, match=r"specs\.m\.required_s"):
        parse_specs({"m": {"kind": "margin"}}, [])


def test_margin_spec(severe):
    from vadapt.campaign.specs import Trace

    (spec,) = parse_specs({"m": {"kind": "margin", "required_s": 0.1, "theta_xc": "zero"}}, [])
    trace = Trace(severe, np.zeros(1), {}, 0.0, 1.0, np.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 1e3)
    ev = spec.evaluate(trace)
    expected = predicted_margins(severe.case, 0.1).adaptive.delay_margin_s - 0.1
    assert ev.robustness == pytest.approx(expected) and "delay margin" in ev.detail


def test_cli(severe, capsys):
    from typer.testing import CliRunner

    from vadapt.cli import app

    path = str(va.example("short_period_severe"))
    res = CliRunner().invoke(app, ["margins", path, "--json", "--theta-xc", "-2.262,0.0829"])
    assert res.exit_code == 0, res.output
    out = strict_json.loads(res.stdout)
    for key in ("crossover_rad_s", "phase_margin_deg", "gain_margin_db", "delay_margin_s", "disk_margin",
                "nominal", "simulated"):  # fmt: skip
        assert key in out
    assert out["nominal"]["stable"] is False
    sim = out["simulated"]
    assert sim["delay_margin_local_s"] == pytest.approx(out["delay_margin_s"], rel=0.02)
    assert 0 < sim["delay_margin_from_rest_s"] < sim["delay_margin_local_s"]
    res = CliRunner().invoke(app, ["margins", path, "--theta-xc", "-2.262,0.0829"])
    assert res.exit_code == 0 and "time-delay margin" in res.output and " s " in res.output
    text = " ".join(res.output.split())  # the console wraps lines
    assert "from rest" in text and "% vs predicted" in text
    res = CliRunner().invoke(app, ["margins", path, "--delta-c", "0.1,2"])
    assert res.exit_code == 2 and "--delta-c" in res.output


def test_lq_loop_has_the_guaranteed_margins(severe):
    """Before the failure the nominal LQ loop (3.4)-(3.5) has Kalman's margins: PM >= 60 deg, GM in [-6 dB, inf)."""
    mg = loop_margins(loop_transfer(va.FailureCase(severe.loop), 0.1, adaptive=False), "nominal")
    assert mg.stable
    assert mg.phase_margin_deg >= 60.0
    lower, upper = mg.gain_margin_range_db
    assert upper is None and (lower is None or lower <= -20 * np.log10(2.0))


def test_severity_scaling_ends_at_the_severe_failure(severe):
    from vadapt.experiments.margins import at_severity

    full, none = at_severity(1.0).case.final_plant, at_severity(0.0).case.final_plant
    assert np.allclose(full.A, severe.case.final_plant.A) and np.allclose(full.Lambda, [0.7])
    assert np.allclose(none.A, severe.loop.plant.A) and np.allclose(none.Lambda, [1.0])


def test_gain_margin_is_where_a_gain_destabilises(severe):
    mg = predicted_margins(severe.case, 0.1, THETA_XC)
    g = 10 ** (mg.adaptive.gain_margin_db / 20)  # a reduction: the plant is open-loop unstable
    assert mg.adaptive.gain_margin_db < 0 and mg.adaptive.gain_margin_range_db[1] is None

    def worst(k):
        return ct.feedback(k * mg.loop, 1).poles().real.max()

    assert worst(1.01 * g) < 0 < worst(0.99 * g)
    assert worst(100.0) < 0  # no upper limit


def test_simulated_local_delay_margin_agrees_with_the_prediction(severe):
    """Section 3.4 severe case at delta_c = 0.1 rad: the bisected delay (exact delay line, batched runs)
    at which a perturbation of the asymptote stops decaying is the predicted margin within 2 %."""
    tau = predicted_margins(severe.case, 0.1, THETA_XC).adaptive.delay_margin_s
    loc = local_delay_margin(severe.case, 0.1, THETA_XC, dt=severe.dt, tau_guess=tau)
    assert loc.margin_s == pytest.approx(tau, rel=0.02)
    assert loc.dt_s <= 0.01 * tau and loc.runs <= 6


def test_equilibrium_is_one_of_the_delayed_loop(severe):
    """On the asymptote with the operating input held before t = tau, the delayed loop does not move."""
    from vadapt.sim.closed_loop import ClosedLoop

    loop = ClosedLoop(severe.case.final_plant, severe.loop.law)
    y0 = equilibrium_state(severe.case, 0.1, THETA_XC)
    ds = va.simulate(loop, va.Constant(0.1), t_final=2.0, dt=severe.dt, y0=y0, input_delay=0.3,
                     input_hold=operating_input(severe.case, np.array([0.1])))  # fmt: skip
    assert np.abs(ds.x[0].values - y0[:2]).max() < 1e-12
    assert np.abs(ds.theta[0, -1].values.ravel() - y0[6:10]).max() < 1e-12


def test_input_gain_at_the_predicted_gain_margin(severe):
    """The loop gain scaled by the input gain: 2 % inside the predicted gain margin a perturbation of the
    asymptote decays, 2 % outside it grows."""
    from vadapt.sim.closed_loop import ClosedLoop

    g = 10 ** (predicted_margins(severe.case, 0.1, THETA_XC).adaptive.gain_margin_db / 20)  # < 1
    loop = ClosedLoop(severe.case.final_plant, severe.loop.law)
    y0 = equilibrium_state(severe.case, 0.1, THETA_XC)
    y0[:2] += 1e-5
    ds = va.simulate(loop, va.Constant(0.1), t_final=60.0, dt=severe.dt, y0=y0,
                     input_gain=[[1.02 * g], [0.98 * g]], save_every=4)  # fmt: skip
    e = np.linalg.norm((ds.x - ds.x_m).values, axis=2)
    t = ds.time.values
    mid, late = e[:, (t >= 20) & (t < 40)].max(axis=1), e[:, t >= 40].max(axis=1)
    assert late[0] < mid[0] and late[1] > mid[1]


def test_from_rest_margin_search_is_consistent(severe):
    """From rest the severe case loses its margin by diverging within the horizon: at the margin found the
    run stays bounded, one step (of the search) more diverges; far below the local margin."""
    tau = predicted_margins(severe.case, 0.1, THETA_XC).adaptive.delay_margin_s
    fr = from_rest_delay_margin(severe, tau_guess=tau)
    assert 0.0 < fr.margin_s < tau
    ds = va.simulate(severe.loop, severe.command, list(severe.failures), t_final=severe.t_final, dt=fr.dt_s,
                     input_delay=[fr.margin_s, fr.margin_s + fr.dt_s], save="metrics")  # fmt: skip
    assert ds.diverged.values.tolist() == [0, 1]


def test_simulated_local_margin_about_the_sigma_leak_equilibrium(tmp_path):
    """With sigma-modification the asymptote is the leak's own (e != 0); the simulated local margin about
    it agrees with the prediction about it."""
    text = va.example("short_period_severe").read_text()
    path = tmp_path / "sigma.toml"
    gamma = "Gamma = [100.0, 100.0, 100.0, 1.0]"
    path.write_text(text.replace(gamma, f'{gamma}\nmodification = "sigma"\nsigma = 0.002'))
    sc = va.load_scenario(path)
    tau = predicted_margins(sc.case, 0.1).adaptive.delay_margin_s
    loc = local_delay_margin(sc.case, 0.1, dt=sc.dt, tau_guess=tau)
    assert loc.margin_s == pytest.approx(tau, rel=0.02)


def _redundant_case(Gamma_u, Lambda, u_max):
    """x' = -x + [1, 1] Lambda u (two actuators on one state), x_m' = -2 x_m + 2 r, no nominal loop,
    rectangular limits +/- u_max, the failure ``Lambda`` from t = 0: rank(B Lambda) = 1 < m = 2."""
    from vadapt.control.saturation import saturation

    plant = va.linear_plant([[-1.0]], [[1.0, 1.0]])
    ref = va.ReferenceModel([[-2.0]], [[2.0]])
    gains = va.adaptive_gains(B_s=plant.B, n_commands=1, Q=1.0, Gamma=[10.0, 10.0, 10.0], Gamma_u=Gamma_u)
    sat = saturation("rectangular", 2, u_min=-np.asarray(u_max), u_max=u_max)
    return va.FailureCase(va.closed_loop(plant, va.adaptive_law(ref, gains, None, sat)),
                          [va.ParameterChange(0.0, Lambda=Lambda)])  # fmt: skip


def test_saturation_check_with_a_dead_actuator_follows_the_simulation():
    """Actuator 2 dead (Lambda = [1, 0]) and Gamma_u = diag(1, 3): Theta* (minimum norm) gives u2 no
    command, but the law moves row 2 by 3 times row 1 (both see s = P e), so from Theta(0) = 0 on the
    asymptote u2 = 3 u1 = 3 r (u1 = r: x_mc = r, x' = -x + u1 = 0). At r = 0.5 the simulation clips u2
    (1.5 > 1) where Theta* alone said inside: the check says so once given the simulated gains, and
    without them says that u2 was not checked; at r = 0.3 (u2 = 0.9) it passes with u = [0.3, 0.9]."""
    from vadapt.analysis.margins import free_inputs
    from vadapt.analysis.rlas import estimate_theta_xc

    case = _redundant_case([1.0, 3.0], [1.0, 0.0], [1.0, 1.0])
    assert free_inputs(case) == (1,)
    np.testing.assert_allclose(operating_input(case, np.array([0.5])), [0.5, 0.0], atol=1e-12)  # Theta*'s
    est = estimate_theta_xc(case, 0.5, dt=0.01)
    assert est.converged and est.saturated == ("u2",)  # the simulation clips u2
    np.testing.assert_allclose(est.theta_end[1], 3.0 * est.theta_end[0], rtol=1e-9)
    np.testing.assert_allclose(operating_input(case, np.array([0.5]), est.theta_end), [0.5, 1.5], rtol=1e-6)
    with pytest.raises(ModelError, match=r"saturates input u2 \(u = 1.5, limits \[-1, 1\]\)"):
        predicted_margins(case, 0.5, est.theta_xc, theta_eq=est.theta_end)
    blind = predicted_margins(case, 0.5, est.theta_xc)
    assert (
        "rank(B Lambda) = 1 < m = 2" in blind.saturation_note
        and "of u2 is set by the transient" in blind.saturation_note
    )
    assert blind.as_dict()["saturation_check"] == blind.saturation_note
    assert blind.unchecked_inputs == (1,)  # Theta*'s u2 = 0 is not the asymptote's 1.5: not reported as one
    assert blind.as_dict()["operating_input"] == [pytest.approx(0.5, abs=1e-12), None]
    est = estimate_theta_xc(case, 0.3, dt=0.01)
    assert est.saturated == ()
    mg = predicted_margins(case, 0.3, est.theta_xc, theta_eq=est.theta_end)
    np.testing.assert_allclose(mg.operating_input, [0.3, 0.9], rtol=1e-6)
    assert mg.saturation_note == "" and mg.adaptive.stable
    # the local simulated margin starts on that asymptote: held there without a perturbation
    from vadapt.sim.closed_loop import ClosedLoop

    y0 = equilibrium_state(case, 0.3, est.theta_xc, est.theta_end)
    loop = ClosedLoop(case.final_plant, case.loop.law)
    ds = va.simulate(loop, va.Constant(0.3), t_final=2.0, dt=0.01, y0=y0)
    np.testing.assert_allclose(ds.u_c[0].values, np.tile([0.3, 0.9], (ds.time.size, 1)), rtol=1e-6)
    assert np.abs(ds.x[0].values - 0.3).max() < 1e-12


def test_margin_spec_is_not_verified_where_free_inputs_go_unchecked():
    """The dead actuator above at r = 0.5: the loop converges to u2 = 3 r = 1.5, beyond its limit 1
    (the closed form of the test above). With the fig 2-1 run for the converged gains cut short by
    the step limit, the campaign ``margin`` spec cannot check u2: it gave the delay margin of the
    unclipped loop as a pass, with a note. It is not verified (NaN: a failing verdict, the reason
    in the detail); with the gains known the saturation is found; at r = 0.3 (u2 = 0.9) it passes
    with the margin ``predicted_margins`` gives at those gains."""
    import math
    from types import SimpleNamespace

    from vadapt.analysis.margins import converged_gains
    from vadapt.campaign.specs import DelayMargin
    from vadapt.limits import Limits, using

    case = _redundant_case([1.0, 3.0], [1.0, 0.0], [1.0, 1.0])
    spec, sc, theta = DelayMargin("dm", required_s=0.01, theta_xc="zero"), SimpleNamespace(case=case), np.zeros((2, 1))
    with using(Limits(max_steps=300)):  # runs of at most 3 s at dt = 0.01 s: the iteration stops unconverged
        cut = converged_gains(case, 0.5, dt=0.01)
    assert cut[0] is None and "did not converge" in cut[1] and "step limit" in cut[1]
    row = spec._judge(sc, ([0.5], theta, {}), cut)
    assert math.isnan(row.robustness), row
    assert row.detail.startswith("not verified: the fig 2-1 run that gives the converged gains did not converge")
    assert "of u2 is set by the transient" in row.detail
    assert "(unchecked: delay margin, same delay at every input " in row.detail
    row = spec._judge(sc, ([0.5], theta, {}), converged_gains(case, 0.5, dt=0.01))
    assert math.isnan(row.robustness) and "saturates input u2 (u = 1.5" in row.detail
    gains = converged_gains(case, 0.3, dt=0.01)
    row = spec._judge(sc, ([0.3], theta, {}), gains)
    mg = predicted_margins(case, 0.3, theta, theta_eq=gains[0]).adaptive
    assert row.robustness == mg.delay_margin_all_inputs_s - 0.01 > 0 and "not verified" not in row.detail


def test_saturation_check_of_redundant_actuators_follows_the_simulation():
    """Both actuators healthy (rank 1 < 2: the same column), Gamma_u = diag(1, 1e-3): Theta*'s
    minimum-norm split is u = [r/2, r/2], which at r = 0.8 puts u2 = 0.4 beyond its 0.3 limit, while the
    law moves row 2 by 1e-3 times row 1, so the asymptote has u2 = 1e-3 u1 and u1 + u2 = r:
    u = [r, 1e-3 r] / 1.001, inside. The simulated gains give that; Theta* alone checks neither."""
    from vadapt.analysis.margins import free_inputs
    from vadapt.analysis.rlas import estimate_theta_xc

    case = _redundant_case([1.0, 1e-3], [1.0, 1.0], [1.0, 0.3])
    assert free_inputs(case) == (0, 1)
    np.testing.assert_allclose(operating_input(case, np.array([0.8])), [0.4, 0.4], rtol=1e-12)
    est = estimate_theta_xc(case, 0.8, dt=0.01)
    assert est.converged and est.saturated == ()
    mg = predicted_margins(case, 0.8, est.theta_xc, theta_eq=est.theta_end)
    np.testing.assert_allclose(mg.operating_input, np.array([0.8, 0.8e-3]) / 1.001, rtol=1e-6)
    assert mg.saturation_note == ""
    assert "of u1, u2 is set by the transient" in predicted_margins(case, 0.8, est.theta_xc).saturation_note


def test_elliptical_limit_with_a_free_input():
    """The elliptical limit couples every input, so with input 2 free and no converged gains it is not
    checked at all (the note says so); with the gains of the closed form above (row 2 = 3 x row 1,
    row 1 = Theta*_1 = [-1, 2, 0]) the command [0.5, 1.5] lies outside the unit ellipse and is refused."""
    from vadapt.control.saturation import saturation

    plant = va.linear_plant([[-1.0]], [[1.0, 1.0]])
    gains = va.adaptive_gains(B_s=plant.B, n_commands=1, Q=1.0, Gamma=[10.0, 10.0, 10.0], Gamma_u=[1.0, 3.0])
    law = va.adaptive_law(va.ReferenceModel([[-2.0]], [[2.0]]), gains, None,
                          saturation("elliptical", 2, u_max=[1.0, 1.0]))  # fmt: skip
    case = va.FailureCase(va.closed_loop(plant, law), [va.ParameterChange(0.0, Lambda=[1.0, 0.0])])
    np.testing.assert_allclose(case.theta_star, [[-1.0, 2.0, 0.0], [0.0, 0.0, 0.0]], atol=1e-12)
    note = predicted_margins(case, 0.5).saturation_note
    assert "of u2 is set by the transient" in note and "the elliptical limit was not checked" in note
    theta_eq = np.array([[-1.0, 2.0, 0.0], [-3.0, 6.0, 0.0]])
    np.testing.assert_allclose(operating_input(case, np.array([0.5]), theta_eq), [0.5, 1.5], rtol=1e-12)
    with pytest.raises(ModelError, match="lies on the elliptical limit"):
        predicted_margins(case, 0.5, theta_eq=theta_eq)
    assert predicted_margins(case, 0.2, theta_eq=theta_eq).saturation_note == ""  # [0.2, 0.6]: inside


DEAD_ACTUATOR = """name = "x' = -x + [1, 1] Lambda u, actuator 2 dead"
[plant]
model = "linear"
A = [[-1.0]]
B = [[1.0, 1.0]]
state_units = ["1"]
input_units = ["1", "1"]
saturation = "rectangular"
u_max = [1.0, 1.0]
[reference]
A_m = [[-2.0]]
B_m = [[2.0]]
command_names = ["r"]
command_units = ["1"]
[adaptive]
Q = 1.0
Gamma = 10.0
Gamma_u = [1.0, 3.0]
[command]
kind = "constant"
value = 0.3
[simulation]
t_final = 20.0
dt = 0.01
[[failures]]
time = 0.0
Lambda = [1.0, 0.0]
"""


def test_cli_with_given_theta_xc_checks_the_free_inputs(tmp_path):
    """The dead-actuator case above as a scenario file, theta_xc given (--theta-xc 0,0, no fig 2-1
    iteration for it): u2's command on the asymptote is 3 u1 = 3 r (closed form above), which the
    fig 2-1 run's converged gains give. At r = 0.5 (u2 = 1.5 > 1) margins refuse the operating point
    (exit 2; Theta* alone said u2 = 0, inside), at r = 0.3 they check u = [0.3, 0.9] and say so."""
    from typer.testing import CliRunner

    from vadapt.cli import app

    path = tmp_path / "dead.toml"
    path.write_text(DEAD_ACTUATOR)

    def run(*args: str):
        return CliRunner().invoke(app, ["margins", str(path), "--theta-xc", "0,0", "--no-simulated", *args])

    res = run("--json", "--delta-c", "0.5")
    assert res.exit_code == 2 and "saturates input u2 (u = 1.5, limits [-1, 1])" in res.output
    res = run("--json", "--delta-c", "0.3")
    assert res.exit_code == 0, res.output
    out = strict_json.loads(res.stdout)
    np.testing.assert_allclose(out["operating_input"], [0.3, 0.9], rtol=1e-6)
    assert out["saturation_check"] == "every input's limits checked at the operating input"
    assert out["theta_xc"] == [0.0, 0.0] and out["theta_xc_source"] == "--theta-xc"
    assert out["theta_eq_source"] == (
        "end of the fig 2-1 run (for the saturation check only; theta_xc from --theta-xc)"
    )
    res = run("--delta-c", "0.3")
    assert res.exit_code == 0 and "warning" not in res.output
    # rank(B Lambda) = m (the short period): Theta* fixes the command, no run for the gains, no theta_eq
    res = CliRunner().invoke(app, ["margins", str(va.example("short_period_severe")), "--theta-xc", "-2.262,0.0829",
                                   "--no-simulated", "--json"])  # fmt: skip
    assert res.exit_code == 0 and strict_json.loads(res.stdout)["theta_eq_source"] is None


def test_transport_row_checks_every_input_at_the_converged_gains():
    """The summary's transport row: failure 1 (rank(B Lambda) = 5 < 10, every input free), delta_c =
    0.01 on E. Its converged gains give an asymptote command that a simulation of the constant command
    twice as long as the fig 2-1 run ends at (within 1e-3, against at least 0.2 to any limit), unclipped,
    so every input's limits are checked; the margins are theta_xc = 0's as without them (the linearised
    loop is the same on every point of the family, B Lambda nu = 0)."""
    from vadapt.analysis.margins import converged_gains
    from vadapt.analysis.rlas import estimate_theta_xc

    tp = va.load_scenario(va.example("transport_failure1"))
    dc = [0.0, 0.01, 0.0, 0.0]
    theta_eq, why = converged_gains(tp.case, dc, dt=tp.dt)
    assert why == "" and theta_eq.shape == (10, 10)
    mg = predicted_margins(tp.case, dc, theta_eq=theta_eq)
    assert mg.saturation_note == "" and mg.as_dict()["saturation_check"].startswith("every input's limits checked")
    horizon = 2.0 * estimate_theta_xc(tp.case, dc, dt=tp.dt).history[-1]["t_final_s"]
    ds = va.simulate(tp.loop, va.Constant(dc), list(tp.case.failures), t_final=horizon, dt=tp.dt).isel(scenario=0)
    u_c = ds.u_c.isel(time=-1).values
    np.testing.assert_allclose(u_c, mg.operating_input, rtol=0, atol=1e-3)
    assert np.array_equal(ds.u.isel(time=-1).values, u_c)  # not clipped
    sat = tp.loop.law.saturation
    assert np.all(u_c - sat.u_min > 0.2) and np.all(sat.u_max - u_c > 0.2)
    blind = predicted_margins(tp.case, dc)
    assert "were not checked" in blind.saturation_note
    assert mg.adaptive.delay_margin_s == pytest.approx(blind.adaptive.delay_margin_s, rel=1e-12)


def test_margin_spec_judges_the_same_delay_at_every_input_and_names_its_crossover():
    """Transport after failure 1, delta_c = 0.01 on E, theta_xc = 0 (docs/margins.md): the spec judges
    the same delay at every input, which a 10th-order Pade delay on all ten inputs brackets (stable at
    0.99 of it, unstable at 1.01), and its detail's loop-at-a-time margin is the one of the crossover
    it names, tau = PM / w_c (PM in rad); t1's margin with t4's crossover and phase margin did not meet it."""
    import dataclasses
    import re

    from vadapt.campaign.specs import Trace

    tp = va.load_scenario(va.example("transport_failure1"))
    dc = (0.0, 0.01, 0.0, 0.0)
    sc = dataclasses.replace(tp, rlas=dataclasses.replace(tp.rlas, delta_c=dc))
    (spec,) = parse_specs({"m": {"kind": "margin", "required_s": 0.04, "theta_xc": "zero"}}, [])
    ev = spec.evaluate(Trace(sc, np.zeros(1), {}, 0.0, 1.0, np.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 1e3))
    tau = ev.robustness + 0.04
    L = ct.minreal(predicted_margins(sc.case, list(dc)).loop, verbose=False)

    def worst_pole(t: float) -> float:
        num, den = ct.pade(t, 10)
        delay = ct.append(*[ct.tf2ss(ct.tf(num, den))] * 10)
        return float(ct.feedback(ct.series(delay, L), np.eye(10)).poles().real.max())

    assert worst_pole(0.99 * tau) < 0 < worst_pole(1.01 * tau)
    num = r"([-\d.e+]+)"
    got = re.search(
        rf"loop at a time {num} s at (\w+)'s gain crossover {num} rad/s \(phase margin {num} deg", ev.detail
    )
    assert got is not None, ev.detail
    dm, w, pm = float(got[1]), float(got[3]), float(got[4])
    assert dm == pytest.approx(np.deg2rad(pm % 360.0) / w, rel=2e-3)
    assert tau < dm and f"same delay at every input {tau:.4g} s" in ev.detail


def test_margin_spec_without_a_gain_crossover_says_unbounded(severe, monkeypatch):
    """L = 0.5 / (s + 1): |L| <= 0.5, no gain crossover, the closed loop stable (pole -1.5): the delay
    margin is unbounded, and the spec says so instead of formatting a missing crossover."""
    from types import SimpleNamespace

    import vadapt.analysis.margins as margins
    from vadapt.campaign.specs import Trace

    L = ct.ss([[-1.0]], [[1.0]], [[0.5]], [[0.0]], inputs=["du_p_a"], outputs=["du_a"])
    mg = loop_margins(L, "adaptive")
    assert mg.stable and mg.crossovers == () and mg.delay_margin_s == np.inf
    monkeypatch.setattr(margins, "predicted_margins", lambda *a, **k: SimpleNamespace(adaptive=mg, saturation_note=""))
    (spec,) = parse_specs({"m": {"kind": "margin", "required_s": 0.1, "theta_xc": "zero"}}, [])
    ev = spec.evaluate(Trace(severe, np.zeros(1), {}, 0.0, 1.0, np.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 1e3))
    assert ev.robustness == np.inf and ev.detail == "delay margin unbounded (no gain crossover)"


def test_cli_margins_with_unchecked_free_inputs_are_not_verified(tmp_path):
    """The dead actuator at r = 0.5, theta_xc given, the fig 2-1 run for the converged gains cut short
    by --max-steps 300: u2 goes unchecked, while the loop converges to u2 = 3 r = 1.5, beyond its
    limit 1 (closed form above), so the linearised loop's margins are those of a loop that clips.
    They were printed with a yellow warning. Now the adaptive loop's are not verified: withheld (null
    in JSON, the values kept apart under unchecked_margins; "not verified" in its column of the table),
    with the reason, as the campaign's margin spec reports them; --unchecked-limits prints them, still
    marked not verified. The nominal loop alone has no adaptive gains, so no free inputs: its margins
    stay. With every input checked (r = 0.3) the margins are verified."""
    from typer.testing import CliRunner

    from vadapt.cli import app

    path = tmp_path / "dead.toml"
    path.write_text(DEAD_ACTUATOR.replace("t_final = 20.0", "t_final = 2.0"))

    def run(*args: str):
        res = CliRunner().invoke(app, ["--max-steps", "300", "margins", str(path), "--theta-xc", "0,0",
                                       "--no-simulated", "--delta-c", "0.5", *args])  # fmt: skip
        assert res.exit_code == 0, res.output
        return res

    out = strict_json.loads(run("--json").stdout)
    assert out["verified"] is False and out["not_verified"].startswith("not verified: the fig 2-1 run")
    assert "of u2 is set by the transient" in out["not_verified"]
    keys = ("stable", "delay_margin_s", "delay_margin_all_inputs_s", "phase_margin_deg", "gain_margin_db")
    assert all(out[k] is None for k in keys) and out["nominal"]["stable"] is True
    assert out["operating_input"][1] is None  # u2's: set by the transient, not by Theta*
    unchecked = out["unchecked_margins"]
    assert unchecked["stable"] is True and unchecked["delay_margin_s"] > 0
    table = run().output
    assert "NOT VERIFIED" in table and "--unchecked-limits" in table
    row = next(line for line in table.splitlines() if "time-delay margin" in line)
    assert row.count("not verified") == 1 and "unbounded" in row, row  # the nominal loop's stays
    shown = strict_json.loads(run("--json", "--unchecked-limits").stdout)
    assert shown["verified"] is False and shown["delay_margin_s"] == unchecked["delay_margin_s"]
    assert "NOT VERIFIED" in run("--unchecked-limits").output
    res = CliRunner().invoke(app, ["margins", str(path), "--theta-xc", "0,0", "--no-simulated", "--delta-c", "0.3",
                                   "--json"])  # fmt: skip
    out = strict_json.loads(res.stdout)
    assert res.exit_code == 0 and out["verified"] is True and out["delay_margin_s"] > 0
    assert "not_verified" not in out and "unchecked_margins" not in out
    assert None not in out["operating_input"]
