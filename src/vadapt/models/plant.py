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
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from vadapt.errors import ModelError
from vadapt.models.validation import Array, as_matrix, as_vector, check_hurwitz, check_names, check_units

if TYPE_CHECKING:
    import control


@dataclass(frozen=True)
class ReferenceModel:
    """Reference model ``x_m_dot = A_m x_m + B_m r`` (2.2), (5.3) with ``A_m`` Hurwitz.

    Parameters
    ----------
    A_m : array_like
        State matrix (n x n), Hurwitz.
    B_m : array_like
        Command matrix (n x l).
    command_names : tuple of str, optional
        Names of the l commands (default ``r1, ...``).
    command_units : tuple of str, optional
        Their units (default: not given, ``""``), shown on plots and in trajectory files.

    Raises
    ------
    ModelError
        On a wrong shape or a NaN; :class:`~vadapt.errors.NotHurwitzError` when ``A_m`` is not
        Hurwitz.

    Examples
    --------
    >>> import vadapt as va
    >>> ref = va.ReferenceModel([[-2.0]], [[2.0]], command_names=("r",), command_units=("m",))
    >>> ref.steady_state(0.5)
    array([0.5])
    """

    A_m: Array
    B_m: Array
    command_names: tuple[str, ...] = ()
    command_units: tuple[str, ...] = ()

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
        object.__setattr__(self, "command_units", check_units("command", self.command_units or None, B_m.shape[1]))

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

    Build it with :func:`linear_plant`, which accepts scalars, lists and a ``control.StateSpace``
    (its parameters are described there). ``state_units`` and ``input_units`` (``""``: not given)
    label plots and trajectory files. The arrays are read-only; :meth:`changed` makes a failed copy.

    Examples
    --------
    >>> import vadapt as va
    >>> plant = va.linear_plant([[-1.0]], [[2.0]], state_names=["v"], state_units=["m/s"])
    >>> failed = plant.changed(Lambda=[0.5])
    >>> failed.Lambda.tolist(), plant.Lambda.tolist(), failed.state_units
    ([0.5], [1.0], ('m/s',))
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
    state_units: tuple[str, ...] = field(default=())
    input_units: tuple[str, ...] = field(default=())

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
        object.__setattr__(self, "state_names", check_names("state", self.state_names or None, n, "x"))
        object.__setattr__(self, "input_names", check_names("input", self.input_names or None, m, "u"))
        object.__setattr__(self, "state_units", check_units("state", self.state_units or None, n))
        object.__setattr__(self, "input_units", check_units("input", self.input_units or None, m))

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
    if name == "Lambda" and (arr < 0).any():
        raise ModelError(
            f"Lambda = {arr.tolist()} has a negative effectiveness; use 0 for a dead actuator "
            "and values in (0, 1] for a partial loss"
        )
    return arr


def linear_plant(
    A: ArrayLike | control.StateSpace,
    B: ArrayLike | None = None,
    *,
    Lambda: ArrayLike = 1.0,
    f: ArrayLike = 0.0,
    E: ArrayLike | None = None,
    d: ArrayLike = 0.0,
    x0: ArrayLike = 0.0,
    n_commands: int = 1,
    state_names: Sequence[str] | None = None,
    input_names: Sequence[str] | None = None,
    state_units: Sequence[str] | None = None,
    input_units: Sequence[str] | None = None,
) -> LinearPlant:
    """Create a :class:`LinearPlant` ``x_dot = A x + B Lambda sat(u) + B f + E r + d`` (5.1).

    Scalars broadcast; ``E`` defaults to zeros (n x n_commands).

    Parameters
    ----------
    A : array_like or control.StateSpace
        State matrix (n x n), or a continuous-time python-control system ``control.ss(A, B, C, D)``
        whose ``A`` and ``B`` are taken (then leave ``B`` out). The adaptive law feeds back the full
        state ``x``, so the system's ``C`` and ``D`` are not used. The system's state and input
        labels become ``state_names`` and ``input_names`` unless those are given.
    B : array_like, optional
        Input matrix (n x m; a vector is one column). Required unless ``A`` is a system.
    Lambda : array_like, default 1.0
        Actuator effectiveness, the diagonal of Lambda in (5.1): scalar or m-vector, >= 0.
    f : array_like, default 0.0
        Constant input offset (m-vector), for example a locked actuator's position.
    E : array_like, optional
        Direct command feed (n x l); the integrator of (3.11) uses ``[0, 0, -1]``.
    d : array_like, default 0.0
        Constant state disturbance (n-vector).
    x0 : array_like, default 0.0
        Initial state (n-vector, in the states' units).
    n_commands : int, default 1
        Number of commands l, the columns of the default ``E``.
    state_names, input_names : sequence of str, optional
        Names of the states and inputs (default ``x1, ...`` and ``u1, ...``).
    state_units, input_units : sequence of str, optional
        Their units, for example ``["rad", "rad/s"]`` (default: not given). They label plots and
        the ``state_units`` / ``input_units`` coordinates of simulated trajectories.

    Returns
    -------
    LinearPlant
        The validated plant (its arrays read-only).

    Raises
    ------
    ModelError
        On a wrong shape, a NaN, a negative effectiveness, a missing or doubled ``B``, or a system
        that is discrete-time or not in state-space form.

    Examples
    --------
    >>> import control
    >>> import vadapt as va
    >>> sys = control.ss([[0.0, 1.0], [2.0, -1.0]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]],
    ...                  states=["y", "v"], inputs=["F"])
    >>> plant = va.linear_plant(sys)
    >>> plant.n, plant.m, plant.state_names, plant.input_names
    (2, 1, ('y', 'v'), ('F',))
    """
    system = _state_space(A)
    if system is not None:
        if B is not None:
            raise ModelError("linear_plant got a control.StateSpace and a B; give the system alone")
        A, B = system.A, system.B
        state_names = state_names or tuple(system.state_labels)
        input_names = input_names or tuple(system.input_labels)
    elif B is None:
        raise ModelError("linear_plant needs B (n x m), or a control.StateSpace in place of A")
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
        state_units=tuple(state_units or ()),
        input_units=tuple(input_units or ()),
    )


def _state_space(value: object) -> control.StateSpace | None:
    """``value`` if it is a continuous-time python-control state-space system, ``None`` if it is not
    a python-control system at all; other python-control systems are refused."""
    ct = sys.modules.get("control")  # a python-control object means python-control is imported
    if ct is None or not isinstance(value, ct.InputOutputSystem):
        return None
    if not isinstance(value, ct.StateSpace):
        raise ModelError(
            f"linear_plant needs a state-space system, not a {type(value).__name__}; "
            "convert it with control.ss(sys) (and name its states)"
        )
    if value.isdtime(strict=True):
        raise ModelError(
            f"the system is discrete-time (dt = {value.dt}); vadapt plants are continuous-time: "
            "give a continuous-time system, control.ss(A, B, C, D) without dt"
        )
    return value


def _column_if_vector(value: ArrayLike) -> Array:
    arr = np.array(value, dtype=float)
    return arr.reshape(-1, 1) if arr.ndim == 1 else arr
