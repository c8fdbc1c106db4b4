"""Failure events: parameter changes of a :class:`~vadapt.models.plant.LinearPlant` at given times.

A failure sets (not adds to) any of ``A``, ``Lambda``, ``f``, ``d`` from its time on. The
simulator applies it at the first step boundary at or after ``time``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from vadapt.errors import ModelError
from vadapt.models.plant import LinearPlant
from vadapt.models.validation import Array


@dataclass(frozen=True)
class ParameterChange:
    """At ``time`` (s), replace the given plant parameters. ``label`` names it in reports."""

    time: float
    A: Array | None = None
    Lambda: Array | None = None
    f: Array | None = None
    d: Array | None = None
    label: str = field(default="failure")

    def __post_init__(self) -> None:
        if not np.isfinite(self.time) or self.time < 0:
            raise ModelError(f"failure time {self.time} must be a finite time >= 0 s")

    def apply(self, plant: LinearPlant) -> LinearPlant:
        """The plant after this change."""
        changes = {
            k: v for k, v in (("A", self.A), ("Lambda", self.Lambda), ("f", self.f), ("d", self.d))
            if v is not None
        }
        return plant.changed(**changes)


def plant_segments(
    plant: LinearPlant, failures: Sequence[ParameterChange]
) -> list[tuple[float, LinearPlant]]:
    """``[(t_start, plant), ...]``: the plant in force from each failure time on, sorted."""
    segments = [(0.0, plant)]
    for event in sorted(failures, key=lambda e: e.time):
        current = event.apply(segments[-1][1])
        if event.time == segments[-1][0]:
            segments[-1] = (event.time, current)
        else:
            segments.append((event.time, current))
    return segments
