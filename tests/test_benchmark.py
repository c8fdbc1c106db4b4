"""The benchmark's baselines: the hand-written NumPy right-hand side is an independent check of the
generated law on the 10-input chapter-5 loop (the timings themselves are not tested)."""

from __future__ import annotations

import numpy as np

from vadapt.benchmark import cases, compiled_law_rhs, numpy_rhs


def test_numpy_baseline_equals_the_compiled_law():
    loop, cs = cases(3, seed=2)
    rng = np.random.default_rng(0)
    z0 = loop.initial_state()
    for case in cs:
        a, b = numpy_rhs(loop, case), compiled_law_rhs(loop, case)
        for t in (0.5, case.failure.time + 0.1, 20.0):
            z = z0 + rng.normal(size=z0.size) * np.r_[np.full(15, 0.05), np.full(z0.size - 15, 0.5)]
            fa, fb = a(t, z), b(t, z)
            np.testing.assert_allclose(fa, fb, rtol=1e-12, atol=1e-12)
            u = loop.law.evaluate(z[:5], case.command(t), z[5:])[0]
            assert np.any(u != loop.law.evaluate(z[:5], case.command(t), z[5:])[1])  # saturation active
