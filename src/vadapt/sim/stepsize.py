"""Step-size check against the fastest closed-loop mode (RK4's region here; a solver of
:mod:`vadapt.sim.solver` brings its own stability function).

RK4 applied to ``y' = lambda y`` multiplies ``y`` by ``R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24``,
``z = lambda dt``, per step: a stable mode is integrated stably only where ``|R(z)| <= 1`` (the
stability region; on the real axis ``|z| <= 2.785``, on the imaginary axis ``|z| <= 2.828``).
"""

from __future__ import annotations

import numpy as np

from vadapt.errors import StepSizeError
from vadapt.models.validation import Array
from vadapt.sim.solver import RK4, Solver


def largest_stable_step(lam: complex, solver: Solver = RK4) -> float:
    """Largest ``dt`` with ``|R(lam dt)| <= 1`` (bisection; ``inf`` for ``lam = 0``)."""
    if lam == 0:
        return np.inf
    lo, hi = 0.0, 4.0 / abs(lam)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if solver.amplification(lam * mid) <= 1.0 + 1e-12:
            lo = mid
        else:
            hi = mid
    return lo


def check_step(dt: float, eigenvalues: Array, what: str, solver: Solver = RK4) -> None:
    """Raise :class:`StepSizeError` if ``dt`` leaves the solver's region (default RK4) for a stable eigenvalue."""
    if not (np.isfinite(dt) and dt > 0):
        raise StepSizeError(f"dt = {dt} s is not a positive step; give dt > 0 in seconds")
    eigs = np.asarray(eigenvalues, dtype=complex)
    stable = eigs[eigs.real < -1e-12 * np.maximum(1.0, np.abs(eigs))]
    if stable.size == 0:
        return
    amp = solver.amplification(stable * dt)
    if np.all(amp <= 1.0 + 1e-9):
        return
    worst = stable[np.argmax(amp)]
    limit = min(largest_stable_step(lam, solver) for lam in stable)
    raise StepSizeError(
        f"dt = {dt:g} s is too coarse for the fastest mode of the {what} "
        f"(eigenvalue {worst.real:.4g}{worst.imag:+.4g}j rad/s, |lambda dt| = {abs(worst) * dt:.3g}); "
        f"{solver.name.upper()} is unstable there: use dt <= {0.5 * limit:.3g} s"
    )
