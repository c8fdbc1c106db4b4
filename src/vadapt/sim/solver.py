"""The fixed-step solvers: the classical RK4 method, written once, and the registry ``simulate`` picks from.

The batched kernel (:mod:`vadapt.sim.kernel`) generates its straight-line step from a solver's
tableau, also for a loop whose plant is integrated elsewhere (JSBSim, :mod:`vadapt.sim.jsbsim_loop`:
the same step with the plant term held); :meth:`RK4.step` is the method for a Python right-hand
side. The step-size check (:mod:`vadapt.sim.stepsize`) reads the solver's stability function
:meth:`~Solver.amplification`.

The kernel generates any explicit Runge-Kutta method whose stage ``s`` evaluates ``f`` at
``y_n + c_s h k_{s-1}`` (only the sub-diagonal of the Butcher matrix nonzero, as in RK4): that
structure lets it write the rank-one ``Theta`` update without forming stage values of ``Theta``.
Another such method is added by giving its ``c``, ``b`` and ``step`` (:class:`Solver`) and
naming it in :data:`SOLVERS`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Protocol

import numpy as np

from vadapt.errors import ModelError
from vadapt.models.validation import Array


class Solver(Protocol):
    """What the simulator needs of a fixed-step method (see the module docstring for its form)."""

    name: str
    #: stage ``s`` (2..S) evaluates ``f`` at ``y_n + c_s h k_{s-1}``
    c: Mapping[int, float]
    #: weight of ``k_s`` (1..S) in the step
    b: Mapping[int, float]
    #: a radius ``r`` with ``|R(z)| <= 1`` on the whole closed left half-disk ``|z| <= r`` (0: none
    #: known); the step-size check passes a matrix whose norm bounds its eigenvalues within it
    half_disk: float

    def step(self, f: Callable[[Array], Array], y: Array, h: float, k1: Array | None = None) -> Array: ...

    def amplification(self, z: Array) -> Array: ...


class RK4:
    """Classical fourth-order Runge-Kutta: ``y_{n+1} = y_n + h/6 (k1 + 2 k2 + 2 k3 + k4)``."""

    name = "rk4"
    c = MappingProxyType({2: 0.5, 3: 0.5, 4: 1.0})
    b = MappingProxyType({1: 1.0 / 6.0, 2: 1.0 / 3.0, 3: 1.0 / 3.0, 4: 1.0 / 6.0})
    # |R| of a polynomial is largest on the half-disk's boundary (maximum modulus): on the
    # imaginary axis |R(iy)|^2 = 1 - y^6/72 + y^8/576 <= 1 for |y| <= 2 sqrt(2), and on the
    # half-circle of radius 2.5 |R| <= 0.873 (tests/test_simulator.py samples both)
    half_disk = 2.5

    @staticmethod
    def step(f: Callable[[Array], Array], y: Array, h: float, k1: Array | None = None) -> Array:
        """One step of size ``h`` of ``y' = f(y)`` (``f`` holds its other inputs constant over the step);
        ``k1 = f(y)`` may be given when the caller already has it."""
        k1 = f(y) if k1 is None else k1
        k2 = f(y + 0.5 * h * k1)
        k3 = f(y + 0.5 * h * k2)
        k4 = f(y + h * k3)
        return y + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    @staticmethod
    def amplification(z: Array) -> Array:
        """``|R(z)|``, ``R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24``: the factor on ``y' = lambda y``, ``z = lambda h``."""
        z = np.asarray(z, dtype=complex)
        return np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)


#: The solvers ``simulate(..., solver=NAME)`` knows, by name.
SOLVERS: dict[str, Solver] = {"rk4": RK4}


def get_solver(solver: str | Solver) -> Solver:
    """The solver named ``solver`` (:data:`SOLVERS`), or ``solver`` itself when it is one.

    Raises
    ------
    ModelError
        For an unknown name, or an object without a tableau the kernel can generate.
    """
    if isinstance(solver, str):
        if solver.lower() not in SOLVERS:
            raise ModelError(f"solver {solver!r} is unknown; use one of {', '.join(sorted(SOLVERS))}")
        return SOLVERS[solver.lower()]
    c, b = getattr(solver, "c", None), getattr(solver, "b", None)
    stages = len(b) if isinstance(b, Mapping) else 0
    if not (
        isinstance(c, Mapping)
        and stages >= 1
        and sorted(b) == list(range(1, stages + 1))
        and sorted(c) == list(range(2, stages + 1))
        and callable(getattr(solver, "amplification", None))
    ):
        raise ModelError(f"solver {solver!r} is not usable: give a name ({', '.join(sorted(SOLVERS))}) or an "
                         "object with tableau mappings c (stages 2..S), b (1..S) and step/amplification "
                         "methods")  # fmt: skip
    return solver
