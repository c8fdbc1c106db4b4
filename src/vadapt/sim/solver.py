"""The fixed-step solver: the classical RK4 method, written once.

The batched kernel (:mod:`vadapt.sim.kernel`) generates its straight-line step from this method's
tableau, also for a loop whose plant is integrated elsewhere (JSBSim, :mod:`vadapt.sim.jsbsim_loop`:
the same step with the plant term held); :meth:`RK4.step` is the method for a Python right-hand
side. Its stability region, which bounds ``dt``, is in :mod:`vadapt.sim.stepsize`.
"""

from __future__ import annotations

from collections.abc import Callable
from types import MappingProxyType

from vadapt.models.validation import Array


class RK4:
    """Classical fourth-order Runge-Kutta: ``y_{n+1} = y_n + h/6 (k1 + 2 k2 + 2 k3 + k4)``."""

    #: stage ``s`` (2-4) evaluates ``f`` at ``y_n + c_s h k_{s-1}``
    c = MappingProxyType({2: 0.5, 3: 0.5, 4: 1.0})
    #: weight of ``k_s`` in the step
    b = MappingProxyType({1: 1.0 / 6.0, 2: 1.0 / 3.0, 3: 1.0 / 3.0, 4: 1.0 / 6.0})

    @staticmethod
    def step(f: Callable[[Array], Array], y: Array, h: float, k1: Array | None = None) -> Array:
        """One step of size ``h`` of ``y' = f(y)`` (``f`` holds its other inputs constant over the step);
        ``k1 = f(y)`` may be given when the caller already has it."""
        k1 = f(y) if k1 is None else k1
        k2 = f(y + 0.5 * h * k1)
        k3 = f(y + 0.5 * h * k2)
        k4 = f(y + h * k3)
        return y + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
