"""Failure events: parameter changes of a :class:`~vadapt.models.plant.LinearPlant` at given times.

A failure sets (not adds to) any of ``A``, ``Lambda``, ``f``, ``d`` from its time on. The
simulator applies it at the first step boundary at or after ``time``.

Actuator failures use the same words on every plant (``[[failures]] actuator = ..., kind = ...``):
``lock`` (at ``position`` or ``fraction`` of travel), ``hardover`` (locked at the end of its travel),
``float`` (no effect, trailing at trim), ``effectiveness`` (``Lambda_ii``), ``engine_out`` (an
engine locked at zero thrust); :func:`failure_event` combines them into one change.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike

from vadapt.control.saturation import Saturation
from vadapt.errors import FailureError, ModelError
from vadapt.models.plant import LinearPlant
from vadapt.models.validation import Array, as_matrix


@dataclass(frozen=True)
class ParameterChange:
    """At ``time`` (s), replace the given plant parameters. ``label`` names it in reports.

    A failure sets (not adds to) the parameters it gives; those left ``None`` keep their values.

    Parameters
    ----------
    time : float
        When it happens (s, >= 0); applied at the first step boundary at or after it.
    A : array_like, optional
        The new state matrix (n x n).
    Lambda : array_like, optional
        The new actuator effectiveness (m-vector; 0 = dead, (0, 1) = partial loss).
    f : array_like, optional
        The new input offset (m-vector), for example a locked actuator's position.
    d : array_like, optional
        The new state disturbance (n-vector).
    label : str, default "failure"
        Its name in reports.

    Raises
    ------
    ModelError
        On a negative or non-finite time; shapes are checked when it is applied to a plant.

    Examples
    --------
    >>> import vadapt as va
    >>> plant = va.linear_plant([[-1.0, 0.0], [0.0, -2.0]], [[1.0, 0.0], [0.0, 1.0]])
    >>> fail = va.ParameterChange(5.0, Lambda=[0.0, 1.0], f=[0.1, 0.0], label="actuator 1 stuck at 0.1")
    >>> failed = fail.apply(plant)
    >>> failed.Lambda.tolist(), failed.f.tolist(), failed.A is plant.A
    ([0.0, 1.0], [0.1, 0.0], True)
    """

    time: float
    A: Array | None = None
    Lambda: Array | None = None
    f: Array | None = None
    d: Array | None = None
    label: str = field(default="failure")

    def __post_init__(self) -> None:
        if not np.isfinite(self.time) or self.time < 0:
            raise ModelError(f"failure time {self.time} must be a finite time >= 0 s")

    def __eq__(self, other: object) -> bool:
        """Equal when the same time, label and parameters (arrays compared element by element)."""
        if other.__class__ is not self.__class__:
            return NotImplemented
        same = lambda a, b: a is b or (a is not None and b is not None and np.array_equal(a, b))  # noqa: E731
        return (self.time, self.label) == (other.time, other.label) and all(
            same(getattr(self, k), getattr(other, k)) for k in ("A", "Lambda", "f", "d")
        )

    def __hash__(self) -> int:
        """Consistent with ``==``: equal changes hash equal (the arrays by shape and value, -0.0 as 0.0)."""

        def key(a: object) -> object:
            if a is None:
                return None
            v = np.asarray(a, dtype=float) + 0.0  # -0.0 + 0.0 is 0.0: array_equal calls them equal
            return v.shape, v.tobytes()

        return hash((self.time, self.label, *(key(getattr(self, k)) for k in ("A", "Lambda", "f", "d"))))

    def __getstate__(self) -> dict:
        """Pickled as its fields alone: the memo of :meth:`apply` holds this process's plants."""
        return {k: v for k, v in self.__dict__.items() if k != _MEMO}

    def apply(self, plant: LinearPlant) -> LinearPlant:
        """The plant after this change.

        The last plant applied to and its result are remembered outside the dataclass fields (so
        ``fields``, ``asdict``, ``replace``, equality and pickling see a plain value): a scenario
        checks its failures on the plant when it is read, and the simulator applies them to the
        same plant again.
        """
        memo = self.__dict__.get(_MEMO)
        if memo is not None and memo[0] is plant:
            return memo[1]
        changes = {
            k: v for k, v in (("A", self.A), ("Lambda", self.Lambda), ("f", self.f), ("d", self.d)) if v is not None
        }
        failed = plant.changed(**changes)
        object.__setattr__(self, _MEMO, (plant, failed))
        return failed


#: The instance attribute (not a dataclass field) where :meth:`ParameterChange.apply` keeps
#: ``(plant, failed plant)`` of its last call.
_MEMO = "_applied"


def plant_segments(plant: LinearPlant, failures: Sequence[ParameterChange]) -> list[tuple[float, LinearPlant]]:
    """``[(t_start, plant), ...]``: the plant in force from each failure time on, sorted."""
    segments = [(0.0, plant)]
    for event in sorted(failures, key=lambda e: e.time):
        current = event.apply(segments[-1][1])
        if event.time == segments[-1][0]:
            segments[-1] = (event.time, current)
        else:
            segments.append((event.time, current))
    return segments


