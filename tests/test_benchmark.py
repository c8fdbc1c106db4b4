"""The benchmark's hand-written baselines integrate the same closed loop as the one law.

They are second implementations of the law, written as a user would; these tests check them
against the law (its compiled evaluation and vadapt's trajectories), never timings.
"""

import numpy as np
import pytest

from vadapt.benchmark import cases, closed_loop_rhs, run_vadapt
from vadapt.benchmark.baselines import matrices, numpy_rhs, plain_rk4


@pytest.fixture(scope="module")
def workload():
    return cases(3, seed=4, t_final=6.0)


def test_numpy_rhs_equals_the_one_law(workload):
    loop, cs = workload
    case = cs[0]
    n, m = loop.law.n, loop.law.m
    rhs = numpy_rhs(matrices(loop), n, m)
    law_rhs = closed_loop_rhs(loop, case)
    rng = np.random.default_rng(1)
    after = case.failure.apply(loop.plant)
    for t in (0.5, case.failure.time + 0.1):
        pl = after if t >= case.failure.time else loop.plant
        for _ in range(3):
            z = loop.initial_state() + rng.normal(0.0, 0.3, loop.layout.size)
            got = rhs(t, z, (pl.A, pl.B, pl.Lambda, pl.f, pl.d), case.command(t))
            want = law_rhs(t, z)
            assert np.allclose(got, want, rtol=1e-12, atol=1e-12)


def test_plain_rk4_follows_vadapt(workload):
    """Both are RK4 at dt with inputs held at mid-step: equal to rounding, failure and saturation
    included (the lock drives an actuator to its limit)."""
    loop, cs = workload
    ds = run_vadapt(loop, cs, save="full", t_final=6.0)
    lay = loop.layout
    for i, c in enumerate(cs):
        Z = plain_rk4(loop, c.failure, c.command, t_final=6.0, dt=0.002, save_every=5)
        full = np.concatenate([ds.x[i], ds.x_m[i], ds.e_delta[i], ds.theta[i].values.reshape(Z.shape[0], -1),
                               ds.lambda_hat[i]], axis=1)  # fmt: skip
        assert Z.shape == full.shape == (ds.time.size, lay.size)
        scale = np.abs(full).max()
        assert np.max(np.abs(Z - full)) <= 1e-9 * scale
        assert np.ptp(Z[:, lay.theta].ravel()) > 1e-3  # the law adapted: not a trivial agreement


def test_specialised_kernel_follows_the_generic_one(workload, monkeypatch):
    """The chapter-5 kernel with the gains compiled in (the bench's `vadapt-specialized` row on a
    CPU without broadcast operands; compiled for that path here on any CPU) gives the generic
    kernel's trajectories to rounding, failure and saturation included."""
    from vadapt import codegen
    from vadapt.sim import kernel

    loop, cs = workload
    a = run_vadapt(loop, cs, save="full", t_final=6.0)
    avx2 = codegen.VectorTarget("probe", "AVX2", 256, 8, broadcast_operands=False)
    monkeypatch.setattr(kernel, "vector_target", lambda: avx2)
    assert kernel.specializes_gains()
    b = run_vadapt(loop, cs, save="full", t_final=6.0, specialize_gains=True)
    for v in ("x", "x_m", "e_delta", "theta", "lambda_hat", "u"):
        scale = np.abs(a[v].values).max()
        assert np.max(np.abs(a[v].values - b[v].values)) <= 1e-12 * scale, v
    assert np.allclose(a.error_rms.values, b.error_rms.values, rtol=1e-11, atol=0.0)
    assert np.array_equal(a.saturated_fraction.values > 0, b.saturated_fraction.values > 0)
    assert (a.saturated_fraction.values > 0).any()
