"""Nominal (fixed-gain) designs and the ideal adaptive gains of the matching conditions.

- :func:`lq_state_feedback`: LQ gain of (3.4)-(3.5) in the thesis's sign convention
  ``delta = k_x^T x`` (ERRATA 7: the usual ``u = -K x`` gives ``k_x = -K``), from SciPy's
  Riccati solver (checked against python-control's ``lqr`` in the tests).
- :func:`alpha_feedforward`: ``k_delta = 1 / g_alpha`` of section 3.2.
- :func:`lq_pi`: LQ with an angle-of-attack integrator (3.11)-(3.12).
- :func:`pseudo_inverse_allocation`: ``K_nom`` of Appendix A.
- :func:`ideal_gains`: ``Theta* = [K_x* K_r* k_f*]`` solving (2.7) / (5.5)-(5.7).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import solve_continuous_are

from vadapt.errors import MatchingError
from vadapt.models.gains import NominalGains
from vadapt.models.plant import LinearPlant, ReferenceModel
from vadapt.models.validation import Array, as_gain


def lq_state_feedback(A: ArrayLike, b: ArrayLike, Q_J: ArrayLike, R_J: ArrayLike) -> Array:
    """LQ state feedback ``k_x`` (``delta = k_x^T x``) minimising (3.5) for ``x_dot = A x + b delta``.

    Returns an (m x n) gain; for a single input its one row is ``k_x^T``.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    b = np.asarray(b, dtype=float).reshape(A.shape[0], -1)
    Q = as_gain("Q_J", Q_J, A.shape[0])
    R = as_gain("R_J", R_J, b.shape[1])
    X = solve_continuous_are(A, b, Q, R)
    return -np.linalg.solve(R, b.T @ X)


def alpha_feedforward(A: Array, b: Array, k_x: Array) -> float:
    """``k_delta = 1/g_alpha``, ``[g_alpha, g_q] = -(A + b k_x^T)^{-1} b`` (section 3.2)."""
    g = -np.linalg.solve(A + b.reshape(-1, 1) @ k_x.reshape(1, -1), b.reshape(-1))
    return 1.0 / float(g[0])


def lq_pi(A_sp: ArrayLike, b_sp: ArrayLike, Q_J: ArrayLike, R_J: ArrayLike) -> tuple[Array, Array, Array]:
    """LQ-PI design of (3.11)-(3.12) on a short-period model ``(A_sp, b_sp)``.

    Augments the state with ``e_I`` (``e_I_dot = alpha - delta_c``) and returns
    ``(A_aug, b_aug, k_x)`` with ``k_x`` of length 3 (``delta = k_x^T [alpha, q, e_I]``).
    """
    A_sp = np.asarray(A_sp, dtype=float)
    b_sp = np.asarray(b_sp, dtype=float).reshape(-1)
    n = A_sp.shape[0]
    A_aug = np.zeros((n + 1, n + 1))
    A_aug[:n, :n] = A_sp
    A_aug[n, 0] = 1.0
    b_aug = np.r_[b_sp, 0.0]
    k_x = lq_state_feedback(A_aug, b_aug, Q_J, R_J).reshape(-1)
    return A_aug, b_aug, k_x


def pseudo_inverse_allocation(
    A_p: Array, B_p: Array, reference: ReferenceModel, B_a: Array
) -> NominalGains:
    """Appendix A: ``K_nom_x = B_a (B_p B_a)^+ (A_m - A_p)``, ``K_nom_r = B_a (B_p B_a)^+ B_m``."""
    W = B_a @ np.linalg.pinv(B_p @ B_a)
    return NominalGains(W @ (reference.A_m - A_p), W @ reference.B_m)


def ideal_gains(
    plant: LinearPlant,
    reference: ReferenceModel,
    nominal: NominalGains | None = None,
    *,
    rtol: float = 1e-8,
) -> Array:
    """Ideal adaptive gains ``Theta* = [K_x* K_r* k_f*]`` (m x (n + l + 1)).

    They solve the matching conditions (2.7), (3.8), (5.5)-(5.7) with the nominal loop inside::

        A + B Lambda (K_nom_x + K_x*) = A_m
        E + B Lambda (K_nom_r + K_r*) = B_m
        B Lambda k_f* + B f + d = 0

    The minimum-norm solution is returned (with m > n it is not unique; every solution makes
    the Lyapunov identities hold). Raises :class:`~vadapt.errors.MatchingError` when no exact
    solution exists (for example a lock that removes the only actuator of an axis).
    """
    n, m, l = plant.n, plant.m, reference.l
    if nominal is None:
        nominal = NominalGains(np.zeros((m, n)), np.zeros((m, l)))
    BL = plant.B * plant.Lambda
    rhs = np.hstack(
        [
            reference.A_m - plant.A - BL @ nominal.K_x,
            reference.B_m - plant.E - BL @ nominal.K_r,
            -(plant.B @ plant.f + plant.d).reshape(-1, 1),
        ]
    )
    theta, *_ = np.linalg.lstsq(BL, rhs, rcond=None)
    residual = BL @ theta - rhs
    scale = max(1.0, float(np.abs(rhs).max()))
    if float(np.abs(residual).max()) > rtol * scale * 1e3:
        row, col = np.unravel_index(np.argmax(np.abs(residual)), residual.shape)
        block = "K_x* (A_m - A)" if col < n else ("K_r* (B_m)" if col < n + l else "k_f* (f)")
        state = plant.state_names[row]
        raise MatchingError(
            f"the matching conditions have no solution: B Lambda cannot produce the {block} "
            f"term in the {state!r} equation (residual {float(np.abs(residual).max()):.3g}); "
            "the failed plant lacks control authority there, so perfect model following is "
            "impossible and the adaptive law has no ideal gains to converge to"
        )
    return theta
