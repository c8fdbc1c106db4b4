"""``theta_xc`` without iteration: the set of admissible limits and the worst RLAS over it (section 2.5).

The thesis estimates ``theta_xc`` by simulating and iterating (fig 2-1) and asks for "methods for
analytically estimating theta_xc, or bounding its effect on the RLAS". Two facts bound it:

- the proof of Theorem 2.2: the gain error converges to ``theta_c`` with ``omega_mc^T theta_c = 0``
  (m inputs: ``Theta_c omega_mc = 0``);
- Theorem 2.1: ``V`` (2.10) never increases and ``e -> 0``, so the limit obeys
  ``V(theta_c) = theta_c^T lambda_delta Gamma^{-1} theta_c <= V(t0)``. With m inputs
  ``V(Theta) = Tr(Gamma_omega^{-1} Theta^T Gamma_u^{-1} Lambda Theta)`` (analysis/lyapunov.py;
  ``Gamma_u`` commuting with ``Lambda``), plus ``lambda_tilde`` terms in ``V(t0)`` when
  ``lambda_hat`` adapts.

``V(t0)`` is known before any simulation (``e(t0)``, ``Theta(t0) - Theta*``), so the admissible
set -- an ellipsoid in the hyperplane ``Theta_c omega_mc = 0`` -- is too. Rows of inputs with
``Lambda_ii = 0`` carry no weight in ``V`` and no effect on the RLAS (``B Lambda Theta_xc``); they are
left out. :func:`worst_modes` samples and optimises the RLAS (2.15) over the set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import null_space
from scipy.optimize import minimize

from vadapt.analysis.flying_qualities import ModeSpec, select_modes
from vadapt.analysis.lyapunov import lyapunov_weights
from vadapt.analysis.modes import modal_table
from vadapt.analysis.rlas import rlas
from vadapt.errors import ModelError
from vadapt.models.validation import Array
from vadapt.sim.case import FailureCase


@dataclass(frozen=True)
class AdmissibleSet:
    """``{Theta_c : Theta_c omega_mc = 0, V(Theta_c) <= level}`` as the image of the unit ball.

    ``vec(Theta_c[rows]) = basis @ z`` with ``||z|| <= 1`` (row-major ``vec``); the other rows are 0.
    """

    omega_mc: Array
    level: float
    rows: Array
    basis: Array
    weight: Array
    m: int
    n: int

    @property
    def p(self) -> int:
        """Regressor length."""
        return self.omega_mc.size

    @property
    def dim(self) -> int:
        """Dimension of ``z``."""
        return self.basis.shape[1]

    def theta_c(self, z: Array) -> Array:
        """``Theta_c`` (m x p) of a point ``z`` of the unit ball."""
        out = np.zeros((self.m, self.p))
        out[self.rows] = (self.basis @ z).reshape(self.rows.size, self.p)
        return out

    def theta_xc(self, z: Array) -> Array:
        """Its state-feedback block ``Theta_xc`` (m x n)."""
        return self.theta_c(z)[:, : self.n]

    def radius(self, theta_c: Array) -> float:
        """``sqrt(V(Theta_c) / level)``: <= 1 inside the Lyapunov level set."""
        v = np.asarray(theta_c, dtype=float).reshape(self.m, self.p)[self.rows].ravel()
        return float(np.sqrt(v @ self.weight @ v / self.level))

    def radius_xc(self, theta_xc: Array) -> tuple[float, float]:
        """``(r, residual)`` of a ``Theta_xc`` against the set's projection on the ``x`` block.

        ``r = min ||z||`` over the ``z`` whose ``Theta_xc`` equals the given one (<= 1: admissible);
        ``residual`` is how far the given block is from any ``Theta_xc`` of the hyperplane.
        """
        S = self.basis.reshape(self.rows.size, self.p, self.dim)[:, : self.n].reshape(-1, self.dim)
        target = np.asarray(theta_xc, dtype=float).reshape(self.m, self.n)[self.rows].ravel()
        z, *_ = np.linalg.lstsq(S, target, rcond=None)
        return float(np.linalg.norm(z)), float(np.linalg.norm(S @ z - target))

    def sample(self, count: int, seed: int = 0) -> Array:
        """``count`` points ``z``: half on the boundary sphere, half uniform inside the ball."""
        rng = np.random.default_rng(seed)
        u = rng.standard_normal((count, self.dim))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        inside = rng.uniform(size=(count, 1)) ** (1.0 / self.dim)
        inside[: count // 2] = 1.0
        return u * inside


def admissible_set(
    case: FailureCase,
    r_c: float | Array,
    *,
    e0: Array | None = None,
    theta0: Array | None = None,
    lambda_hat0: Array | None = None,
) -> AdmissibleSet:
    """The admissible limits ``Theta_c`` for a constant command ``r_c`` after the case's failures.

    ``V`` (2.10) never increases once the plant stops changing, so the level is ``V`` at the last
    failure, against the final plant's ``Theta*`` and ``Lambda``: ``e0``, ``theta0`` and
    ``lambda_hat0`` are the error, the gains (m x p) and ``lambda_hat`` at that instant. They
    default to the initial ones (``x0 - x_m0 = x0``, ``Theta0``, the law's ``lambda_hat0``),
    which is right only when the last failure acts at t = 0: with a later one the law adapts on
    the healthy plant first, where the failed plant's ``V`` can grow, so a
    :class:`~vadapt.errors.ModelError` asks for ``e0`` and ``theta0`` then (read them from a
    simulation at the failure).
    """
    law, plant = case.loop.law, case.final_plant
    g = law.gains
    m, n, p = law.m, law.n, law.p
    if case.t_last > 0 and (e0 is None or theta0 is None or (g.adapt_lambda and lambda_hat0 is None)):
        raise ModelError(
            f"the last failure acts at t = {case.t_last:g} s: V (2.10) bounds theta_c from then on, not from "
            "t = 0; give e0 and theta0" + (" and lambda_hat0" if g.adapt_lambda else "")
            + " at the failure (for example from a simulation up to it)"
        )  # fmt: skip
    w_mc = case.omega_mc(r_c)
    e0 = case.loop.plant.x0 if e0 is None else np.asarray(e0, dtype=float)
    theta0 = g.Theta0 if theta0 is None else np.asarray(theta0, dtype=float).reshape(m, p)
    lam0 = g.lambda_hat0 if lambda_hat0 is None else np.asarray(lambda_hat0, dtype=float)
    weights = lyapunov_weights(law, plant)
    level = weights.value(e0, theta0 - case.theta_star, plant.Lambda - lam0)
    rows = np.flatnonzero(plant.Lambda > 0)
    keep = (rows[:, None] * p + np.arange(p)).ravel()
    W = weights.gain_matrix[np.ix_(keep, keep)]
    N = null_space(np.kron(np.eye(rows.size), w_mc[None, :]))
    L = np.linalg.cholesky(N.T @ W @ N)
    basis = np.sqrt(level) * N @ np.linalg.inv(L).T
    return AdmissibleSet(w_mc, level, rows, basis, W, m, n)


def mode_summary(eigenvalues: Array) -> dict[str, float]:
    """Quantities bounded over the set: the smallest damping ratio of an oscillatory mode, the
    smallest and largest ``omega_n`` (rad/s) of an oscillatory mode, and the slowest decay rate
    ``sigma_min = min(-Re lambda)`` (1/s; the slowest time constant is ``1/sigma_min`` s).
    """
    osc = [md for md in modal_table(eigenvalues) if md.kind == "oscillatory"]
    return {
        "zeta_min": min((-md.eigenvalue.real / md.omega_n for md in osc), default=np.inf),
        "omega_n_min": min((md.omega_n for md in osc), default=np.inf),
        "omega_n_max": max((md.omega_n for md in osc), default=-np.inf),
        "sigma_min": float(np.min(-np.real(eigenvalues))),
    }


# quantity -> +1 to find its minimum over the set, -1 its maximum
_WORST = {"zeta_min": 1.0, "omega_n_min": 1.0, "omega_n_max": -1.0, "sigma_min": 1.0}


def worst_modes(
    aset: AdmissibleSet,
    case: FailureCase,
    *,
    spec: ModeSpec | None = None,
    samples: int = 2000,
    seed: int = 0,
) -> dict:
    """The worst RLAS (2.15) over the admissible set, by sampling then SLSQP from the best sample.

    For each quantity of :func:`mode_summary` (and, with ``spec``, the spec margin of
    :meth:`vadapt.analysis.flying_qualities.ModeSpec.margin` over the modes the spec judges,
    :func:`~vadapt.analysis.flying_qualities.select_modes`: its axis, and any zero mode beyond the
    RLAS's structural ones) returns the worst value, the ``Theta_xc`` where it occurs and the modes there.
    """
    r_c = aset.omega_mc[aset.n : aset.p - 1]

    def model(z: Array):
        return rlas(case, r_c, theta_xc=aset.theta_xc(z))

    def quantity(z: Array, name: str) -> float:
        m = model(z)
        if name == "margin":  # the modes the spec judges, as vadapt rlas and the campaign spec judge them
            return spec.margin(select_modes(spec, m.matrix, m.n, m.state_names, structural_zeros=m.structural_zeros))
        return mode_summary(m.eigenvalues)[name]

    names = dict(_WORST) | ({"margin": 1.0} if spec is not None else {})
    Z = aset.sample(samples, seed)
    table = [mode_summary(model(z).eigenvalues) | ({"margin": quantity(z, "margin")} if spec else {}) for z in Z]
    ball = {"type": "ineq", "fun": lambda z: 1.0 - z @ z, "jac": lambda z: -2.0 * z}
    out = {}
    for name, sign in names.items():
        values = np.array([sign * row[name] for row in table])
        if not np.isfinite(values).any():
            continue
        z0 = Z[int(np.nanargmin(values))]
        res = minimize(lambda z, nm=name, s=sign: s * quantity(z, nm), z0, method="SLSQP",
                       constraints=[ball], options={"maxiter": 100})  # fmt: skip
        z = res.x if res.fun <= sign * quantity(z0, name) and res.x @ res.x <= 1.0 + 1e-9 else z0
        m = model(z)
        out[name] = {"value": quantity(z, name), "theta_xc": aset.theta_xc(z).tolist(),
                     "modes": [md.as_dict() for md in m.modes]}  # fmt: skip
    return out


def compare_with_iterated(aset: AdmissibleSet, worst: dict, case: FailureCase, *, theta_xc: Array) -> dict:
    """Where an iterated ``theta_xc`` (fig 2-1) lies in the set and whether the worst modes bound its RLAS."""
    r_c = aset.omega_mc[aset.n : aset.p - 1]
    summary = mode_summary(rlas(case, r_c, theta_xc=theta_xc).eigenvalues)
    radius, residual = aset.radius_xc(theta_xc)
    bounded = {}
    for name, sign in _WORST.items():
        if name in worst and np.isfinite(summary[name]):
            bounded[name] = bool(sign * summary[name] >= sign * worst[name]["value"] - 1e-9)
    return {
        "radius": radius,
        "residual": residual,
        "inside": bool(radius <= 1.0 + 1e-9 and residual <= 1e-9 * max(1.0, float(np.linalg.norm(theta_xc)))),
        "iterated": summary,
        "bounded": bounded,
    }
