"""Modal table of a linear system: damping ratio, natural frequency (rad/s), time constant (s)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from vadapt.models.validation import Array

ZERO_TOL = 1e-9
"""Modulus (1/s) below which an eigenvalue counts as zero (:func:`modal_table`)."""


@dataclass(frozen=True)
class Mode:
    """One mode: an oscillatory pair (``zeta``, ``omega_n`` in rad/s), a first-order root (``tau`` in
    s) or a ``zero`` eigenvalue (``|lambda| <`` :data:`ZERO_TOL`) that no structure explains: a
    mode that does not decay, which every spec fails."""

    kind: Literal["oscillatory", "first_order", "zero"]
    eigenvalue: complex
    zeta: float | None
    omega_n: float | None
    tau: float | None

    @property
    def stable(self) -> bool:
        """Real part < 0."""
        return self.eigenvalue.real < 0

    def as_dict(self) -> dict:
        """JSON-ready form (``eigenvalue`` as [re, im])."""
        return {
            "kind": self.kind,
            "eigenvalue": [self.eigenvalue.real, self.eigenvalue.imag],
            "zeta": self.zeta,
            "omega_n": self.omega_n,
            "tau": self.tau,
        }

    def describe(self) -> str:
        """One line with units."""
        if self.kind == "oscillatory":
            return f"oscillatory: zeta = {self.zeta:.3f}, omega_n = {self.omega_n:.3f} rad/s"
        if self.kind == "zero":
            return f"zero: |lambda| = {abs(self.eigenvalue):.3g} 1/s < {ZERO_TOL:g} 1/s, does not decay"
        return f"first order: tau = {self.tau:.3f} s (eigenvalue {self.eigenvalue.real:.4g} 1/s)"


def near_zero(eigenvalues: Array, *, zero_tol: float = ZERO_TOL) -> int:
    """How many of ``eigenvalues`` have ``|lambda| < zero_tol`` (1/s): those :func:`modal_table` leaves out."""
    return int(np.count_nonzero(np.abs(np.asarray(eigenvalues, dtype=complex)) < zero_tol))


def modal_table(eigenvalues: Array, *, zero_tol: float = ZERO_TOL, structural_zeros: int | None = None) -> list[Mode]:
    """Group eigenvalues into modes, slowest first, leaving out zero eigenvalues (``|lambda| < zero_tol``).

    A complex pair gives ``zeta = -Re/|lambda|``, ``omega_n = |lambda|``; a real root gives
    ``tau = -1/Re`` (negative for an unstable root).

    Parameters
    ----------
    eigenvalues : array_like
        Eigenvalues (1/s), complex pairs given both ways.
    zero_tol : float, default 1e-9
        Modulus (1/s) below which an eigenvalue counts as zero.
    structural_zeros : int, optional
        How many zero eigenvalues the system has by its structure (an RLAS (2.15): ``m -
        rank(B Lambda)``, :attr:`vadapt.analysis.rlas.RLAS.structural_zeros`). That many of the
        smallest are left out and any further zero eigenvalue is kept as a ``zero`` mode, which
        does not decay (a spec fails it). Default: every zero eigenvalue is left out
        (:func:`near_zero` counts them).

    Returns
    -------
    list of Mode
        ``kind``, ``eigenvalue``, ``zeta`` (dimensionless), ``omega_n`` (rad/s), ``tau`` (s).

    Examples
    --------
    >>> import vadapt as va
    >>> for mode in va.modal_table([-1 + 2j, -1 - 2j, -3.0, 0.0]):
    ...     print(mode.describe())
    oscillatory: zeta = 0.447, omega_n = 2.236 rad/s
    first order: tau = 0.333 s (eigenvalue -3 1/s)
    >>> [md.kind for md in va.modal_table([-3.0, 0.0, 1e-12], structural_zeros=1)]
    ['zero', 'first_order']
    """
    eigs = np.asarray(eigenvalues, dtype=complex)
    if structural_zeros is not None and structural_zeros < 0:
        raise ValueError(f"structural_zeros = {structural_zeros} must be >= 0")
    zeros = np.flatnonzero(np.abs(eigs) < zero_tol)
    left_out = set(
        zeros.tolist()
        if structural_zeros is None
        else zeros[np.argsort(np.abs(eigs[zeros]))][:structural_zeros].tolist()
    )
    modes: list[Mode] = []
    for k, lam in enumerate(eigs):
        if k in left_out:
            continue
        if abs(lam) < zero_tol:
            modes.append(Mode("zero", complex(lam), None, None, None))
        elif abs(lam.imag) > 1e-9 * max(1.0, abs(lam)):
            if lam.imag < 0:
                continue
            w = abs(lam)
            modes.append(Mode("oscillatory", complex(lam), float(-lam.real / w), float(w), None))
        else:
            modes.append(Mode("first_order", complex(lam.real, 0.0), None, None, float(-1 / lam.real)))
    return sorted(modes, key=lambda md: abs(md.eigenvalue))