# --- actuator failures: the same words on every plant ----------------------------------------

#: ``[[failures]] kind = ...`` of an actuator failure, on every plant that has the actuator.
FailureKind = Literal["lock", "hardover", "float", "effectiveness", "engine_out"]


class Actuated(Protocol):
    """What the failure words need of a plant: its inputs' names, limits, units and engines."""

    plant: LinearPlant
    limits: Saturation
    units: Mapping[str, str]
    engines: tuple[str, ...]

    def index(self, actuator: str) -> int:
        """0-based column of ``actuator`` in ``B``; a clear error for an unknown name."""
        ...


@dataclass(frozen=True)
class Actuators:
    """A :class:`Actuated` for a plant given by its matrices: inputs named by the plant, limits of its
    saturation, units (default ``"input units"``), no engines unless named."""

    plant: LinearPlant
    limits: Saturation
    units: Mapping[str, str] = field(default_factory=dict)
    engines: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "units", {n: self.units.get(n, "input units") for n in self.plant.input_names})

    def index(self, actuator: str) -> int:
        """0-based column of ``actuator`` in ``B``."""
        names = self.plant.input_names
        if actuator not in names:
            raise ModelError(f"unknown actuator {actuator!r}; the plant's inputs are {', '.join(names)}")
        return names.index(actuator)


@dataclass(frozen=True)
class ActuatorFailure:
    """One failed actuator: ``Lambda_ii = effectiveness`` and ``f_i = position`` in (5.1)."""

    actuator: str
    effectiveness: float
    position: float
    description: str


def lock(model: Actuated, actuator: str, position: float) -> ActuatorFailure:
    """Actuator stuck at ``position`` (rad, or throttle units): ``Lambda_ii = 0``, ``f_i = position``.

    ``position`` is a variation from trim and must lie within the actuator's limits (Table 5.1 for the transport).
    """
    i = model.index(actuator)
    lo, hi = float(model.limits.u_min[i]), float(model.limits.u_max[i])
    unit = model.units[actuator]
    if not lo <= position <= hi:
        raise ModelError(
            f"{actuator} cannot lock at {position:g} {unit}: its travel is [{lo:g}, {hi:g}] {unit} (from trim)"
        )
    return ActuatorFailure(actuator, 0.0, float(position),
                           f"{actuator} locked at {position:+.4g} {unit}")  # fmt: skip


def travel_position(model: Actuated, actuator: str, fraction: float) -> float:
    """Position at ``fraction`` of the travel: ``-1`` = ``u_min``, ``0`` = trim, ``+1`` = ``u_max``.

    Section 5.4: ``f(5) = 0.2 e1_min`` is fraction ``-0.2`` of e1.
    """
    i = model.index(actuator)
    if not -1.0 <= fraction <= 1.0:
        raise ModelError(
            f"fraction of travel {fraction:g} for {actuator} is outside [-1, 1] (-1 = lower limit, +1 = upper limit)"
        )
    limit = model.limits.u_max[i] if fraction >= 0 else -model.limits.u_min[i]
    if not np.isfinite(limit):
        raise ModelError(f"{actuator} has no finite travel limit: give the plant's u_min and u_max to use fractions")
    return float(fraction * limit)


def lock_at_fraction(model: Actuated, actuator: str, fraction: float) -> ActuatorFailure:
    """Actuator stuck at ``fraction`` of its travel (:func:`travel_position`)."""
    failure = lock(model, actuator, travel_position(model, actuator, fraction))
    return ActuatorFailure(failure.actuator, 0.0, failure.position,
                           f"{failure.description} ({fraction:+.0%} of travel)")  # fmt: skip


def partial_loss(model: Actuated, actuator: str, effectiveness: float) -> ActuatorFailure:
    """Loss of effectiveness: ``Lambda_ii = effectiveness`` in ``[0, 1]``, ``f_i = 0``."""
    model.index(actuator)
    if not 0.0 <= effectiveness <= 1.0:
        raise ModelError(
            f"effectiveness {effectiveness:g} of {actuator} must be in [0, 1] (1 = healthy, 0 = no effect)"
        )
    return ActuatorFailure(actuator, float(effectiveness), 0.0,
                           f"{actuator} at {effectiveness:.0%} effectiveness")  # fmt: skip


def engine_out(model: Actuated, engine: str) -> ActuatorFailure:
    """Engine giving zero thrust: locked at ``t_min`` (failure 3, section 5.4.3)."""
    if engine not in model.engines:
        model.index(engine)
        engines = f"the engines are {', '.join(model.engines)}" if model.engines else "the plant has no engines"
        raise ModelError(f"{engine!r} is not an engine; {engines}")
    failure = lock(model, engine, float(model.limits.u_min[model.index(engine)]))
    return ActuatorFailure(engine, 0.0, failure.position, f"{engine} out (zero thrust)")


