"""Checks shared by every model object: shapes, finiteness, definiteness, stability.

Each check raises a :mod:`vadapt.errors` exception naming the offending matrix and the fix.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vadapt.errors import (
    NonFiniteError,
    NotHurwitzError,
    NotPositiveDefiniteError,
    ShapeError,
)

Array = NDArray[np.float64]


def as_matrix(name: str, value: ArrayLike, shape: tuple[int | None, int | None]) -> Array:
    """Return ``value`` as a finite float matrix of ``shape`` (``None`` = any size).

    A 1-D input is read as a column vector when ``shape[1] == 1``.
    """
    arr = np.array(value, dtype=float)
    if arr.ndim == 1 and shape[1] == 1:
        arr = arr.reshape(-1, 1)
    if arr.ndim == 0 and shape == (1, 1):
        arr = arr.reshape(1, 1)
    if arr.ndim != 2 or any(s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)):
        want = "x".join("?" if s is None else str(s) for s in shape)
        got = "x".join(str(s) for s in arr.shape)
        raise ShapeError(f"{name} has shape {got} but must be {want}; fix the matrix dimensions")
    check_finite(name, arr)
    return arr


def as_vector(name: str, value: ArrayLike, size: int) -> Array:
    """Return ``value`` (scalar broadcast allowed) as a finite float vector of ``size``."""
    arr = np.array(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    arr = arr.reshape(-1)
    if arr.shape != (size,):
        raise ShapeError(f"{name} has {arr.size} elements but must have {size}; fix its length")
    check_finite(name, arr)
    return arr


def as_gain(name: str, value: ArrayLike, size: int) -> Array:
    """Return a symmetric positive definite ``size x size`` gain.

    A scalar means ``value * I``; a vector means ``diag(value)``.
    """
    arr = np.array(value, dtype=float)
    if arr.ndim == 0:
        arr = float(arr) * np.eye(size)
    elif arr.ndim == 1:
        if arr.size != size:
            raise ShapeError(f"{name} has {arr.size} diagonal elements but must have {size}; fix its length")
        arr = np.diag(arr)
    arr = as_matrix(name, arr, (size, size))
    check_spd(name, arr)
    return arr


def check_finite(name: str, arr: Array) -> None:
    """Raise :class:`NonFiniteError` if ``arr`` holds NaN or inf."""
    if not np.isfinite(arr).all():
        raise NonFiniteError(f"{name} contains NaN or inf; give finite numbers")


def check_spd(name: str, arr: Array) -> None:
    """Raise :class:`NotPositiveDefiniteError` unless ``arr`` is symmetric positive definite."""
    if not np.allclose(arr, arr.T, rtol=1e-10, atol=1e-12):
        raise NotPositiveDefiniteError(f"{name} is not symmetric; use a symmetric matrix (for example a diagonal one)")
    eig_min = float(np.linalg.eigvalsh(arr).min()) if arr.size else 1.0
    if eig_min <= 0:
        raise NotPositiveDefiniteError(
            f"{name} is not positive definite (smallest eigenvalue {eig_min:.3g}); make every eigenvalue > 0"
        )


def check_hurwitz(name: str, arr: Array) -> None:
    """Raise :class:`NotHurwitzError` unless every eigenvalue of ``arr`` has real part < 0."""
    eigs = np.linalg.eigvals(arr)
    worst = eigs[np.argmax(eigs.real)]
    if worst.real >= 0:
        raise NotHurwitzError(
            f"{name} is not Hurwitz: eigenvalue {worst.real:.4g}{worst.imag:+.4g}j has real part "
            ">= 0; a reference model must be stable (check the signs of its diagonal)"
        )


def check_names(kind: str, names: Sequence[str] | None, size: int, default: str) -> tuple[str, ...]:
    """Return ``size`` names, defaulting to ``default0, default1, ...``."""
    if names is None:
        return tuple(f"{default}{i + 1}" for i in range(size))
    names = tuple(str(n) for n in names)
    if len(names) != size:
        raise ShapeError(f"{len(names)} {kind} names given for {size} {kind}s; give one per {kind}")
    if len(set(names)) != size:
        raise ShapeError(f"{kind} names {names} are not unique; rename the duplicates")
    return names


def check_units(kind: str, units: Sequence[str] | None, size: int) -> tuple[str, ...]:
    """Return ``size`` unit strings (``""``: not given), one per ``kind``."""
    if units is None:
        return ("",) * size
    units = tuple(str(u) for u in units)
    if len(units) != size:
        raise ShapeError(f"{len(units)} {kind} units given for {size} {kind}s; give one per {kind}")
    return units
