"""The direct adaptive law, written once (DESIGN.md; thesis (2.4)-(2.6), (4.15)-(4.19), (5.4)-(5.14)).

::

    omega = [x; r; 1],  u_c = K_nom_x x + K_nom_r r + Theta omega        (2.4), (5.4)
    u = sat(u_c),  Delta_u = u - u_c             (actual minus commanded, ERRATA 3)
    e_Delta_dot = A_m e_Delta + B_s diag(lambda_hat) Delta_u            (TSH, (4.18))
    e_u = (x - x_m) - e_Delta,   s = B_s^T P e_u,   A_m^T P + P A_m = -Q  (ERRATA 4)
    Theta_dot = -Gamma_u s omega^T Gamma_omega                          (2.6), (5.11)-(5.13)
    lambda_hat_dot = Gamma_lambda diag(Delta_u) s                       (5.14)

:func:`law_rhs` is the compiled kernel used by the batched simulator
(:mod:`vadapt.sim.kernel`) and, one call at a time, by :class:`AdaptiveLaw` for plants stepped
from Python. The controller state is ``[x_m, e_Delta, vec(Theta), lambda_hat]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import ArrayLike

from vadapt.control.saturation import Saturation, saturate
from vadapt.errors import ModelError
from vadapt.models.gains import AdaptiveGains, NominalGains
from vadapt.models.plant import ReferenceModel
from vadapt.models.validation import Array, as_vector, check_spd


@nb.njit(cache=True)
def law_rhs(
    x, r, xm, ed, Th, lh,
    Am, Bm, Bs, BsTP, Gu, Gw, Gl, Kxn, Krn, umin, umax,
    sat_kind, adaptive, tsh, adapt_lambda,
    work, u_c, u, dxm, ded, dTh, dlh,
):  # fmt: skip
    """Evaluate the adaptive law: the input ``u`` and the controller-state derivatives.

    Writes ``u_c``, ``u = sat(u_c)``, ``dxm``, ``ded``, ``dTh`` (m x p) and ``dlh`` in place.
    ``work`` is scratch of length ``2 p + 3 m + n``.
    """
    n = x.shape[0]
    l = r.shape[0]
    m = u.shape[0]
    p = n + l + 1
    omega = work[:p]
    w = work[p : 2 * p]
    du = work[2 * p : 2 * p + m]
    s = work[2 * p + m : 2 * p + 2 * m]
    v = work[2 * p + 2 * m : 2 * p + 3 * m]
    eu = work[2 * p + 3 * m : 2 * p + 3 * m + n]
    for j in range(n):
        omega[j] = x[j]
    for j in range(l):
        omega[n + j] = r[j]
    omega[p - 1] = 1.0
    for i in range(m):
        acc = 0.0
        for j in range(n):
            acc += Kxn[i, j] * x[j]
        for j in range(l):
            acc += Krn[i, j] * r[j]
        for j in range(p):
            acc += Th[i, j] * omega[j]
        u_c[i] = acc
    saturate(sat_kind, u_c, umin, umax, u)
    for i in range(m):
        du[i] = u[i] - u_c[i]
    for j in range(n):
        eu[j] = x[j] - xm[j] - ed[j]
    for i in range(m):
        acc = 0.0
        for j in range(n):
            acc += BsTP[i, j] * eu[j]
        s[i] = acc
    for k in range(n):
        acc = 0.0
        for j in range(n):
            acc += Am[k, j] * xm[j]
        for j in range(l):
            acc += Bm[k, j] * r[j]
        dxm[k] = acc
    if tsh:
        for k in range(n):
            acc = 0.0
            for j in range(n):
                acc += Am[k, j] * ed[j]
            for i in range(m):
                acc += Bs[k, i] * lh[i] * du[i]
            ded[k] = acc
    else:
        ded[:] = 0.0
    if adaptive:
        for i in range(m):
            acc = 0.0
            for k in range(m):
                acc += Gu[i, k] * s[k]
            v[i] = acc
        for j in range(p):
            acc = 0.0
            for k in range(p):
                acc += omega[k] * Gw[k, j]
            w[j] = acc
        for i in range(m):
            for j in range(p):
                dTh[i, j] = -v[i] * w[j]
    else:
        dTh[:, :] = 0.0
    if adapt_lambda:
        for i in range(m):
            acc = 0.0
            for k in range(m):
                acc += Gl[i, k] * du[k] * s[k]
            dlh[i] = acc
    else:
        dlh[:] = 0.0


def lyapunov_solution(A_m: Array, Q: Array) -> Array:
    """``P`` of ``A_m^T P + P A_m = -Q`` (2.6), via python-control's ``lyap``."""
    import control as ct

    P = np.asarray(ct.lyap(A_m.T, Q), dtype=float)
    P = 0.5 * (P + P.T)
    check_spd("P (solution of A_m^T P + P A_m = -Q)", P)
    return P


