"""Validation errors: every bad input raises its documented vadapt exception."""

from __future__ import annotations

import numpy as np
import pytest

from vadapt.control.commands import Constant
from vadapt.control.law import adaptive_law
from vadapt.control.nominal import ideal_gains
from vadapt.control.saturation import saturation
from vadapt.errors import (
    MatchingError,
    ModelError,
    NonFiniteError,
    NotHurwitzError,
    NotPositiveDefiniteError,
    ShapeError,
    StepSizeError,
)
from vadapt.models.gains import adaptive_gains
from vadapt.models.plant import ReferenceModel, linear_plant
from vadapt.plants.short_period import ShortPeriodUncertainty
from vadapt.sim.closed_loop import closed_loop
from vadapt.sim.simulate import simulate


def test_non_hurwitz_reference_is_refused():
    with pytest.raises(NotHurwitzError, match="A_m is not Hurwitz"):
        ReferenceModel([[-1.0, 0.0], [0.0, 1.0]], [[0.0], [1.0]])


def test_shape_mismatch_names_matrices_and_shapes():
    with pytest.raises(ShapeError, match=r"B_m has shape 3x1 but must be 2x\?"):
        ReferenceModel([[-1.0, 0.0], [0.0, -2.0]], [[0.0], [1.0], [2.0]])


def test_nan_is_refused():
    with pytest.raises(NonFiniteError, match="A contains NaN"):
        linear_plant([[np.nan, 0.0], [0.0, -1.0]], [0.0, 1.0])


@pytest.mark.parametrize(
    ("change", "error", "match"),
    [
        ({"A": np.eye(3)}, ShapeError, "A has shape 3x3 but must be 2x2"),
        ({"Lambda": [1.0, 0.5]}, ShapeError, "Lambda has 2 elements but must have 1"),
        ({"Lambda": [-0.5]}, ModelError, "negative effectiveness"),
        ({"d": [0.0, np.inf]}, NonFiniteError, "d contains NaN"),
        ({"B": np.eye(2)}, ModelError, "not \\['B'\\]"),
    ],
)
def test_bad_failure_is_refused_and_the_plant_kept(change, error, match):
    plant = linear_plant([[0.0, 1.0], [-1.0, -0.5]], [0.0, 1.0])
    with pytest.raises(error, match=match):
        plant.changed(**change)
    after = plant.changed(Lambda=0.25, d=[0.1, 0.0])
    assert after.Lambda.tolist() == [0.25] and after.d.tolist() == [0.1, 0.0]
    assert plant.Lambda.tolist() == [1.0] and plant.d.tolist() == [0.0, 0.0] and after.B is plant.B
    with pytest.raises(ValueError, match="read-only"):  # shared arrays cannot be changed in place
        after.B[0, 0] = 2.0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"Q": [[1.0, 0.5], [0.0, 1.0]]}, "Q is not symmetric"),
        ({"Q": [1.0, -1.0]}, "Q is not positive definite"),
        ({"Q": 1.0, "Gamma": [1.0, 1.0, 0.0, 1.0]}, "Gamma is not positive definite"),
        ({"Q": 1.0, "Gamma_lambda": -1.0}, "Gamma_lambda is not positive definite"),
    ],
)
def test_gains_must_be_spd(kwargs, match):
    with pytest.raises(NotPositiveDefiniteError, match=match):
        adaptive_gains(B_s=[0.0, 1.0], n_commands=1, **kwargs)


def test_lambda_delta_must_be_positive():
    with pytest.raises(ModelError, match=r"lambda_delta = 0\.0 must be > 0"):
        ShortPeriodUncertainty(lambda_delta=0.0)


def test_gamma_size_must_fit_regressor():
    ref = ReferenceModel([[-1.0, 0.0], [0.0, -2.0]], [[0.0], [1.0]])
    g = adaptive_gains(B_s=[0.0, 1.0], n_commands=1, Q=1.0, Gamma=[1.0, 1.0, 1.0, 1.0])
    object.__setattr__(g, "Gamma_omega", np.eye(3))
    with pytest.raises(ModelError, match="Gamma has size 3 but omega"):
        adaptive_law(ref, g)


def test_bad_saturation_limits():
    with pytest.raises(ModelError, match=r"u_min\[1\] = 2 is not below u_max\[1\] = 1"):
        saturation("rectangular", 2, u_min=[-1, 2], u_max=[1, 1])
    with pytest.raises(ModelError, match="elliptical saturation needs u_max > 0"):
        saturation("elliptical", 2, u_max=[1, -1])


def test_step_too_coarse_for_fastest_mode(sp):
    with pytest.raises(StepSizeError, match=r"too coarse .* use dt <= "):
        simulate(sp.loop, sp.command, list(sp.failures), t_final=3.0, dt=1.5)


def test_step_error_suggestion_is_stable(sp):
    with pytest.raises(StepSizeError) as info:
        simulate(sp.loop, sp.command, list(sp.failures), t_final=3.0, dt=1.5)
    suggested = float(str(info.value).split("dt <= ")[1].split(" s")[0])
    ds = simulate(sp.loop, sp.command, list(sp.failures), t_final=5.0, dt=suggested, save="metrics")
    assert not bool(ds.diverged[0])


def test_step_check_memo_keys_on_what_each_check_reads(sp):
    """The step-size checks passed are remembered, but a check passed at a small command does not
    excuse a larger one: the RLAS's (2.15) adaptive modes speed up with the command (gamma =
    omega_mc^T Gamma_omega omega_mc), while A_m and the nominal loop do not read it."""
    from vadapt.control.commands import Step

    failures = list(sp.failures)
    simulate(sp.loop, Step(1.0, 1.0), failures, t_final=0.5, dt=0.05, save="metrics")  # passes, remembered
    with pytest.raises(StepSizeError, match=r"adaptive loop \(RLAS at the largest command\) from t = 0 s"):
        simulate(sp.loop, Step(1.0, 10.0), failures, t_final=0.5, dt=0.05, save="metrics")
    ds = simulate(sp.loop, Step(1.0, 1.0), failures, t_final=0.5, dt=0.05, save="metrics")
    assert not bool(ds.diverged[0])


def test_unmatched_failure_raises_matching_error():
    # Two states, one input acting on state 2 only: A_m - A has a first-row term B cannot reach.
    plant = linear_plant([[-1.0, 0.0], [0.0, -1.0]], [0.0, 1.0])
    ref = ReferenceModel([[-2.0, 0.0], [0.0, -1.0]], [[0.0], [1.0]])
    with pytest.raises(MatchingError, match="cannot produce the K_x"):
        ideal_gains(plant, ref)


def test_dimension_mismatch_in_closed_loop():
    ref = ReferenceModel([[-1.0, 0.0], [0.0, -2.0]], [[0.0], [1.0]])
    law = adaptive_law(ref, adaptive_gains(B_s=[0.0, 1.0], n_commands=1, Q=1.0))
    plant = linear_plant([[-1.0]], [1.0])
    with pytest.raises(ModelError, match="plant has 1 states but the reference model has 2"):
        closed_loop(plant, law)
    good = closed_loop(linear_plant(np.diag([-1.0, -2.0]), [0.0, 1.0]), law)
    with pytest.raises(ModelError, match="command has 2 values for 1 channels"):
        simulate(good, Constant([1.0, 2.0]), t_final=1.0, dt=0.01)
