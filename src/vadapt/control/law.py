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
from functools import cached_property

import numba as nb
import numpy as np
from numpy.typing import ArrayLike

from vadapt.control.saturation import Saturation, saturate
from vadapt.errors import ModelError
from vadapt.models.gains import AdaptiveGains, NominalGains
from vadapt.models.plant import ReferenceModel
from vadapt.models.validation import Array, as_vector, check_spd


@nb.njit(cache=True, inline="always")
def _zero(out):
    for i in range(out.shape[0]):
        for b in range(out.shape[1]):
            out[i, b] = 0.0


@nb.njit(cache=True, inline="always")
def _matvec_add(out, M, v, sign):
    """``out[i, :] += sign * sum_j M[i, j] v[j, :]`` over the lane axis; zero entries are skipped."""
    L = out.shape[1]
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            c = sign * M[i, j]
            if c != 0.0:
                for b in range(L):
                    out[i, b] += c * v[j, b]


@nb.njit(cache=True)
def law_rhs(
    x, r, xm, ed, Th, lh,
    Am, Bm, Bs, BsTP, Gu, Gw, Gl, Kxn, Krn, umin, umax,
    sat_kind, adaptive, tsh, adapt_lambda, u_actual, use_actual,
    work, u_c, u, dxm, ded, dTh, dlh,
):  # fmt: skip
    """Evaluate the adaptive law for L lanes (scenarios) at once; the lane axis is last.

    States: ``x``, ``xm``, ``ed`` (n, L), ``r`` (l, L), ``Th`` (m, p, L), ``lh`` (m, L); the gains
    are shared by the lanes. Writes ``u_c``, ``u`` (m, L) and the derivatives ``dxm``,
    ``ded``, ``dTh``, ``dlh`` in place. ``work`` is scratch of shape ``(2 p + 3 m + n, L)``.
    ``u = sat(u_c)``, or ``u = u_actual`` when ``use_actual`` (rate-limited actuators with a
    state of their own). Keeping the lanes innermost lets every inner loop vectorise across
    scenarios.
    """
    n, L = x.shape
    l = r.shape[0]
    m = u.shape[0]
    p = n + l + 1
    omega = work[:p]
    w = work[p : 2 * p]
    du = work[2 * p : 2 * p + m]
    s = work[2 * p + m : 2 * p + 2 * m]
    v = work[2 * p + 2 * m : 2 * p + 3 * m]
    eu = work[2 * p + 3 * m : 2 * p + 3 * m + n]
    for b in range(L):
        omega[p - 1, b] = 1.0
    for j in range(n):
        for b in range(L):
            omega[j, b] = x[j, b]
            eu[j, b] = x[j, b] - xm[j, b] - ed[j, b]
    for j in range(l):
        for b in range(L):
            omega[n + j, b] = r[j, b]
    _zero(u_c)
    _matvec_add(u_c, Kxn, x, 1.0)
    _matvec_add(u_c, Krn, r, 1.0)
    for i in range(m):
        for j in range(p):
            for b in range(L):
                u_c[i, b] += Th[i, j, b] * omega[j, b]
    if use_actual:
        for i in range(m):
            for b in range(L):
                u[i, b] = u_actual[i, b]
    else:
        saturate(sat_kind, u_c, umin, umax, u)
    for i in range(m):
        for b in range(L):
            du[i, b] = u[i, b] - u_c[i, b]
    _zero(s)
    _matvec_add(s, BsTP, eu, 1.0)
    _zero(dxm)
    _matvec_add(dxm, Am, xm, 1.0)
    _matvec_add(dxm, Bm, r, 1.0)
    _zero(ded)
    if tsh:
        _matvec_add(ded, Am, ed, 1.0)
        for i in range(m):
            for b in range(L):
                v[i, b] = lh[i, b] * du[i, b]
        _matvec_add(ded, Bs, v, 1.0)
    if adaptive:
        _zero(v)
        _matvec_add(v, Gu, s, 1.0)
        _zero(w)
        for j in range(p):
            for k in range(p):
                c = Gw[k, j]
                if c != 0.0:
                    for b in range(L):
                        w[j, b] += omega[k, b] * c
        for i in range(m):
            for j in range(p):
                for b in range(L):
                    dTh[i, j, b] = -v[i, b] * w[j, b]
    else:
        for i in range(m):
            for j in range(p):
                for b in range(L):
                    dTh[i, j, b] = 0.0
    _zero(dlh)
    if adapt_lambda:
        for i in range(m):
            for b in range(L):
                v[i, b] = du[i, b] * s[i, b]
        _matvec_add(dlh, Gl, v, 1.0)


