"""Validated LTI plant and reference model data.

Plant (5.1)/(4.11) with the misprint of ERRATA 5 corrected::

    x_dot = A x + B Lambda sat(u) + B f + E r + d

``Lambda`` (diagonal, stored as a vector) is the actuator effectiveness, ``f`` a constant input
offset (a locked actuator's position, or ``lambda_delta * d_trm`` in (3.1)), ``E r`` a direct
feed of the command into the plant (the integrator of (3.11)), ``d`` a constant disturbance.

Reference model (2.2)/(5.3)::

    x_m_dot = A_m x_m + B_m r
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from vadapt.errors import ModelError
from vadapt.models.validation import Array, as_matrix, as_vector, check_hurwitz, check_names


@dataclass(frozen=True)
class ReferenceModel:
    """Reference model ``x_m_dot = A_m x_m + B_m r`` with ``A_m`` Hurwitz."""

    A_m: Array
    B_m: Array
    command_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        A_m = as_matrix("A_m", self.A_m, (None, None))
        n = A_m.shape[0]
        if A_m.shape != (n, n):
            raise ModelError(f"A_m has shape {A_m.shape} but must be square")
        B_m = as_matrix("B_m", self.B_m, (n, None))
        check_hurwitz("A_m", A_m)
        names = check_names("command", self.command_names or None, B_m.shape[1], "r")
        object.__setattr__(self, "A_m", A_m)
        object.__setattr__(self, "B_m", B_m)
        object.__setattr__(self, "command_names", names)

    @property
    def n(self) -> int:
        """Number of states."""
        return self.A_m.shape[0]

    @property
    def l(self) -> int:
        """Number of commands."""
        return self.B_m.shape[1]

    def steady_state(self, r: ArrayLike) -> Array:
        """``x_mc = -A_m^{-1} B_m r`` for a constant command (proof of Theorem 2.2)."""
        r = as_vector("r", r, self.l)
        return -np.linalg.solve(self.A_m, self.B_m @ r)


@dataclass(frozen=True)
class LinearPlant:
    """LTI plant ``x_dot = A x + B Lambda sat(u) + B f + E r + d`` (5.1), (4.11), (3.11).

    Build it with :func:`linear_plant`, which accepts scalars and lists.
    """

    A: Array
    B: Array
    Lambda: Array
    f: Array
    E: Array
    d: Array
    x0: Array
    state_names: tuple[str, ...] = field(default=())
    input_names: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        A = as_matrix("A", self.A, (None, None))
        n = A.shape[0]
        if A.shape != (n, n):
            raise ModelError(f"A has shape {A.shape} but must be square")
        B = as_matrix("B", self.B, (n, None))
        m = B.shape[1]
        E = as_matrix("E", self.E, (n, None))
        for name, value in (
            ("A", A),
            ("B", B),
            ("E", E),
        ):
            object.__setattr__(self, name, value)
        for name in ("Lambda", "f", "d"):
            object.__setattr__(self, name, _changeable(name, getattr(self, name), n, m))
        object.__setattr__(self, "x0", as_vector("x0", self.x0, n))
        for name in ("A", "B", "E", "Lambda", "f", "d", "x0"):  # shared by the plants a failure makes
            getattr(self, name).setflags(write=False)
        object.__setattr__(
            self, "state_names", check_names("state", self.state_names or None, n, "x")
        )
        object.__setattr__(
            self, "input_names", check_names("input", self.input_names or None, m, "u")
        )

    @property
    def n(self) -> int:
        """Number of states."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Number of actuator inputs."""
        return self.B.shape[1]

    def changed(self, **changes: ArrayLike) -> LinearPlant:
        """A copy with some of ``A``, ``Lambda``, ``f``, ``d`` replaced (a failure)."""
        unknown = set(changes) - {"A", "Lambda", "f", "d"}
        if unknown:
            raise ModelError(f"a failure can change A, Lambda, f or d, not {sorted(unknown)}")
        new = copy.copy(self)  # the other fields were validated when this plant was made
        for name, value in changes.items():
            arr = _changeable(name, value, self.n, self.m)
            arr.setflags(write=False)
            object.__setattr__(new, name, arr)
        return new


def _changeable(name: str, value: ArrayLike, n: int, m: int) -> Array:
    """``A``, ``Lambda``, ``f`` or ``d`` (the fields a failure may set), validated for ``n`` states
    and ``m`` inputs."""
    if name == "A":
        return as_matrix("A", value, (n, n))
    arr = as_vector(name, value, n if name == "d" else m)
    if name == "Lambda" and np.any(arr < 0):
        raise ModelError(
            f"Lambda = {arr.tolist()} has a negative effectiveness; use 0 for a dead actuator "
            "and values in (0, 1] for a partial loss"
        )
    return arr


def linear_plant(
    A: ArrayLike,
    B: ArrayLike,
    *,
    Lambda: ArrayLike = 1.0,
    f: ArrayLike = 0.0,
    E: ArrayLike | None = None,
    d: ArrayLike = 0.0,
    x0: ArrayLike = 0.0,
    n_commands: int = 1,
    state_names: Sequence[str] | None = None,
    input_names: Sequence[str] | None = None,
) -> LinearPlant:
    """Create a :class:`LinearPlant`; scalars broadcast, ``E`` defaults to zeros (n x n_commands).

    Parameters
    ----------
    A, B : plant matrices (n x n, n x m).
    Lambda : actuator effectiveness, the diagonal of Lambda in (5.1); scalar or m-vector.
    f : constant input offset (m-vector), for example a locked actuator's position.
    E : direct command feed (n x l); the integrator of (3.11) uses ``[0, 0, -1]``.
    d : constant state disturbance (n-vector).
    x0 : initial state.
    """
    A_arr = np.atleast_2d(np.array(A, dtype=float))
    n = A_arr.shape[0]
    E_arr = np.zeros((n, n_commands)) if E is None else _column_if_vector(E)
    return LinearPlant(
        A=A_arr,
        B=_column_if_vector(B),
        Lambda=np.array(Lambda, dtype=float),
        f=np.array(f, dtype=float),
        E=E_arr,
        d=np.array(d, dtype=float),
        x0=np.array(x0, dtype=float),
        state_names=tuple(state_names or ()),
        input_names=tuple(input_names or ()),
    )


def _column_if_vector(value: ArrayLike) -> Array:
    arr = np.array(value, dtype=float)
    return arr.reshape(-1, 1) if arr.ndim == 1 else arr
