"""Re-convergence after a failure: one definition (window to the next command change), hand cases."""

from __future__ import annotations

import numpy as np
import pytest

from vadapt.analysis.reconvergence import next_command_change, reconvergence
from vadapt.campaign.specs import Reconverge, Trace
from vadapt.control.commands import Doublets, SquareWave, Step
from vadapt.experiments.chapter3 import example_path
from vadapt.scenario import load_scenario


def test_next_command_change_by_hand():
    doublets = Doublets(0.1, 2.0, (6.0, 16.0)).to_schedule(30.0, 1)  # +0.1 at 6, -0.1 at 8, 0 at 10, ...
    assert [next_command_change(doublets, t, 30.0) for t in (0.0, 6.0, 7.0, 8.0, 10.0, 19.0, 20.0)] == [
        6.0, 8.0, 8.0, 10.0, 16.0, 20.0, 30.0]  # fmt: skip
    square = SquareWave(0.1, 10.0, seed=0).to_schedule(40.0, 1)  # switches every 5 s
    assert next_command_change(square, 5.0, 40.0) == 10.0
    assert next_command_change(Step(0.1, 1.0).to_schedule(20.0, 1), 1.0, 20.0) == 20.0


def _trace(e_norm: np.ndarray, time: np.ndarray, t_fail: float) -> Trace:
    sc = load_scenario(example_path())  # square wave, period 10 s: the command changes every 5 s
    return Trace(scenario=sc, time=time, signals={"e_norm": e_norm}, t_fail=t_fail, t_final=float(time[-1]),
                 t_diverged=np.inf, error_rms=0.0, error_max=float(e_norm.max()), error_final=float(e_norm[-1]),
                 saturated_fraction=0.0, peak_state=0.0, divergence_bound=1e3)  # fmt: skip


def test_reconverge_ignores_the_transient_of_a_later_command_step():
    """||e|| = 0.2 exp(-(t - 5)) after a failure at 5 s, plus a 0.1 bump from the step at 10 s.

    Below 0.05 from t = 5 + ln 4 = 6.386 s: the first 0.05 s sample after is 6.40 s, so
    t_reconverge = 1.40 s. The old definition (no window) reported the bump's end, 12.0 - 5 = 7 s.
    """
    t = np.round(np.arange(0.0, 40.0 + 1e-9, 0.05), 10)
    e = np.where(t >= 5.0, 0.2 * np.exp(-(t - 5.0)), 0.0) + np.where((t >= 10.0) & (t < 12.0), 0.1, 0.0)
    spec = Reconverge("rc", "e_norm", tolerance=0.05, within=4.0)
    ev = spec.evaluate(_trace(e, t, 5.0))
    assert ev.robustness == pytest.approx(4.0 - 1.40, abs=1e-9)
    assert "t_reconverge = 1.40 s" in ev.detail and "5-10 s" in ev.detail
    rc = reconvergence(t, e, 5.0, 0.05, 10.0)
    assert rc.time == pytest.approx(1.40, abs=1e-9) and rc.window_end == 10.0
    # still out of tolerance when the command changes: not re-converged, robustness 4 - 5
    stuck = spec.evaluate(_trace(np.where(t >= 5.0, 0.1, 0.0), t, 5.0))
    assert stuck.robustness == pytest.approx(-1.0) and "not back within tolerance by t = 10 s" in stuck.detail
    assert np.isinf(reconvergence(t, np.where(t >= 5.0, 0.1, 0.0), 5.0, 0.05, 10.0).time)
    never = spec.evaluate(_trace(np.full(t.size, 0.01), t, 5.0))
    assert never.robustness == pytest.approx(4.0)


def test_reconverge_and_envelope_are_not_verified_beyond_what_was_simulated():
    """Still out of tolerance when the command changes 5 s after the failure, with within = 8 s:
    it may yet be back in time, so the spec is undecided (NaN, not verified), where it said 0, a
    number. An envelope whose window ends after the horizon (failure at 5 s + until 40 s > 40 s)
    checked the bound on part of its window only and could pass: not verified either."""
    from vadapt.campaign.specs import Envelope

    t = np.round(np.arange(0.0, 40.0 + 1e-9, 0.05), 10)
    spec = Reconverge("rc", "e_norm", tolerance=0.05, within=8.0)
    stuck = spec.evaluate(_trace(np.where(t >= 5.0, 0.1, 0.0), t, 5.0))
    assert np.isnan(stuck.robustness)
    assert stuck.detail.startswith("not verified: not back within tolerance by t = 10 s, 5 s after the failure, before")
    small = _trace(np.full(t.size, 0.01), t, 5.0)
    for spec in (Envelope("env", "e_norm", 0.05, 0.0, 40.0), Envelope("env", "e_norm", 0.05, 0.0, 35.0)):
        one, many = spec.evaluate(small), spec.evaluate_many([small])[0]  # the batched path says the same
        assert one.detail == many.detail and np.array_equal(one.robustness, many.robustness, equal_nan=True)
    late = Envelope("env", "e_norm", 0.05, 0.0, 40.0).evaluate(small)
    assert np.isnan(late.robustness) and late.detail == (
        "not verified: the window ends at t = 45 s, after the horizon 40 s: raise simulation.t_final or lower until"
    )
    assert Envelope("env", "e_norm", 0.05, 0.0, 35.0).evaluate(small).robustness == pytest.approx(0.04)


def test_envelope_cut_at_the_horizon_still_fails_a_violation():
    """A window that ends after the horizon is not verified only where its simulated part meets the
    bound: |e| = 1 from 6 s breaks a bound of 0.05 whatever follows, so the robustness is
    0.05 - 1 (it was NaN, which the worst-case search counts as the best value)."""
    from vadapt.campaign.specs import Envelope

    t = np.round(np.arange(0.0, 40.0 + 1e-9, 0.05), 10)
    bad = _trace(np.where(t >= 6.0, 1.0, 0.0), t, 5.0)
    for until in (30.0, 40.0):
        spec = Envelope("env", "e_norm", 0.05, 0.0, until)
        one, many = spec.evaluate(bad), spec.evaluate_many([bad])[0]
        assert one.robustness == pytest.approx(-0.95) and many.robustness == pytest.approx(-0.95)
        assert one.detail == many.detail
    cut = Envelope("env", "e_norm", 0.05, 0.0, 40.0).evaluate(bad)
    assert cut.detail.endswith("(violated before the horizon; the window ends at t = 45 s, after the horizon 40 s)")
