"""Section 2.7's geometric condition, measured along a simulation.

With ``omega = omega_mc + omega_e``, ``omega_e = [e; 0; 0]`` and ``Theta_tilde = Theta_c + Theta_a``,
the error dynamics (2.9) are the LAS (2.11)/(2.17) plus the bilinear terms::

    f = B Lambda Theta_a omega_e                      (in e_dot; lambda omega_e^T theta_a in (2.17))
    g = -Gamma_u B_s^T P e omega_e^T Gamma_omega       (in Theta_dot; omega_e e in (2.17))

``g`` is quadratic in ``e``; ``f`` vanishes whenever a row of ``Theta_a`` is perpendicular to
``omega_e`` even far from the equilibrium, so exponential convergence needs the angle between
them to stay away from 90 deg (fig 2-2). :func:`geometry` reports that angle over time, the
measured decay rates of ``||f||`` and ``||g||`` against the RLAS's slowest rate, and the time from
which ``||f||`` stays small beside the linear part of ``e_dot`` -- when the RLAS can be trusted.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr

from vadapt.analysis.rlas import final_plant, rlas
from vadapt.control.nominal import ideal_gains
from vadapt.models.validation import Array
from vadapt.plants.failures import ParameterChange
from vadapt.sim.closed_loop import ClosedLoop


def angle_series(theta_a: Array, omega_e: Array) -> Array:
    """Angle (deg) between each row of ``Theta_a`` (T x m x p) and ``omega_e`` (T x p); NaN where either is 0."""
    dot = np.einsum("tip,tp->ti", theta_a, omega_e)
    norms = np.linalg.norm(theta_a, axis=2) * np.linalg.norm(omega_e, axis=1)[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.where(norms > 0, dot / norms, np.nan)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def decay_rate(time: Array, signal: Array, *, t_from: float = 0.0, floor: float = 1e-8) -> float:
    """Exponential decay rate (1/s) of ``|signal|``: least-squares slope of the log of its tail maximum.

    The envelope ``M(t) = max_{s >= t} |signal(s)|`` is fitted from ``t_from`` while
    ``M > floor M(t_from)`` (below that the signal is at round-off).
    """
    k = time >= t_from
    t, y = time[k], np.abs(signal[k])
    env = np.maximum.accumulate(y[::-1])[::-1]
    use = env > floor * env[0]
    slope = np.polyfit(t[use], np.log(env[use]), 1)[0]
    return float(-slope)


def geometry(
    loop: ClosedLoop,
    ds: xr.Dataset,
    failures: Sequence[ParameterChange],
    *,
    r_c: float | Sequence[float],
    theta_c: Array | None = None,
    t_from: float = 0.0,
    trust: float = 0.1,
) -> dict:
    """Angle between ``Theta_a`` and ``omega_e`` and the convergence of ``f``, ``g`` along ``ds``.

    ``ds`` is a full trajectory under the constant command ``r_c``; ``theta_c`` defaults to the
    gain error at its last sample (so ``ds`` must run long enough to settle). Everything is
    measured from ``t_from`` (s). ``t_trust_s`` is the first time after which
    ``||f|| <= trust ||(A_m + B Lambda Theta_xc) e + B Lambda delta_a||`` holds at every sample.
    """
    law = loop.law
    g = law.gains
    n = law.n
    plant = final_plant(loop, failures)
    time = ds.time.values
    e = (ds.x - ds.x_m).isel(scenario=0).values
    tilde = ds.theta.isel(scenario=0).values - ideal_gains(plant, law.reference, law.nominal)
    theta_c = tilde[-1] if theta_c is None else np.asarray(theta_c, dtype=float).reshape(tilde.shape[1:])
    model = rlas(loop, r_c, plant=plant, theta_xc=theta_c[:, :n])
    theta_a = tilde - theta_c
    omega_e = np.zeros((time.size, law.p))
    omega_e[:, :n] = e
    BL = plant.B * plant.Lambda
    f = np.linalg.norm(np.einsum("ij,tjp,tp->ti", BL, theta_a, omega_e), axis=1)
    s = np.einsum("ij,tj->ti", g.Gamma_u @ g.B_s.T @ law.P, e)
    g_norm = np.linalg.norm(s, axis=1) * np.linalg.norm(omega_e @ g.Gamma_omega, axis=1)
    delta_a = np.einsum("tip,p->ti", theta_a, model.omega_mc)
    linear = np.linalg.norm(e @ (law.reference.A_m + BL @ theta_c[:, :n]).T + delta_a @ BL.T, axis=1)
    angle = angle_series(theta_a, omega_e)
    k = time >= t_from
    live = k & (f > 1e-8 * f[k].max())
    ratio = np.where(linear > 0, f / np.where(linear > 0, linear, 1.0), 0.0)
    bad = np.flatnonzero(k & (ratio > trust))
    t_trust = float(time[bad[-1] + 1]) if bad.size and bad[-1] + 1 < time.size else float(time[k][0])
    sigma = float(np.min(-model.eigenvalues.real))
    rate_f = decay_rate(time, f, t_from=t_from)
    rate_g = decay_rate(time, g_norm, t_from=t_from)
    distance = np.abs(90.0 - angle[live])
    return {
        "time": time,
        "angle_deg": angle,
        "f": f,
        "g": g_norm,
        "linear": linear,
        "min_distance_from_90_deg": float(np.nanmin(distance)),
        "fraction_within_5_deg_of_90": float(np.nanmean(distance < 5.0)),
        "rate_f_per_s": rate_f,
        "rate_g_per_s": rate_g,
        "rlas_slowest_rate_per_s": sigma,
        "rate_ratio_f": rate_f / sigma,
        "rate_ratio_g": rate_g / sigma,
        "t_trust_s": t_trust,
        "trust": trust,
    }
