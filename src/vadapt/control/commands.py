"""Pilot / guidance commands ``r(t)``: constant, step, doublets, schedule, random square wave.

Every command is piecewise constant and compiles to a :class:`Schedule` (``times``, ``values``;
value ``i`` holds from ``times[i]`` to ``times[i+1]``, zero before ``times[0]``). The simulator
holds the command over each integration step at its mid-step value, so switches on the step
grid are integrated exactly.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from vadapt.errors import ModelError
from vadapt.models.validation import Array


@dataclass(frozen=True)
class Schedule:
    """Explicit piecewise-constant command: ``values[i]`` from ``times[i]`` to ``times[i+1]``.

    Parameters
    ----------
    times : array_like
        Switch times (s), strictly increasing; the command is zero before ``times[0]``.
    values : array_like
        One row of l command values per time (a vector: one channel), in command units.

    Raises
    ------
    ModelError
        When the lengths differ, the times do not increase or a value is not finite.

    Examples
    --------
    >>> import vadapt as va
    >>> sch = va.Schedule([0.0, 2.0, 5.0], [0.0, 0.1, -0.05])
    >>> sch([1.0, 2.0, 9.0]).ravel().tolist()
    [0.0, 0.1, -0.05]
    """

    times: Array
    values: Array

    def __post_init__(self) -> None:
        t = np.asarray(self.times, dtype=float).reshape(-1)
        v = np.asarray(self.values, dtype=float)
        if v.ndim == 1:
            v = v.reshape(-1, 1)
        if v.shape[0] != t.size or t.size == 0:
            raise ModelError(f"schedule has {t.size} times but {v.shape[0]} values; give one value per time")
        if np.any(np.diff(t) <= 0):
            raise ModelError("schedule times must increase strictly; sort them and drop repeats")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            raise ModelError("schedule times and values must be finite numbers")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "values", v)

    def to_schedule(self, t_final: float, n_commands: int) -> Schedule:
        """Return self; a one-column schedule on a multi-command model drives channel 0."""
        if self.values.shape[1] == n_commands:
            return self
        if self.values.shape[1] != 1:
            raise ModelError(f"schedule has {self.values.shape[1]} channels but the model has {n_commands} commands")
        pad = np.zeros((self.times.size, n_commands - 1))
        return Schedule(self.times, np.hstack([self.values, pad]))

    def largest(self) -> Array:
        """The value (``l``, command units) of largest 2-norm: where adaptation is fastest."""
        return self.values[np.argmax(np.linalg.norm(self.values, axis=1))]

    def __call__(self, t: ArrayLike) -> Array:
        """Command value(s) at time(s) ``t`` (shape ``(..., l)``)."""
        t = np.asarray(t, dtype=float)
        idx = np.searchsorted(self.times, t, side="right") - 1
        out = self.values[np.maximum(idx, 0)]  # np.clip's dispatch costs more than the lookup
        return np.where((idx >= 0)[..., None], out, 0.0)


def _unit(channel: int, n: int) -> Array:
    e = np.zeros(n)
    e[channel] = 1.0
    return e


def _check_channel(channel: int, n_commands: int) -> None:
    if not 0 <= channel < n_commands:
        raise ModelError(f"command channel {channel} does not exist; the model has channels 0..{n_commands - 1}")


@dataclass(frozen=True)
class Constant:
    """``r(t) = value`` for all t (one value per channel, or a scalar for channel ``channel``).

    Parameters
    ----------
    value : float or sequence of float
        The command (command units): a scalar for one channel, or one value per channel.
    channel : int, default 0
        The channel a scalar drives (0-based).

    Raises
    ------
    ModelError
        (when compiled for a model) On a channel the model lacks or a wrong number of values.

    Examples
    --------
    >>> import vadapt as va
    >>> va.Constant(0.1, channel=1).to_schedule(10.0, 2).values.tolist()
    [[0.0, 0.1]]
    """

    value: float | Sequence[float]
    channel: int = 0

    def to_schedule(self, t_final: float, n_commands: int) -> Schedule:
        """Compile to a :class:`Schedule`."""
        v = np.atleast_1d(np.asarray(self.value, dtype=float))
        if v.size == 1:
            _check_channel(self.channel, n_commands)
            v = v[0] * _unit(self.channel, n_commands)
        elif v.size != n_commands:
            raise ModelError(f"constant command has {v.size} values for {n_commands} channels")
        return Schedule(np.array([0.0]), v.reshape(1, -1))


@dataclass(frozen=True)
class Step:
    """``r = initial`` before ``time``, ``value`` after, on channel ``channel``.

    Parameters
    ----------
    time : float
        Step time (s).
    value : float
        Command after the step (command units).
    initial : float, default 0.0
        Command before the step.
    channel : int, default 0
        The channel it drives (0-based).

    Raises
    ------
    ModelError
        (when compiled for a model) On a channel the model lacks.

    Examples
    --------
    >>> import vadapt as va
    >>> sch = va.Step(1.0, 0.2).to_schedule(5.0, 1)
    >>> sch([0.5, 1.5]).ravel().tolist()
    [0.0, 0.2]
    """

    time: float
    value: float
    initial: float = 0.0
    channel: int = 0

    def to_schedule(self, t_final: float, n_commands: int) -> Schedule:
        """Compile to a :class:`Schedule`."""
        _check_channel(self.channel, n_commands)
        e = _unit(self.channel, n_commands)
        if self.time <= 0:
            return Schedule(np.array([0.0]), (self.value * e).reshape(1, -1))
        return Schedule(np.array([0.0, self.time]), np.vstack([self.initial * e, self.value * e]))


@dataclass(frozen=True)
class Doublets:
    """Doublets on one channel: ``+amplitude`` for ``width`` s then ``-amplitude`` for ``width`` s.

    One doublet starts at each of ``starts`` (s); the command is zero between doublets.

    Parameters
    ----------
    amplitude : float
        Doublet amplitude (command units).
    width : float
        Duration of each half (s), > 0.
    starts : sequence of float, default (1.0,)
        Start times (s), at least ``2 width`` apart.
    channel : int, default 0
        The channel they drive (0-based).

    Raises
    ------
    ModelError
        (when compiled for a model) On a width <= 0, overlapping doublets or a missing channel.

    Examples
    --------
    >>> import vadapt as va
    >>> sch = va.Doublets(0.1, 2.0, [1.0]).to_schedule(10.0, 1)
    >>> sch.times.tolist(), sch.values.ravel().tolist()
    ([0.0, 1.0, 3.0, 5.0], [0.0, 0.1, -0.1, 0.0])
    """

    amplitude: float
    width: float
    starts: Sequence[float] = (1.0,)
    channel: int = 0

    def to_schedule(self, t_final: float, n_commands: int) -> Schedule:
        """Compile to a :class:`Schedule`."""
        _check_channel(self.channel, n_commands)
        if self.width <= 0:
            raise ModelError(f"doublet width must be > 0 s (got {self.width})")
        starts = sorted(float(s) for s in self.starts)
        if any(b < a + 2 * self.width for a, b in itertools.pairwise(starts)):
            raise ModelError("doublets overlap: space their starts by at least 2 x width")
        e = _unit(self.channel, n_commands)
        times, values = [0.0], [0.0 * e]
        for s in starts:
            for t, v in ((s, self.amplitude), (s + self.width, -self.amplitude), (s + 2 * self.width, 0.0)):
                if t <= times[-1]:
                    values[-1] = v * e
                else:
                    times.append(t)
                    values.append(v * e)
        return Schedule(np.array(times), np.array(values))


@dataclass(frozen=True)
class SquareWave:
    """Random-amplitude square wave on one channel (figs 3-2, 3-12).

    The sign alternates every ``period / 2`` s; each half-period's magnitude is drawn
    uniformly from ``[min_fraction * amplitude, amplitude]`` with ``numpy.random.default_rng(seed)``
    (same seed, same signal).

    Parameters
    ----------
    amplitude : float
        Largest magnitude (command units).
    period : float
        Full period (s), > 0.
    seed : int
        Seed of the magnitudes, >= 0.
    min_fraction : float, default 0.25
        Smallest magnitude as a fraction of ``amplitude``.
    channel : int, default 0
        The channel it drives (0-based).
    first_sign : float, default 1.0
        Sign of the first half-period.

    Raises
    ------
    ModelError
        (when compiled for a model) On a period <= 0, a bad seed or a missing channel.

    Examples
    --------
    >>> import numpy as np
    >>> import vadapt as va
    >>> sch = va.SquareWave(0.1, 10.0, seed=3).to_schedule(20.0, 1)
    >>> np.diff(sch.times[:3]).tolist()                       # switches every half period (s)
    [5.0, 5.0]
    >>> bool(np.all((np.abs(sch.values) >= 0.025) & (np.abs(sch.values) <= 0.1)))
    True
    """

    amplitude: float
    period: float
    seed: int
    min_fraction: float = 0.25
    channel: int = 0
    first_sign: float = field(default=1.0)

    def to_schedule(self, t_final: float, n_commands: int) -> Schedule:
        """Compile to a :class:`Schedule` covering ``[0, t_final]`` (memoised: a scenario compiles
        its command more than once, and drawing from a new generator costs more than the rest)."""
        try:
            hash(self)
        except TypeError:  # an array given for a number: not memoised
            return self._compile(t_final, n_commands)
        return _square_schedule(self, float(t_final), int(n_commands))

    def _compile(self, t_final: float, n_commands: int) -> Schedule:
        _check_channel(self.channel, n_commands)
        if self.period <= 0:
            raise ModelError(f"square-wave period must be > 0 s (got {self.period})")
        if not isinstance(self.seed, int | np.integer) or self.seed < 0:
            raise ModelError(f"square-wave seed must be an integer >= 0 (got {self.seed!r})")
        half = self.period / 2
        k = int(np.ceil(t_final / half)) + 1
        rng = np.random.default_rng(self.seed)
        mags = rng.uniform(self.min_fraction * self.amplitude, self.amplitude, size=k)
        signs = self.first_sign * (-1.0) ** np.arange(k)
        times = half * np.arange(k)
        return Schedule(times, (mags * signs)[:, None] * _unit(self.channel, n_commands))


@functools.lru_cache(maxsize=1024)
def _square_schedule(wave: SquareWave, t_final: float, n_commands: int) -> Schedule:
    return wave._compile(t_final, n_commands)


Command = Constant | Step | Doublets | Schedule | SquareWave