def float_surface(model: Actuated, surface: str) -> ActuatorFailure:
    """A surface disconnected from its actuator, trailing at trim: ``Lambda_ii = 0``, ``f_i = 0``.

    The linear model has no hinge-moment dynamics, so a floating surface is modelled as
    aligned with the trimmed flow: no control power and no offset (docs/transport.md). A
    surface that also weathervanes with the state is this plus a new ``A_p``
    (``A_p + b_i g^T``) in :func:`failure_event`.
    """
    if surface in model.engines:
        raise ModelError(f"{surface!r} is an engine, not a surface; use engine_out or lock")
    model.index(surface)
    return ActuatorFailure(surface, 0.0, 0.0, f"{surface} floating (trail at trim)")


#: kind -> the sets of values it takes (exactly one of them), on every plant.
FAILURE_VALUES: dict[str, tuple[frozenset[str], ...]] = {
    "lock": (frozenset({"position"}), frozenset({"fraction"})),
    "hardover": (frozenset(), frozenset({"fraction"})),
    "float": (frozenset(),),
    "effectiveness": (frozenset({"effectiveness"}),),
    "engine_out": (frozenset(),),
}


def check_failure_values(actuator: str, kind: str, given: set[str]) -> None:
    """Refuse an unknown ``kind``, or values (``given``: of ``position``, ``fraction``,
    ``effectiveness``) that ``kind`` does not take (:class:`~vadapt.errors.FailureError`)."""
    if kind not in FAILURE_VALUES:
        raise FailureError(f"unknown failure kind {kind!r}; use one of {', '.join(FAILURE_VALUES)}")
    if frozenset(given) not in FAILURE_VALUES[kind]:
        need = " or ".join(next(iter(s)) if s else "no value" for s in FAILURE_VALUES[kind])
        raise FailureError(f"a {kind!r} failure of {actuator} takes {need}, got {sorted(given)}")


def actuator_failure(
    model: Actuated,
    actuator: str,
    kind: FailureKind,
    *,
    position: float | None = None,
    fraction: float | None = None,
    effectiveness: float | None = None,
) -> ActuatorFailure:
    """A failure described as data (scenario files, ``[failures]`` of transport.toml).

    ``kind = "lock"`` takes ``position`` (actuator units) or ``fraction`` of travel;
    ``"hardover"`` (locked at the end of its travel) takes ``fraction`` = +1 (default) or -1;
    ``"effectiveness"`` takes ``effectiveness``; ``"engine_out"`` and ``"float"`` take nothing.
    """
    given = {k for k, v in (("position", position), ("fraction", fraction),
                            ("effectiveness", effectiveness)) if v is not None}  # fmt: skip
    check_failure_values(actuator, kind, given)
    if kind == "hardover":
        if fraction is not None and abs(fraction) != 1.0:
            raise ModelError(f"a 'hardover' failure of {actuator} takes fraction = 1 or -1 (the end of travel)")
        failure = lock_at_fraction(model, actuator, 1.0 if fraction is None else float(fraction))
        return replace(failure, description=f"{failure.description}, hardover")
    if kind == "lock":
        if position is not None:
            return lock(model, actuator, position)
        return lock_at_fraction(model, actuator, float(fraction))  # type: ignore[arg-type]
    if kind == "effectiveness":
        return partial_loss(model, actuator, float(effectiveness))  # type: ignore[arg-type]
    if kind == "engine_out":
        return engine_out(model, actuator)
    return float_surface(model, actuator)


def failure_event(
    model: Actuated,
    time: float,
    *failures: ActuatorFailure,
    A: ArrayLike | None = None,
    after: ParameterChange | None = None,
    label: str | None = None,
) -> ParameterChange:
    """All of ``failures`` (and a new ``A_p``, for aerodynamic changes) at ``time`` (s).

    The event holds the plant's whole failure state from ``time`` on (``A``, ``Lambda``, ``f``):
    to keep the failures of an earlier event, pass it as ``after``. Naming an actuator twice
    is an error.
    """
    names = [f.actuator for f in failures]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ModelError(f"actuator(s) {', '.join(twice)} named twice in one failure event")
    if not failures and A is None:
        raise ModelError("a failure event needs at least one actuator failure or a new A")
    base = model.plant if after is None else after.apply(model.plant)
    lam, f = base.Lambda.copy(), base.f.copy()
    new_A = base.A if A is None else as_matrix("A (failed A_p)", A, base.A.shape)
    for failure in failures:
        i = model.index(failure.actuator)
        lam[i], f[i] = failure.effectiveness, failure.position
    parts = [x.description for x in failures] + ([] if A is None else ["new A_p"])
    return ParameterChange(time=float(time), A=new_A, Lambda=lam, f=f,
                           label=label or ", ".join(parts))  # fmt: skip
