"""Typed exceptions raised by vadapt.

Every error says what is wrong and how to fix it. The CLI prints them as one-line messages
with exit code 2 (never a traceback). They all derive from :class:`VadaptError`.
"""

from __future__ import annotations


class VadaptError(Exception):
    """Base class of every error vadapt raises on purpose."""


class ModelError(VadaptError, ValueError):
    """A plant, reference model or gain set is not usable as given."""


class ShapeError(ModelError):
    """Matrices whose shapes do not fit together."""


class NonFiniteError(ModelError):
    """A matrix or vector that holds NaN or inf."""


class NotHurwitzError(ModelError):
    """A reference model ``A_m`` with an eigenvalue of non-negative real part."""


class NotPositiveDefiniteError(ModelError):
    """``Q`` or an adaptation gain that is not symmetric positive definite."""


class MatchingError(ModelError):
    """The model-matching conditions (2.7), (5.5)-(5.7) have no solution for a failure."""


class FailureError(ModelError):
    """A failure the plant cannot take: unknown actuator, position outside travel, wrong kind."""


class StepSizeError(VadaptError, ValueError):
    """An integration step outside RK4's stability region for the fastest closed-loop mode."""


class ScenarioError(VadaptError, ValueError):
    """A scenario or campaign file with a missing, unknown or ill-typed key."""


class LimitError(ScenarioError):
    """A request whose estimated work or memory exceeds a limit of :mod:`vadapt.limits`."""


class OutputPathError(VadaptError, ValueError):
    """An output path that cannot be written as asked (a folder for a file, a missing folder...)."""


class VerdictError(VadaptError):
    """An analysis whose result would be meaningless (a diverged simulation, no converged estimate)."""


class RejectedFlightError(VadaptError, RuntimeError):
    """A scenario that cannot be flown as written: a flight condition that does not trim, or a flight
    the simulator stops. A campaign records it as a row with its reason and failing verdicts."""