def block_rates(n: int, l: int, rate_x: float, rate_r: float, rate_f: float) -> Array:
    """``Gamma_omega`` giving per-block rates ``Gamma_x = rate_x Gamma_u`` etc. (4.19), (5.11)-(5.13)."""
    return np.diag(np.r_[np.full(n, rate_x), np.full(l, rate_r), rate_f])


@dataclass(frozen=True)
class AdaptiveLaw:
    """The adaptive law bound to its reference model, nominal gains and saturation.

    Build with :func:`adaptive_law`. :meth:`evaluate` calls the same compiled :func:`law_rhs`
    the batched simulator uses, for plants stepped one step at a time from Python.
    """

    reference: ReferenceModel
    gains: AdaptiveGains
    nominal: NominalGains
    saturation: Saturation
    P: Array

    @property
    def n(self) -> int:
        """Number of states."""
        return self.reference.n

    @property
    def m(self) -> int:
        """Number of inputs."""
        return self.gains.m

    @property
    def l(self) -> int:
        """Number of commands."""
        return self.reference.l

    @property
    def p(self) -> int:
        """Regressor length n + l + 1."""
        return self.gains.p

    def initial_state(self, x_m0: ArrayLike = 0.0) -> Array:
        """Controller state ``[x_m, e_Delta, vec(Theta), lambda_hat]`` at t0."""
        return np.concatenate(
            [
                as_vector("x_m0", x_m0, self.n),
                np.zeros(self.n),
                self.gains.Theta0.ravel(),
                self.gains.lambda_hat0,
            ]
        )

    def evaluate(self, x: ArrayLike, r: ArrayLike, state: Array) -> tuple[Array, Array, Array]:
        """Return ``(u, u_c, d state/dt)`` for plant state ``x``, command ``r``, law ``state``."""
        n, m, _l, p = self.n, self.m, self.l, self.p
        x = np.ascontiguousarray(x, dtype=float)
        r = np.ascontiguousarray(np.atleast_1d(r), dtype=float)
        state = np.ascontiguousarray(state, dtype=float)
        deriv = np.empty_like(state)
        u_c = np.empty(m)
        u = np.empty(m)
        g = self.gains
        law_rhs(
            x, r, state[:n], state[n : 2 * n], state[2 * n : 2 * n + m * p].reshape(m, p),
            state[2 * n + m * p :],
            self.reference.A_m, self.reference.B_m, g.B_s, g.B_s.T @ self.P, g.Gamma_u,
            g.Gamma_omega, g.Gamma_lambda, self.nominal.K_x, self.nominal.K_r,
            self.saturation.u_min, self.saturation.u_max, self.saturation.code, g.adaptive,
            g.tsh, g.adapt_lambda, np.empty(2 * p + 3 * m + n), u_c, u,
            deriv[:n], deriv[n : 2 * n], deriv[2 * n : 2 * n + m * p].reshape(m, p),
            deriv[2 * n + m * p :],
        )  # fmt: skip
        return u, u_c, deriv


def adaptive_law(
    reference: ReferenceModel,
    gains: AdaptiveGains,
    nominal: NominalGains | None = None,
    sat: Saturation | None = None,
) -> AdaptiveLaw:
    """Bind gains to a reference model; solve ``P``; check every dimension fits.

    ``nominal`` defaults to zero gains, ``sat`` to no saturation.
    """
    from vadapt.control.saturation import saturation

    n, l, m = reference.n, reference.l, gains.m
    if gains.n != n:
        raise ModelError(f"B_s has {gains.n} rows but the reference model has {n} states")
    if gains.p != n + l + 1:
        raise ModelError(
            f"Gamma has size {gains.p} but omega = [x; r; 1] has {n + l + 1} elements "
            f"(n = {n}, l = {l}); give a Gamma of size {n + l + 1}"
        )
    nominal = nominal or NominalGains(np.zeros((m, n)), np.zeros((m, l)))
    if nominal.K_x.shape != (m, n) or nominal.K_r.shape != (m, l):
        raise ModelError(
            f"nominal gains have shapes K_x {nominal.K_x.shape}, K_r {nominal.K_r.shape}; they "
            f"must be {(m, n)} and {(m, l)}"
        )
    sat = sat or saturation("none", m)
    if sat.u_max.shape != (m,):
        raise ModelError(f"saturation has {sat.u_max.size} limits for {m} inputs")
    return AdaptiveLaw(reference, gains, nominal, sat, lyapunov_solution(reference.A_m, gains.Q))
