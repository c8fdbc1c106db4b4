"""The Lyapunov function (2.10), (4.20), (5.15) of the law, written once.

With the law's gain placement ``Theta_dot = -Gamma_u s omega^T Gamma_omega``::

    V = e_u^T P e_u + Tr(Gamma_omega^{-1} Theta_tilde^T Gamma_u^{-1} Lambda Theta_tilde)
        + lambda_tilde^T Gamma_lambda^{-1} lambda_tilde          (the last term with lambda_hat adaptation)

and ``V_dot = -e_u^T Q e_u`` whenever the matching conditions hold and ``Gamma_u`` commutes with
``Lambda`` (both diagonal, or ``Gamma_u`` scalar). For m = 1, ``Gamma_u = 1`` it is (2.10). The
``lambda_tilde`` term carries no ``Lambda`` (as in (4.20); (5.15)'s extra ``Lambda`` would break
the cancellation with (5.14)). :class:`LyapunovWeights` holds its quadratic form; the bounds of
Theorems 4.1/4.2, the admissible sets of ``Theta_c`` and :func:`lyapunov` along a trajectory all
evaluate ``V`` through it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import xarray as xr
from numpy.typing import ArrayLike

from vadapt.control.law import AdaptiveLaw
from vadapt.models.plant import LinearPlant
from vadapt.models.validation import Array
from vadapt.sim.case import FailureCase


@dataclass(frozen=True)
class LyapunovWeights:
    """The quadratic form of ``V`` for one law and one plant ``Lambda`` (module docstring).

    ``Gamma_lambda_inv`` is zero when the law does not adapt ``lambda_hat`` (``V`` has no
    ``lambda_tilde`` term then).
    """

    P: Array
    Gamma_omega_inv: Array
    Gamma_u_inv_Lambda: Array
    Gamma_lambda_inv: Array
    lambda_min: float
    gamma_max: float

    def value(self, e_u: ArrayLike, theta_tilde: ArrayLike, lambda_tilde: ArrayLike) -> Array | float:
        """``V`` at ``e_u`` (``(..., n)``), ``Theta - Theta*`` (``(..., m, p)``) and ``Lambda - lambda_hat``
        (``(..., m)``); leading dimensions are samples (a float for one sample)."""
        n, m, p = self.P.shape[0], self.Gamma_u_inv_Lambda.shape[0], self.Gamma_omega_inv.shape[0]
        e = np.asarray(e_u, dtype=float)
        batch = e.shape[:-1] if e.ndim > 1 else ()
        e = np.broadcast_to(e, (*batch, n)).reshape(-1, n)
        tt = np.broadcast_to(np.asarray(theta_tilde, dtype=float), (*batch, m, p)).reshape(-1, m, p)
        lt = np.broadcast_to(np.asarray(lambda_tilde, dtype=float), (*batch, m)).reshape(-1, m)
        V = (np.einsum("ti,ij,tj->t", e, self.P, e)
             + np.einsum("ab,tcb,cd,tda->t", self.Gamma_omega_inv, tt, self.Gamma_u_inv_Lambda, tt)
             + np.einsum("ti,ij,tj->t", lt, self.Gamma_lambda_inv, lt))  # fmt: skip
        return float(V[0]) if not batch else V.reshape(batch)

    @property
    def gain_matrix(self) -> Array:
        """``W`` (m p x m p, symmetric) with ``Tr(...) = vec(Theta_tilde)^T W vec(Theta_tilde)`` (row-major vec)."""
        M = self.Gamma_u_inv_Lambda
        W = np.kron(0.5 * (M + M.T), self.Gamma_omega_inv.T)
        return 0.5 * (W + W.T)

    @property
    def gain_weight(self) -> float:
        """``lambda_min / gamma_max``: ``V >= gain_weight ||Theta_tilde||_F^2`` (condition ii of 4.1/4.2)."""
        return self.lambda_min / self.gamma_max

    @property
    def worst_gain_weight(self) -> float:
        """Largest ``Tr(...Theta_tilde...) / ||Theta_tilde||_F^2`` over gain-error directions."""
        return float(
            np.linalg.eigvalsh(self.Gamma_omega_inv).max() * np.linalg.eigvals(self.Gamma_u_inv_Lambda).real.max()
        )


def lyapunov_weights(law: AdaptiveLaw, plant: LinearPlant) -> LyapunovWeights:
    """The :class:`LyapunovWeights` of ``V`` for ``law`` on ``plant`` (its ``Lambda``)."""
    g, lam = law.gains, plant.Lambda
    return LyapunovWeights(
        P=law.P,
        Gamma_omega_inv=g.Gamma_omega_inv,  # on the adapted regressor entries
        Gamma_u_inv_Lambda=np.linalg.inv(g.Gamma_u) @ np.diag(lam),
        Gamma_lambda_inv=np.linalg.inv(g.Gamma_lambda) if g.adapt_lambda else np.zeros((law.m, law.m)),
        lambda_min=float(lam.min()),
        gamma_max=float(np.linalg.eigvalsh(g.Gamma_u).max() * np.linalg.eigvalsh(g.Gamma_omega).max()),
    )


def lyapunov(case: FailureCase, ds: xr.Dataset, scenario: int = 0) -> xr.DataArray:
    """``V(t)`` of (2.10)/(4.20) along one scenario of a full trajectory of ``case``.

    The ideal gains follow the case's failures (each segment's ``Theta*``); without saturation
    ``V`` never increases (Theorem 2.1), with it Theorem 4.1/4.2 bound it.

    Parameters
    ----------
    case : FailureCase
        The loop and failures the trajectory was simulated with.
    ds : xarray.Dataset
        A full trajectory (:func:`~vadapt.sim.simulate.simulate`, ``save="full"``).
    scenario : int, default 0
        Which scenario of the batch.

    Returns
    -------
    xarray.DataArray
        ``V`` against ``time`` (s); dimensionless weighting of the errors as in (2.10).

    Examples
    --------
    >>> import numpy as np
    >>> import vadapt as va
    >>> sc = va.load_scenario(va.example("short_period_severe"))
    >>> ds = va.simulate(sc.loop, va.Constant(0.1), sc.failures, t_final=20.0, dt=sc.dt)
    >>> V = va.lyapunov(sc.case, ds).values
    >>> bool(np.all(np.diff(V) <= 1e-9 * V[0]))         # non-increasing: Theorem 2.1
    True
    """
    law = case.loop.law
    sel = ds.isel(scenario=scenario)
    time = ds.time.values
    e_u = (sel.x - sel.x_m - sel.e_delta).values
    theta = sel.theta.values
    lam_hat = sel.lambda_hat.values
    V = np.empty(time.size)
    starts = np.array([s[0] for s in case.segments])
    idx = np.searchsorted(starts, time + 1e-12, side="right") - 1
    for s, (_, plant) in enumerate(case.segments):
        rows = idx == s
        if rows.any():
            tilde = theta[rows] - case.ideal_gains(plant)
            V[rows] = lyapunov_weights(law, plant).value(e_u[rows], tilde, plant.Lambda - lam_hat[rows])
    return xr.DataArray(V, coords={"time": time}, dims="time", name="V",
                        attrs={"long_name": "Lyapunov function (2.10)/(4.20)"})  # fmt: skip


@dataclass(frozen=True)
class ModificationCheck:
    """What the law's Lyapunov argument guarantees along one trajectory, and whether it held.

    The guarantee depends on the law's modification (docs/modifications.md, (M.1)-(M.12)):
    ``none`` ``V(t) <= V(t0)`` (Theorem 2.1); ``sigma`` ``V(t) <= V(t0) e^{-a (t - t0)} +
    (b / a)(1 - e^{-a (t - t0)})`` (M.4); ``e`` ``V(t) <= max(V(t0), V_S)`` (M.7);
    ``projection`` ``||Theta_i(t)|| <= theta_max_i`` for every row (M.9) and, with the ideal gains
    inside the inner ball, ``V(t) <= V(t0)``; ``dead_zone`` the gain part of ``V`` at most
    ``max(W(t0), V(t0) - e0^2)`` (M.12). ``t0`` is the time of the last failure (from then on
    the ideal gains are constant).

    Attributes
    ----------
    kind : str
        The modification.
    statement : str
        The guarantee, in words.
    value : xarray.DataArray
        The quantity bounded (``V``, the gain part ``W`` of ``V``, or the largest ratio
        ``||Theta_i|| / theta_max_i``), from ``t0`` on.
    bound : xarray.DataArray
        Its guaranteed upper bound at the same times.
    V : xarray.DataArray
        ``V(t)`` (:func:`lyapunov`) over the whole trajectory.
    holds : bool
        Whether ``value <= bound`` at every sample (to a relative ``1e-9`` of the bound's scale;
        ``1e-6`` for the dead zone, whose switching the samples resolve only to a step).
    conditions : dict
        The constants of the bound (``a``, ``b``, ``V_S``, ...) and whether its assumptions hold
        (``ideal_gains_inside`` for the projection).
    """

    kind: str
    statement: str
    value: xr.DataArray
    bound: xr.DataArray
    V: xr.DataArray
    holds: bool
    conditions: dict

    @property
    def worst(self) -> float:
        """The largest ``value - bound`` (negative: the bound held with that room)."""
        return float((self.value - self.bound).max())


def modification_check(case: FailureCase, ds: xr.Dataset, scenario: int = 0) -> ModificationCheck:
    """Check the Lyapunov bound of the law's robustness modification along a full trajectory.

    The bounds (docs/modifications.md) hold under the matching conditions of the final plant,
    ``Gamma_u`` commuting with ``Lambda``, and ``V_dot = -e_u^T Q e_u`` for the unmodified law
    (no saturation, or TSH with ``lambda_hat`` adaptation); a trajectory outside them can break
    the bound, and ``holds`` then says so.

    Parameters
    ----------
    case : FailureCase
        The loop (its law's :class:`~vadapt.models.gains.Modification`) and failures simulated.
    ds : xarray.Dataset
        A full trajectory of ``case`` (:func:`~vadapt.sim.simulate.simulate`, ``save="full"``).
    scenario : int, default 0
        Which scenario of the batch.

    Returns
    -------
    ModificationCheck

    Examples
    --------
    >>> from dataclasses import replace
    >>> import vadapt as va
    >>> sc = va.load_scenario(va.example("short_period_severe"))
    >>> law = sc.loop.law
    >>> gains = replace(law.gains, modification=va.modification("sigma", sigma=0.01))
    >>> loop = va.closed_loop(sc.loop.plant, va.adaptive_law(law.reference, gains, law.nominal))
    >>> case = va.FailureCase(loop, sc.failures)
    >>> check = va.modification_check(case, va.simulate(loop, va.Constant(0.1), sc.failures, t_final=20.0, dt=0.005))
    >>> check.holds, check.kind
    (True, 'sigma')
    """
    law = case.loop.law
    g, mod = law.gains, law.gains.modification
    plant = case.final_plant
    time = ds.time.values
    V = lyapunov(case, ds, scenario)
    after = time >= case.t_last - 1e-12
    t = time[after]
    Vt = V.values[after]
    e_u = (ds.x - ds.x_m - ds.e_delta).isel(scenario=scenario).values[after]
    W = Vt - np.einsum("ti,ij,tj->t", e_u, law.P, e_u)  # the gain part of V
    lam, k = plant.Lambda, np.flatnonzero(g.adapted)
    # ||Theta_tilde||_Lambda^2 >= g_min W (the law's rates, (M.3))
    rates = [np.linalg.eigvalsh(g.Gamma_u).min() * np.linalg.eigvalsh(g.Gamma_omega[np.ix_(k, k)]).min()]
    if g.adapt_lambda:
        rates.append(np.linalg.eigvalsh(g.Gamma_lambda).min())
    g_min = float(min(rates))
    E = (case.ideal_gains(plant) - g.Theta0)[:, k]
    K2 = float(np.einsum("ij,i,ij->", E, lam, E)) + (
        float(np.sum((lam - g.lambda_hat0) ** 2)) if g.adapt_lambda else 0.0
    )
    q_min = float(np.linalg.eigvalsh(g.Q).min())
    p_max = float(np.linalg.eigvalsh(law.P).max())
    cond: dict = {"t0_s": float(case.t_last)}
    tol = 1e-9
    if mod.kind == "sigma":
        a = min(q_min / p_max, mod.sigma * g_min)
        b = mod.sigma * K2
        dt = t - t[0]
        bound = Vt[0] * np.exp(-a * dt) + b / a * (1.0 - np.exp(-a * dt))
        value, statement = Vt, "V(t) <= V(t0) e^{-a(t-t0)} + (b/a)(1 - e^{-a(t-t0)}) (M.4)"
        cond |= {"a_1_s": a, "b_1_s": b, "ball": b / a}
    elif mod.kind == "e":
        V_S = p_max * (mod.mu * K2 / q_min) ** 2 + K2 / g_min
        bound = np.full(t.size, max(Vt[0], V_S))
        value, statement = Vt, "V(t) <= max(V(t0), V_S) (M.7)"
        cond |= {"V_S": V_S, "K2": K2}
    elif mod.kind == "projection":
        theta = ds.theta.isel(scenario=scenario).values[after][:, :, k]
        value = (np.linalg.norm(theta, axis=2) / mod.theta_max).max(axis=1)
        bound = np.ones(t.size)
        inner = mod.theta_max / np.sqrt(1.0 + mod.tolerance)
        inside = bool(np.all(np.linalg.norm(case.ideal_gains(plant)[:, k], axis=1) <= inner))
        statement = "||Theta_i(t)|| <= theta_max_i for every row i (M.9)"
        cond |= {"ideal_gains_inside": inside, "V_nonincreasing": bool(np.all(np.diff(Vt) <= tol * Vt[0]))}
    elif mod.kind == "dead_zone":
        bound = np.full(t.size, max(W[0], Vt[0] - mod.e0**2))
        value, statement = W, "W(t) <= max(W(t0), V(t0) - e0^2), W the gain part of V (M.12)"
        tol = 1e-6
    else:
        bound = np.full(t.size, Vt[0])
        value, statement = Vt, "V(t) <= V(t0) (Theorem 2.1)"
    scale = max(float(np.abs(bound).max()), 1e-300)
    holds = bool(np.all(value <= bound + tol * scale))
    coords = {"time": t}
    return ModificationCheck(mod.kind, statement, xr.DataArray(value, coords=coords, dims="time"),
                             xr.DataArray(bound, coords=coords, dims="time"), V, holds, cond)  # fmt: skip
