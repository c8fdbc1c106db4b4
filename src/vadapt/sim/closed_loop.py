"""Closed loop = plant + adaptive law (reference model, nominal gains, saturation inside the law).

Built with :func:`closed_loop`, in the style of ``control.interconnect``: the pieces are
validated against each other once, here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike

from vadapt.control.law import AdaptiveLaw
from vadapt.errors import ModelError
from vadapt.models.layout import StateLayout
from vadapt.models.plant import LinearPlant
from vadapt.models.validation import Array


@dataclass(frozen=True)
class ClosedLoop:
    """A plant under the adaptive law. ``layout`` names the closed-loop state."""

    plant: LinearPlant
    law: AdaptiveLaw

    @cached_property
    def layout(self) -> StateLayout:
        """Closed-loop state layout (computed once: the plant and the law are immutable)."""
        return StateLayout(self.plant.n, self.plant.m, self.law.l, self.law.saturation.rate_limited)

    def initial_state(self) -> Array:
        """``[x0, x_m0 = 0, e_Delta = 0, Theta0, lambda_hat0]`` (+ actuators at 0, the trim)."""
        act = np.zeros(self.plant.m if self.law.saturation.rate_limited else 0)
        return np.concatenate([self.plant.x0, self.law.initial_state(), act])

    @cached_property
    def omega_affine(self) -> tuple[Array, Array]:
        """``(w0, M)`` with :func:`omega_mc` ``(r) = w0 + M r`` for every command ``r`` (``x_mc`` is
        linear in ``r``): ``omega_mc`` at 0 and, column by column, at each unit command less ``w0``
        (computed once: the law is immutable)."""
        w0 = omega_mc(self, np.zeros(self.law.l))
        M = np.stack([omega_mc(self, e) - w0 for e in np.eye(self.law.l)], axis=1)
        w0.setflags(write=False)
        M.setflags(write=False)
        return w0, M

    @property
    def command_names(self) -> tuple[str, ...]:
        """Names of the commands (from the reference model)."""
        return self.law.reference.command_names


def closed_loop(plant: LinearPlant, law: AdaptiveLaw) -> ClosedLoop:
    """Close ``law`` around ``plant``, checking their dimensions agree.

    Parameters
    ----------
    plant : LinearPlant
        The plant (before any failure).
    law : AdaptiveLaw
        The law, with its reference model, nominal gains and saturation.

    Returns
    -------
    ClosedLoop
        ``loop.layout`` names the closed-loop state ``[x, x_m, e_Delta, Theta, lambda_hat]``.

    Raises
    ------
    ModelError
        When the plant's states, inputs or commands do not match the law's.

    Examples
    --------
    >>> import vadapt as va
    >>> law = va.adaptive_law(va.ReferenceModel([[-2.0]], [[2.0]]),
    ...                       va.adaptive_gains(B_s=[[1.0]], n_commands=1, Q=1.0))
    >>> loop = va.closed_loop(va.linear_plant([[-1.0]], [[1.0]]), law)
    >>> loop.layout.size                                # x, x_m, e_Delta, 3 gains, lambda_hat
    7
    """
    if plant.n != law.n:
        raise ModelError(f"plant has {plant.n} states but the reference model has {law.n}; they must match")
    if plant.m != law.m:
        raise ModelError(f"plant has {plant.m} inputs but the law's B_s has {law.m} columns")
    if plant.E.shape[1] != law.l:
        raise ModelError(f"plant E has {plant.E.shape[1]} command columns but the reference model has {law.l} commands")
    return ClosedLoop(plant, law)


def omega_mc(loop: ClosedLoop, r_c: ArrayLike) -> Array:
    """``omega_mc = [x_mc; r_c; 1]``, ``x_mc = -A_m^{-1} B_m r_c``: the regressor at the equilibrium of a
    constant command ``r_c`` (proof of Theorem 2.2)."""
    r = np.asarray(r_c, dtype=float).reshape(-1)
    return np.concatenate((loop.law.reference.steady_state(r), r, (1.0,)))


def las_matrix(
    loop: ClosedLoop, r_c: Array, *, plant: LinearPlant | None = None, theta_xc: Array | None = None
) -> Array:
    """The Linear Asymptotic System (2.11), generalised to m inputs, for a constant command ``r_c``.

    With ``omega_mc = [x_mc; r_c; 1]``, ``x_mc = -A_m^{-1} B_m r_c`` and ``w = Gamma_omega^T omega_mc``::

        d/dt [e_a; vec(Theta_a)] = [[A_m + B Lambda Theta_xc,  B Lambda (I_m kron omega_mc^T)],
                                    [-(Gamma_u B_s^T P) kron w,  0                          ]]

    (row-major ``vec``). For m = 1 and ``Gamma_u = 1`` this is (2.11) with ``b_m -> B_s`` and
    ``lambda_delta b_m -> B Lambda``. ``plant`` (default: the loop's) is the failed plant whose
    ``B Lambda`` enters the error dynamics; ``theta_xc`` (m x n, default 0) is the limit of the
    state-feedback gain error.
    """
    plant = plant or loop.plant
    law = loop.law
    n, m, p = law.n, law.m, law.p
    w_mc = omega_mc(loop, r_c)
    BL = plant.B * plant.Lambda
    th = np.zeros((m, n)) if theta_xc is None else np.asarray(theta_xc, dtype=float).reshape(m, n)
    w = law.gains.Gamma_omega.T @ w_mc
    S = law.gains.Gamma_u @ law.gains.B_s.T @ law.P
    top = np.hstack([law.reference.A_m + BL @ th, BL @ np.kron(np.eye(m), w_mc[None, :])])
    bottom = np.hstack([-np.kron(S, w[:, None]), np.zeros((m * p, m * p))])
    return np.vstack([top, bottom])


def rlas_matrix(
    loop: ClosedLoop, r_c: Array, *, plant: LinearPlant | None = None, theta_xc: Array | None = None
) -> tuple[Array, float, Array]:
    """The RLAS (2.15), generalised to m inputs: ``(matrix, gamma, omega_mc)``.

    ``d/dt [e_a; delta_a] = [[A_m + B Lambda Theta_xc, B Lambda], [-gamma Gamma_u B_s^T P, 0]]``
    with ``delta_a = Theta_a omega_mc`` and ``gamma = omega_mc^T Gamma_omega omega_mc``
    (ERRATA 2; derivation in docs/rlas.md). Its nonzero eigenvalues are those of
    :func:`las_matrix`.
    """
    matrices, gamma, w_mc = rlas_matrices(loop, r_c, [plant or loop.plant], theta_xc=theta_xc)
    return matrices[0], gamma, w_mc


def rlas_matrices(
    loop: ClosedLoop, r_c: Array, plants: Sequence[LinearPlant], *, theta_xc: Array | None = None
) -> tuple[Array, float, Array]:
    """:func:`rlas_matrix` of each of ``plants`` (failure segments) at once: ``(matrices, gamma,
    omega_mc)``, ``matrices`` stacked ``(len(plants), n + m, n + m)``; only ``B Lambda`` differs."""
    law = loop.law
    n, m = law.n, law.m
    w_mc = omega_mc(loop, r_c)
    gamma = rlas_gamma(loop, r_c, w_mc)
    th = np.zeros((m, n)) if theta_xc is None else np.asarray(theta_xc, dtype=float).reshape(m, n)
    BL = np.stack([plant.B * plant.Lambda for plant in plants])
    out = np.zeros((len(plants), n + m, n + m))
    out[:, :n, :n] = [law.reference.A_m + bl @ th for bl in BL]  # 2-D products, as for one plant
    out[:, :n, n:] = BL
    out[:, n:, :n] = -gamma * law.gains.Gamma_u @ law.BsTP
    return out, gamma, w_mc


def fastest_command(loop: ClosedLoop, values: ArrayLike) -> tuple[float, Array]:
    """Of the command values ``values`` (k x l, command units), the one whose :func:`rlas_gamma`
    is largest, and that ``gamma``: where the RLAS (2.15) is fastest, so where a step size is
    checked. With one command channel and a diagonal ``Gamma_omega`` that is the value of largest
    magnitude; with several channels, or weights that couple them, it need not be."""
    v = np.atleast_2d(np.asarray(values, dtype=float))
    w0, M = loop.omega_affine  # omega_mc is affine in r: w0 + M r for every value
    with np.errstate(over="ignore", invalid="ignore"):  # a command so large it overflows: the step check refuses it
        w = w0 + v @ M.T
        gamma = ((w @ loop.law.gains.Gamma_omega) * w).sum(axis=1)  # einsum's three operands: 20x slower
    k = int(np.argmax(gamma))
    return float(gamma[k]), v[k]


def rlas_gamma(loop: ClosedLoop, r_c: ArrayLike, w_mc: Array | None = None) -> float:
    """``gamma = omega_mc^T Gamma_omega omega_mc`` at the constant command ``r_c``: the only way the
    command enters the RLAS (2.15) (ERRATA 2). ``w_mc``: :func:`omega_mc` at ``r_c``, if known."""
    w = omega_mc(loop, r_c) if w_mc is None else w_mc
    return float(w @ loop.law.gains.Gamma_omega @ w)
