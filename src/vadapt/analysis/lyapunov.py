"""Lyapunov functions (2.10), (4.20), (5.15) along simulated trajectories.

With the law's gain placement ``Theta_dot = -Gamma_u s omega^T Gamma_omega``::

    V = e_u^T P e_u + Tr(Gamma_omega^{-1} Theta_tilde^T Gamma_u^{-1} Lambda Theta_tilde)
        + lambda_tilde^T Gamma_lambda^{-1} lambda_tilde          (the last term with lambda_hat adaptation)

and ``V_dot = -e_u^T Q e_u`` whenever the matching conditions hold and ``Gamma_u`` commutes with
``Lambda`` (both diagonal, or ``Gamma_u`` scalar). For m = 1, ``Gamma_u = 1`` it is (2.10). The
``lambda_tilde`` term carries no ``Lambda`` (as in (4.20); (5.15)'s extra ``Lambda`` would break
the cancellation with (5.14)).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr

from vadapt.control.nominal import ideal_gains
from vadapt.plants.failures import ParameterChange, plant_segments
from vadapt.sim.closed_loop import ClosedLoop


def lyapunov(
    loop: ClosedLoop, ds: xr.Dataset, failures: Sequence[ParameterChange] = (), scenario: int = 0
) -> xr.DataArray:
    """``V(t)`` of one scenario of a full trajectory; the ideal gains follow the failures."""
    law = loop.law
    g = law.gains
    sel = ds.isel(scenario=scenario)
    time = ds.time.values
    e_u = (sel.x - sel.x_m - sel.e_delta).values
    theta = sel.theta.values
    lam_hat = sel.lambda_hat.values
    Gw_inv = np.linalg.inv(g.Gamma_omega)
    Gu_inv = np.linalg.inv(g.Gamma_u)
    Gl_inv = np.linalg.inv(g.Gamma_lambda)
    V = np.einsum("ti,ij,tj->t", e_u, law.P, e_u)
    segments = plant_segments(loop.plant, failures)
    starts = np.array([s[0] for s in segments])
    idx = np.searchsorted(starts, time + 1e-12, side="right") - 1
    for s, (_, plant) in enumerate(segments):
        rows = idx == s
        if not rows.any():
            continue
        th_star = ideal_gains(plant, law.reference, law.nominal)
        tt = theta[rows] - th_star
        M = Gu_inv @ np.diag(plant.Lambda)
        V[rows] += np.einsum("ab,tcb,cd,tda->t", Gw_inv, tt, M, tt)
        if g.adapt_lambda:
            lt = plant.Lambda - lam_hat[rows]
            V[rows] += np.einsum("ti,ij,tj->t", lt, Gl_inv, lt)
    return xr.DataArray(V, coords={"time": time}, dims="time", name="V",
                        attrs={"long_name": "Lyapunov function (2.10)/(4.20)"})  # fmt: skip
