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
from vadapt.models.gains import NominalGains, adaptive_gains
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
    with pytest.raises(StepSizeError, match=r"RLAS at the command of fastest adaptation\) from t = 0 s"):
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


def test_a_law_is_immutable_and_its_fingerprint_follows_every_field(sp):
    """Every array of a law is read-only and its own (a user's writable array is copied, not
    frozen), also after pickling; the fingerprint, computed once, is that of a fresh walk of the
    law, and a change of any field gives another."""
    import dataclasses
    import pickle

    from vadapt.codegen import fingerprint
    from vadapt.models.gains import Modification

    law = sp.loop.law
    mask = np.ones(law.p, bool)
    mine = adaptive_law(law.reference, dataclasses.replace(law.gains, adapted=mask), law.nominal, law.saturation)
    assert mask.flags.writeable and mine.gains.adapted is not mask  # the user's array stays the user's

    def arrays(obj):
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if isinstance(v, np.ndarray):
                yield f.name, v
            elif dataclasses.is_dataclass(v):
                yield from arrays(v)

    for copy in (law, pickle.loads(pickle.dumps(law))):
        found = list(arrays(copy))
        assert len(found) >= 15
        for name, arr in found:
            assert not arr.flags.writeable and arr.flags.owndata, name
        with pytest.raises(ValueError, match="read-only"):
            copy.gains.Gamma_u[0, 0] = 2.0
    assert law.fingerprint == fingerprint(law)
    g, ref, nom = law.gains, law.reference, law.nominal
    changed = [
        dataclasses.replace(law, reference=ReferenceModel(ref.A_m * 1.01, ref.B_m)),
        dataclasses.replace(law, gains=dataclasses.replace(g, Gamma_u=g.Gamma_u * 2.0)),
        dataclasses.replace(law, gains=dataclasses.replace(g, tsh=not g.tsh)),
        dataclasses.replace(law, gains=dataclasses.replace(g, modification=Modification("sigma", sigma=0.1))),
        dataclasses.replace(law, nominal=dataclasses.replace(nom, K_x=nom.K_x + 0.1)),
        dataclasses.replace(law, saturation=saturation("rectangular", law.m, u_max=np.full(law.m, 0.3))),
        dataclasses.replace(law, P=law.P * 1.5),
    ]
    keys = {law.fingerprint}
    for other in changed:
        assert other.fingerprint == fingerprint(other)
        keys.add(other.fingerprint)
    assert len(keys) == len(changed) + 1


def test_rk4_is_stable_on_its_half_disk():
    """RK4's ``half_disk``: |R(z)| <= 1 on the left half-disk of that radius (R a polynomial: its
    modulus is largest on the boundary, the half-circle and the imaginary segment)."""
    from vadapt.sim.solver import RK4

    r = RK4.half_disk
    z = np.r_[r * np.exp(1j * np.linspace(np.pi / 2, 3 * np.pi / 2, 100_001)), 1j * np.linspace(-r, r, 100_001)]
    R = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    assert np.abs(R).max() <= 1.0 + 1e-12
    w = 2.7 * np.exp(1j * np.linspace(np.pi / 2, 3 * np.pi / 2, 10_001))  # a little larger: it leaves the region
    assert np.abs(1 + w + w**2 / 2 + w**3 / 6 + w**4 / 24).max() > 1.0


def test_step_check_takes_the_command_of_fastest_adaptation_not_the_largest():
    """The RLAS depends on the command through gamma = omega_mc^T Gamma_omega omega_mc only. On the
    4-command transport a unit command on the fourth channel has gamma 9.8, a 1.2 command on the
    first about 2.4: the batch's step check must take the former (it took the larger norm)."""
    import vadapt as va
    from vadapt.sim.closed_loop import fastest_command, rlas_gamma

    loop = va.load_scenario(va.example("transport_failure1")).loop
    values = np.array([[1.2, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.5, 0.5, 0.0]])
    gammas = [rlas_gamma(loop, v) for v in values]  # each from omega_mc, one value at a time
    gamma, r = fastest_command(loop, values)
    assert int(np.argmax(np.linalg.norm(values, axis=1))) == 0 and int(np.argmax(gammas)) == 1
    np.testing.assert_array_equal(r, values[1])
    assert gamma == pytest.approx(max(gammas), rel=1e-12)


