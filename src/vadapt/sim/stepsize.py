"""RK4 step-size check against the fastest closed-loop mode.

RK4 applied to ``y' = lambda y`` multiplies ``y`` by ``R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24``,
``z = lambda dt``, per step: a stable mode is integrated stably only where ``|R(z)| <= 1`` (the
stability region; on the real axis ``|z| <= 2.785``, on the imaginary axis ``|z| <= 2.828``).
"""

from __future__ import annotations

import numpy as np

from vadapt.errors import StepSizeError
from vadapt.models.validation import Array


def rk4_amplification(z: Array) -> Array:
    """``|R(z)|`` of the classical RK4 method."""
    z = np.asarray(z, dtype=complex)
    return np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)


def largest_stable_step(lam: complex) -> float:
    """Largest ``dt`` with ``|R(lam dt)| <= 1`` (bisection; ``inf`` for ``lam = 0``)."""
    if lam == 0:
        return np.inf
    lo, hi = 0.0, 4.0 / abs(lam)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if rk4_amplification(lam * mid) <= 1.0 + 1e-12:
            lo = mid
        else:
            hi = mid
    return lo


def check_step(dt: float, eigenvalues: Array, what: str) -> None:
    """Raise :class:`StepSizeError` if ``dt`` leaves RK4's region for a stable eigenvalue."""
    if not (np.isfinite(dt) and dt > 0):
        raise StepSizeError(f"dt = {dt} s is not a positive step; give dt > 0 in seconds")
    eigs = np.asarray(eigenvalues, dtype=complex)
    stable = eigs[eigs.real < -1e-12 * np.maximum(1.0, np.abs(eigs))]
    if stable.size == 0:
        return
    amp = rk4_amplification(stable * dt)
    if np.all(amp <= 1.0 + 1e-9):
        return
    worst = stable[np.argmax(amp)]
    limit = min(largest_stable_step(lam) for lam in stable)
    raise StepSizeError(
        f"dt = {dt:g} s is too coarse for the fastest mode of the {what} "
        f"(eigenvalue {worst.real:.4g}{worst.imag:+.4g}j rad/s, |lambda dt| = {abs(worst) * dt:.3g}); "
        f"RK4 is unstable there: use dt <= {0.5 * limit:.3g} s"
    )