@nb.njit(cache=True)
def law_step(packed, flags, x, r, state, out):
    """One-lane :func:`law_rhs` with the gains packed in one vector (low call overhead).

    ``flags = [n, m, l, sat_kind, adaptive, tsh, adapt_lambda]``; ``packed`` holds A_m, B_m, B_s,
    B_s^T P, Gamma_u, Gamma_omega, Gamma_lambda, K_nom_x, K_nom_r, u_min, u_max (row-major) and
    then scratch; ``out = [u (m), u_c (m), d state/dt]``.
    """
    n, m, l = flags[0], flags[1], flags[2]
    p = n + l + 1
    o1 = n * n
    o2 = o1 + n * l
    o3 = o2 + n * m
    o4 = o3 + m * n
    o5 = o4 + m * m
    o6 = o5 + p * p
    o7 = o6 + m * m
    o8 = o7 + m * n
    o9 = o8 + m * l
    o10 = o9 + m
    o = o10 + m
    work = packed[o : o + 2 * p + 3 * m + n].reshape(-1, 1)
    N = state.shape[0]
    st = state.reshape(N, 1)
    dv = out[2 * m :].reshape(N, 1)
    law_rhs(
        x.reshape(n, 1), r.reshape(l, 1), st[:n], st[n : 2 * n], st[2 * n : 2 * n + m * p].reshape(m, p, 1),
        st[2 * n + m * p :], packed[:o1].reshape(n, n), packed[o1:o2].reshape(n, l),
        packed[o2:o3].reshape(n, m), packed[o3:o4].reshape(m, n), packed[o4:o5].reshape(m, m),
        packed[o5:o6].reshape(p, p), packed[o6:o7].reshape(m, m), packed[o7:o8].reshape(m, n),
        packed[o8:o9].reshape(m, l), packed[o9:o10], packed[o10:o], flags[3], flags[4] != 0,
        flags[5] != 0, flags[6] != 0, work[:m], False, work, out[m : 2 * m].reshape(m, 1), out[:m].reshape(m, 1),
        dv[:n], dv[n : 2 * n],
        dv[2 * n : 2 * n + m * p].reshape(m, p, 1), dv[2 * n + m * p :],
    )  # fmt: skip


def lyapunov_solution(A_m: Array, Q: Array) -> Array:
    """``P`` of ``A_m^T P + P A_m = -Q`` (2.6), by SciPy's Bartels-Stewart solver.

    (SciPy rather than python-control here keeps the CLI's start-up short; the tests check ``P``
    against the equation itself.)
    """
    from scipy.linalg import solve_continuous_lyapunov

    P = np.asarray(solve_continuous_lyapunov(A_m.T, -Q), dtype=float)
    P = 0.5 * (P + P.T)
    check_spd("P (solution of A_m^T P + P A_m = -Q)", P)
    return P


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

    @cached_property
    def _packed(self) -> tuple[Array, Array]:
        g, sat = self.gains, self.saturation
        parts = (self.reference.A_m, self.reference.B_m, g.B_s, self.BsTP, g.Gamma_u, g.Gamma_omega,
                 g.Gamma_lambda, self.nominal.K_x, self.nominal.K_r, sat.u_min, sat.u_max,
                 np.zeros(2 * self.p + 3 * self.m + self.n))  # fmt: skip
        flags = np.array([self.n, self.m, self.l, sat.code, g.adaptive, g.tsh, g.adapt_lambda])
        return np.concatenate([np.ravel(a) for a in parts]), flags

    def evaluate(self, x: ArrayLike, r: ArrayLike, state: Array) -> tuple[Array, Array, Array]:
        """Return ``(u, u_c, d state/dt)`` for plant state ``x``, command ``r``, law ``state``.

        One lane of the same compiled :func:`law_rhs` the batched simulator runs (via
        :func:`law_step`). The returned arrays are views of one fresh output buffer. ``u`` is
        ``sat(u_c)``: rate-limited actuators (:func:`~vadapt.control.saturation.saturation`) are
        part of the plant a caller steps, and the caller hedges their ``Delta_u`` itself.
        """
        packed, flags = self._packed
        state = np.asarray(state, dtype=float)
        out = np.empty(2 * self.m + state.shape[0])
        law_step(packed, flags, np.asarray(x, dtype=float), np.atleast_1d(np.asarray(r, dtype=float)),
                 state, out)  # fmt: skip
        m = self.m
        return out[:m], out[m : 2 * m], out[2 * m :]

    @property
    def BsTP(self) -> Array:
        """``B_s^T P`` (m x n), the map from ``e_u`` to ``s``."""
        return self.gains.B_s.T @ self.P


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