def test_step_check_by_norm_gives_the_eigenvalues_verdict():
    """A check passed by its matrix's norm is one the eigenvalues pass: over loops whose modes
    span the stability limit (dt from far inside to outside), ``simulate``'s check raises exactly
    where RK4's amplification at the eigenvalues of A_m, the nominal loop and the RLAS (2.15)
    exceeds 1."""
    from vadapt.control.commands import Step
    from vadapt.plants.failures import ParameterChange
    from vadapt.sim import simulate as sim
    from vadapt.sim.closed_loop import rlas_matrices
    from vadapt.sim.solver import RK4

    rng = np.random.default_rng(4)
    verdicts = set()
    for trial in range(40):
        n, m = int(rng.integers(1, 4)), int(rng.integers(1, 4))
        A_m = -np.diag(rng.uniform(1.0, 20.0, n)) + np.triu(rng.normal(0.0, 3.0, (n, n)), 1)
        ref = ReferenceModel(A_m, rng.normal(size=(n, 1)))
        B = rng.normal(size=(n, m))
        g = adaptive_gains(B_s=B, n_commands=1, Q=1.0, Gamma_u=float(rng.uniform(1.0, 100.0)))
        plant = linear_plant(rng.normal(0.0, 3.0, (n, n)) - 5.0 * np.eye(n), B)
        loop = closed_loop(plant, adaptive_law(ref, g))
        fail = [ParameterChange(0.5, Lambda=rng.uniform(0.2, 1.0, m))]
        cmd = Step(0.2, float(rng.uniform(0.1, 3.0)))
        failed = fail[0].apply(plant)
        r = cmd.to_schedule(1.0, 1).largest()
        rlas = np.linalg.eigvals(rlas_matrices(loop, r, [plant, failed])[0])  # no nominal gains: A alone
        eigs = np.concatenate([np.linalg.eigvals(A_m), np.linalg.eigvals(plant.A), np.linalg.eigvals(failed.A),
                               rlas.ravel()])  # fmt: skip
        stable = eigs[eigs.real < -1e-12 * np.maximum(1.0, np.abs(eigs))]
        fastest = np.abs(stable).max()
        for dt in 2.9 / fastest * np.array([0.01, 0.5, 0.9, 1.1, 2.0]):
            sim._PASSED.clear()
            refuse = bool(np.any(RK4.amplification(stable * dt) > 1.0 + 1e-9))
            try:
                sim.check_loop_step(loop, r, fail, dt)
                raised = False
            except StepSizeError:
                raised = True
            assert raised == refuse, (trial, dt)
            verdicts.add(raised)
    assert verdicts == {True, False}


def test_norm_bound_covers_every_eigenvalue():
    """The norm that passes a check bounds the modulus of each eigenvalue of its matrix (the
    nominal loop, the RLAS at the command's gamma)."""
    from vadapt.sim import simulate as sim
    from vadapt.sim.closed_loop import rlas_gamma, rlas_matrices

    rng = np.random.default_rng(5)
    for _ in range(30):
        n, m = int(rng.integers(1, 5)), int(rng.integers(1, 12))
        ref = ReferenceModel(-np.diag(rng.uniform(1.0, 9.0, n)), rng.normal(size=(n, 2)))
        B = rng.normal(size=(n, m))
        g = adaptive_gains(B_s=B, n_commands=2, Q=1.0, Gamma_u=float(rng.uniform(0.1, 50.0)))
        K = rng.normal(size=(m, n))
        law = adaptive_law(ref, g, NominalGains(K, np.zeros((m, 2))))
        plant = linear_plant(rng.normal(size=(n, n)), B, Lambda=rng.uniform(0.0, 1.0, m), n_commands=2)
        loop = closed_loop(plant, law)
        r = rng.normal(0.0, 3.0, 2)
        rho = np.abs(np.linalg.eigvals(rlas_matrices(loop, r, [plant])[0][0])).max()
        assert rho <= sim._norm_bounds(loop, "rlas", [plant], rlas_gamma(loop, r))[0] * (1 + 1e-12)
        rho = np.abs(np.linalg.eigvals(plant.A + (plant.B * plant.Lambda) @ K)).max()
        assert rho <= sim._norm_bounds(loop, "nominal", [plant], 0.0)[0] * (1 + 1e-12)


def test_step_check_memo_is_refused_by_a_change_of_each_input(sp):
    """After a check passed and was remembered, a change of any input a check reads (``dt``, the
    law, a segment's ``A`` or ``B Lambda``, the command through gamma) that makes the loop too
    fast for the step is refused, as with nothing remembered."""
    import dataclasses

    from vadapt.control.commands import Step
    from vadapt.sim import simulate as sim

    fail = sp.failures[0]
    law = sp.loop.law
    fast = dataclasses.replace(law, gains=dataclasses.replace(law.gains, Gamma_u=law.gains.Gamma_u * 100.0))
    changes = {  # (loop, failures, dt, command amplitude): what the memo keys on, one at a time
        "dt": (sp.loop, [fail], 0.3, 1.0),
        "law": (closed_loop(sp.loop.plant, fast), [fail], 0.05, 1.0),
        "A": (sp.loop, [dataclasses.replace(fail, A=fail.A * 20.0)], 0.05, 1.0),
        "B Lambda": (sp.loop, [dataclasses.replace(fail, Lambda=fail.Lambda * 40.0)], 0.05, 1.0),
        "command": (sp.loop, [fail], 0.05, 10.0),
    }
    for loop, failures, dt, amp in changes.values():
        for fresh in (False, True):
            if fresh:
                sim._PASSED.clear()
            simulate(sp.loop, Step(1.0, 1.0), [fail], t_final=0.5, dt=0.05, save="metrics")  # passes
            with pytest.raises(StepSizeError, match="too coarse"):
                simulate(loop, Step(1.0, amp), failures, t_final=0.5, dt=dt, save="metrics")
