"""Certified regions of bounded trajectories (Theorems 4.1 and 4.2) and their empirical check.

Both theorems bound the plant state of the TSH law (4.18)-(4.19) under magnitude saturation. They
take ``K_max``, a bound on the gain errors ``||K_x - K_x*||``, ``||K_r - K_r*||``,
``||k_f - k_f*||`` over all time; since ``V`` (4.20) never increases,
``V >= (lambda_min / gamma_max) ||Theta_tilde||_F^2`` turns it into the condition (ii)
``sqrt(V(t0)) <= K_max sqrt(lambda_min / gamma_max)`` on the initial conditions. Where the
printed formulas disagree with the proof (ERRATA 6) the proof is followed; every choice is listed
in the docstrings below and in docs/bounds.md.

Conventions of the law (:mod:`vadapt.control.law`): ``Delta_u = u - u_c`` (ERRATA 3),
``A_m^T P + P A_m = -Q`` (ERRATA 4), ``omega = [x; r; 1]`` (the bias ``k_f`` always adapts),
``Gamma_x = Gamma_u Gamma_omega[x-block]`` and so on, ``e_u(t0) = x(t0)`` (the law starts with
``x_m = e_Delta = 0``). The plant's ``f`` enters as ``B f`` (:mod:`vadapt.models.plant`), so the
thesis's ``f`` of (4.11) is ``Lambda^-1 f``.

:func:`empirical_region` samples initial states and gain errors, simulates them in one batch and
reports the largest radius found bounded beside the certified one.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field, fields, replace
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike

from vadapt.analysis.lyapunov import LyapunovWeights, lyapunov_weights
from vadapt.control.commands import Command
from vadapt.control.nominal import ideal_gains
from vadapt.errors import ModelError
from vadapt.models.validation import Array, as_vector
from vadapt.sim.case import FailureCase
from vadapt.sim.closed_loop import ClosedLoop, closed_loop
from vadapt.sim.simulate import simulate

#: Units of the reported quantities (the example of section 4.4 is dimensionless).
UNITS: dict[str, str] = {
    "x_min": "state units",
    "x_max": "state units",
    "k_max": "gain units",
    "k_max_bar": "gain units",
    "K_max": "gain units",
    "K_max_bar": "gain units",
    "rho": "dimensionless",
    "P_B": "units of P B",
    "beta": "units of P B",
    "a_0": "input units",
    "q_min": "units of Q",
    "p_min": "units of P",
    "p_max": "units of P",
    "r_max": "command units",
    "u_bar": "input units",
    "u_bar_min": "input units",
    "u_bar_max": "input units",
    "lambda_min": "dimensionless",
    "gamma_max": "gain-rate units",
    "a_p": "1/s",
    "a_m": "1/s",
    "b_p": "state units/(input units s)",
    "k_r_star": "gain units",
    "K_x_star_norm": "gain units",
    "K_r_star_norm": "gain units",
    "k_f_star_norm": "input units",
    "f_norm": "input units",
}


class _Region(ABC):
    """What Theorems 4.1 and 4.2 share: condition (i) on ``||x(t0)||``, (ii) on ``V(t0)``."""

    theorem: ClassVar[str]
    weights: LyapunovWeights

    @property
    @abstractmethod
    def conditions_hold(self) -> bool:
        """Whether the region is non-empty for this gain-error bound (see the subclass)."""

    @property
    @abstractmethod
    def gain_bound(self) -> float:
        """The ``K_max`` (``k_max``) the quantities were computed with (gain units)."""

    @property
    @abstractmethod
    def state_radius(self) -> float:
        """Condition (i): ``||x(t0)||`` must be below this (state units)."""

    @property
    @abstractmethod
    def state_bound(self) -> float:
        """The theorem's guarantee ``||x(t)|| < x_max`` for every certified start (state units)."""

    def holds_for(self, x0: ArrayLike, theta_tilde0: ArrayLike, lambda_tilde0: ArrayLike = 0.0) -> bool:
        """Whether conditions (i) and (ii) hold for ``x(t0)``, ``Theta(t0) - Theta*`` (m x p) and
        ``Lambda - lambda_hat(t0)``.

        (ii) is checked against the ``K_max`` the region was computed with,
        ``V(t0) <= K_max^2 lambda_min / gamma_max``: it implies the printed
        ``sqrt(V(t0)) < K_max_bar sqrt(lambda_min / gamma_max)`` because ``K_max < K_max_bar``,
        and it makes ``K_max`` a valid bound for the quantities that depend on it.
        """
        V0 = self.weights.value(x0, theta_tilde0, lambda_tilde0)
        radius = float(np.linalg.norm(np.asarray(x0, dtype=float)))
        return bool(
            self.conditions_hold and radius < self.state_radius and V0 <= self.gain_bound**2 * self.weights.gain_weight
        )

    def certified_radius(self, gain_error: float, lambda_tilde0: ArrayLike = 0.0) -> float:
        """Largest ``R`` (state units) such that every start with ``||x(t0)|| < R`` and
        ``||Theta(t0) - Theta*||_F = gain_error`` (any direction) is certified."""
        w = self.weights
        lt = as_vector("lambda_tilde0", lambda_tilde0, w.Gamma_lambda_inv.shape[0])
        budget = self.gain_bound**2 * w.gain_weight - w.worst_gain_weight * gain_error**2 - lt @ w.Gamma_lambda_inv @ lt
        if not self.conditions_hold or budget <= 0:
            return 0.0
        return float(min(self.state_radius, np.sqrt(budget / np.linalg.eigvalsh(w.P).max())))

    def as_dict(self) -> dict[str, str | bool | float]:
        """``theorem``, ``conditions_hold`` and every quantity by name (units in :data:`UNITS`)."""
        quantities = {f.name: float(getattr(self, f.name)) for f in fields(self) if f.repr}
        return {"theorem": self.theorem, "conditions_hold": self.conditions_hold, **quantities}


@dataclass(frozen=True)
class Theorem41(_Region):
    """Quantities of Theorem 4.1 (section 4.2, scalar plant), with the bias ``k_f`` included.

    The law adapts ``u = k_x x + k_r r + k_f``; the printed formulas omit ``k_f``. Carrying
    ``|k_f - k_f*| <= k_max`` through the proof adds ``b_p k_max`` to the linear term of case A
    and sub-case B(ii), which turns ``k_max r_max`` into ``k_max (r_max + 1)``::

        x_min     = b_p (|k_r*| r_max + k_max (r_max + 1)) / (a_m - b_p k_max)
        x_max     = b_p u_bar / |a_p|
        k_max_bar = (a_m - |a_p| |k_r*| r_max / u_bar) / (b_p + |a_p| (r_max + 1) / u_bar)

    (``r_max + 1 -> r_max`` gives the printed ones). ``k_max < k_max_bar`` is equivalent to
    ``x_min < x_max`` and ``b_p k_max < a_m`` (the proof's step). ``b_p`` is the plant's
    ``B Lambda``; ``u_bar = min(-u_min, u_max)`` (sub-case B(i) only needs the smallest
    magnitude a saturated input takes, so asymmetric limits are covered).
    """

    theorem: ClassVar[str] = "4.1"
    a_p: float
    b_p: float
    a_m: float
    k_r_star: float
    u_bar: float
    r_max: float
    k_max: float
    x_min: float
    x_max: float
    k_max_bar: float
    weights: LyapunovWeights = field(repr=False)

    @property
    def conditions_hold(self) -> bool:
        """``k_max < k_max_bar``: the annulus ``x_min < |x| <= x_max`` is non-empty."""
        return bool(self.k_max < self.k_max_bar)

    @property
    def gain_bound(self) -> float:
        """``k_max`` (gain units)."""
        return self.k_max

    @property
    def state_radius(self) -> float:
        """``x_max`` (condition i; state units)."""
        return self.x_max

    @property
    def state_bound(self) -> float:
        """``x_max`` (state units)."""
        return self.x_max


@dataclass(frozen=True)
class Theorem42(_Region):
    """Quantities of Theorem 4.2 (section 4.3), as the proof derives them (ERRATA 6).

    ::

        beta      = P_B K_max / (||K_x*|| + K_max)                                    (4.21)
        a_0       = u_bar_min K_max / (||K_x*|| + K_max) - 2 ||f||                    (4.22)
        x_min     = P_B (3 K_max (r_max + 1) + 3 ||K_r*|| r_max + 2 u_bar_max + ||k_f*||)
                    / (q_min - 3 P_B K_max)                                           (4.23)
        x_max     = P_B a_0 / |q_min - 2 P_B ||K_x*|| |                               (4.35)
        K_max_bar = (q_min - c C_0) / (3 P_B + 3 c (r_max + 1)),
                    c = rho |q_min - 2 P_B ||K_x*|| | / a_0,
                    C_0 = 3 ||K_r*|| r_max + 2 u_bar_max + ||k_f*||                   (4.25)

    Departures from the print: (4.24) has a factor 3 where sub-case B(i) (4.35) derives 2, as
    (4.25) and (4.29) already use; (4.22) prints ``k_max`` for ``K_max``. ``a_0`` and so
    ``K_max_bar`` depend on ``K_max``: ``K_max_bar`` is evaluated at ``a_0(K_max)``, and
    ``K_max < K_max_bar`` is then equivalent to ``rho x_min < x_max`` (4.29)-(4.30) with
    ``3 P_B K_max < q_min`` (4.31). ``K_max_bar`` is NaN where ``a_0 <= 0`` (Assumption 4.1
    fails). The invariant level set is ``W = x^T P x = p_min x_max^2``, not the printed
    ``p_min x_min^2`` (4.27): it gives ``||x(t)|| < x_max`` from ``||x(t0)|| < x_max / rho``.
    ``gamma_max`` is the largest eigenvalue of the gain blocks ``Gamma_u Gamma_omega``; the
    printed list also names ``Gamma_lambda``, which the proof never uses.
    """

    theorem: ClassVar[str] = "4.2"
    K_max: float
    r_max: float
    q_min: float
    p_min: float
    p_max: float
    rho: float
    P_B: float
    u_bar_min: float
    u_bar_max: float
    lambda_min: float
    gamma_max: float
    K_x_star_norm: float
    K_r_star_norm: float
    k_f_star_norm: float
    f_norm: float
    beta: float
    a_0: float
    x_min: float
    x_max: float
    K_max_bar: float
    weights: LyapunovWeights = field(repr=False)

    @property
    def conditions_hold(self) -> bool:
        """Assumption 4.1 (``a_0 > 0``) and ``K_max < K_max_bar`` (so ``rho x_min < x_max``)."""
        return bool(self.a_0 > 0 and self.K_max < self.K_max_bar)

    @property
    def gain_bound(self) -> float:
        """``K_max`` (gain units)."""
        return self.K_max

    @property
    def state_radius(self) -> float:
        """``x_max / rho`` (condition i; state units)."""
        return self.x_max / self.rho

    @property
    def state_bound(self) -> float:
        """``x_max`` (state units)."""
        return self.x_max


def _ratio(num: float, den: float) -> float:
    """``num / den`` with ``inf`` for a zero denominator (an unbounded radius)."""
    return num / den if den != 0 else np.inf


def _check_loop(loop: ClosedLoop, theorem: str, r_max: float, K_max: float) -> None:
    law, plant = loop.law, loop.plant
    g = law.gains
    if not (g.adaptive and g.tsh and g.adapt_lambda):
        raise ModelError(
            f"Theorem {theorem} is about the TSH law (4.19): build the gains with tsh=True and lambda_hat adaptation on"
        )
    if not np.all(g.adapted):
        fixed = ", ".join(str(i) for i in np.flatnonzero(~g.adapted))
        raise ModelError(
            f"Theorem {theorem} is about the law (4.19), which adapts every gain; regressor entries {fixed} do not "
            "adapt, so their gain error stays out of V (4.20) and K_max does not bound it: adapt every entry"
        )
    if g.modification.kind != "none":
        why = ("keeps V_dot <= -e_u^T Q e_u only while Theta* lies inside its bound, which the theorem's "
               "bounds do not check" if g.modification.kind == "projection"
               else "can raise V, so V(t0) bounds no gain error")  # fmt: skip
        raise ModelError(
            f"Theorem {theorem} needs V_dot = -e_u^T Q e_u (4.20), the unmodified law (4.19); the "
            f"{g.modification.kind} modification {why}: remove it"
        )
    if not np.allclose(g.B_s, plant.B):
        raise ModelError(f"Theorem {theorem} assumes the law's B_s equals the plant's B_p")
    if np.any(plant.E) or np.any(plant.d):
        raise ModelError(f"Theorem {theorem} covers x_dot = A x + B Lambda sat(u) + B f: E, d = 0")
    if np.any(plant.Lambda <= 0):
        raise ModelError(f"Theorem {theorem} needs Lambda > 0 (got {plant.Lambda.tolist()})")
    L = np.diag(plant.Lambda)
    if not np.allclose(g.Gamma_u @ L, L @ g.Gamma_u):
        raise ModelError("(4.20) needs Gamma_u to commute with Lambda: use a diagonal Gamma_u")
    if not (r_max >= 0 and K_max >= 0):
        raise ModelError(f"r_max = {r_max} and K_max = {K_max} must be >= 0")


def total_ideal_gains(loop: ClosedLoop) -> tuple[Array, Array, Array]:
    """``(K_x*, K_r*, k_f*)`` of the whole input ``u`` (nominal plus adaptive part) (4.16)."""
    law, n, l = loop.law, loop.law.n, loop.law.l
    theta = ideal_gains(loop.plant, law.reference, law.nominal)
    return (
        law.nominal.K_x + theta[:, :n],
        law.nominal.K_r + theta[:, n : n + l],
        theta[:, n + l],
    )


def theorem_4_1(loop: ClosedLoop, *, r_max: float, k_max: float) -> Theorem41:
    """Theorem 4.1's quantities for a scalar loop (n = m = l = 1), ``|r| <= r_max``, and gain
    errors bounded by ``k_max`` (see :class:`Theorem41`).

    Raises :class:`~vadapt.errors.ModelError` unless the loop is the scalar TSH law with
    ``b_p > 0``, ``f = 0`` and limits ``u_min < 0 < u_max``.
    """
    _check_loop(loop, "4.1", r_max, k_max)
    plant, law = loop.plant, loop.law
    if (plant.n, plant.m, law.l) != (1, 1, 1):
        raise ModelError(
            f"Theorem 4.1 is scalar (n = m = l = 1); this loop has n = {plant.n}, "
            f"m = {plant.m}, l = {law.l}: use theorem_4_2"
        )
    b_p = float(plant.B[0, 0] * plant.Lambda[0])
    if b_p <= 0:
        raise ModelError(f"Theorem 4.1 assumes b_p > 0 (4.1), got {b_p:g}; flip the input's sign")
    if np.any(plant.f):
        raise ModelError("Theorem 4.1 has no input offset (f = 0); use theorem_4_2, which has f")
    u_bar = float(min(-law.saturation.u_min[0], law.saturation.u_max[0]))
    if not u_bar > 0:
        raise ModelError("Theorem 4.1 needs limits u_min < 0 < u_max (4.2)")
    a_p = float(plant.A[0, 0])
    a_m = -float(law.reference.A_m[0, 0])
    k_r = abs(float(total_ideal_gains(loop)[1][0, 0]))
    slope = abs(a_p) / u_bar
    return Theorem41(
        a_p=a_p,
        b_p=b_p,
        a_m=a_m,
        k_r_star=k_r,
        u_bar=u_bar,
        r_max=float(r_max),
        k_max=float(k_max),
        x_min=(b_p * (k_r * r_max + k_max * (r_max + 1)) / (a_m - b_p * k_max) if a_m > b_p * k_max else np.inf),
        x_max=_ratio(b_p * u_bar, abs(a_p)),
        k_max_bar=(a_m - slope * k_r * r_max) / (b_p + slope * (r_max + 1)),
        weights=lyapunov_weights(loop.law, loop.plant),
    )


def theorem_4_2(loop: ClosedLoop, *, r_max: float, K_max: float) -> Theorem42:
    """Theorem 4.2's quantities for ``||r|| <= r_max`` and gain errors bounded by ``K_max``
    (see :class:`Theorem42`).

    Raises :class:`~vadapt.errors.ModelError` unless the loop is the TSH law with the elliptical
    saturation ``E_s`` (4.12) the theorem is proved for (Remark 4.3: not the rectangular one).
    """
    _check_loop(loop, "4.2", r_max, K_max)
    plant, law = loop.plant, loop.law
    if law.saturation.kind != "elliptical":
        raise ModelError(
            f"Theorem 4.2 is proved for the elliptical saturation E_s (4.12), not "
            f"{law.saturation.kind!r} (Remark 4.3); build the loop with saturation('elliptical')"
        )
    K_x, K_r, k_f = total_ideal_gains(loop)
    P, weights = law.P, lyapunov_weights(loop.law, loop.plant)
    p_eig = np.linalg.eigvalsh(P)
    q_min = float(np.linalg.eigvalsh(law.gains.Q).min())
    rho = float(np.sqrt(p_eig.max() / p_eig.min()))
    P_B = float(np.linalg.norm(P @ plant.B * plant.Lambda, 2))
    u_min, u_max = float(law.saturation.u_max.min()), float(law.saturation.u_max.max())
    nKx, nKr, nkf = (float(np.linalg.norm(M, 2)) for M in (K_x, K_r, np.atleast_2d(k_f)))
    f_norm = float(np.linalg.norm(plant.f / plant.Lambda))
    a_0 = u_min * K_max / (nKx + K_max) - 2 * f_norm if nKx + K_max > 0 else -2 * f_norm
    D = abs(q_min - 2 * P_B * nKx)
    C_0 = 3 * nKr * r_max + 2 * u_max + nkf
    c = rho * D / a_0 if a_0 > 0 else np.nan
    return Theorem42(
        K_max=float(K_max),
        r_max=float(r_max),
        q_min=q_min,
        p_min=float(p_eig.min()),
        p_max=float(p_eig.max()),
        rho=rho,
        P_B=P_B,
        u_bar_min=u_min,
        u_bar_max=u_max,
        lambda_min=float(plant.Lambda.min()),
        gamma_max=weights.gamma_max,
        K_x_star_norm=nKx,
        K_r_star_norm=nKr,
        k_f_star_norm=nkf,
        f_norm=f_norm,
        beta=_ratio(P_B * K_max, nKx + K_max),
        a_0=a_0,
        x_min=(
            P_B * (3 * K_max * (r_max + 1) + C_0) / (q_min - 3 * P_B * K_max) if q_min > 3 * P_B * K_max else np.inf
        ),
        x_max=_ratio(P_B * a_0, D),
        K_max_bar=(q_min - c * C_0) / (3 * P_B + 3 * c * (r_max + 1)),
        weights=weights,
    )


def region_at_start(
    loop: ClosedLoop, *, r_max: float, k_max: float | None = None
) -> tuple[Theorem41 | Theorem42, float, bool]:
    """Theorem 4.1 (one state, one input) or 4.2 for ``loop`` at its initial conditions.

    ``V(t0)`` (4.20) is taken at ``e_u(t0) = x0``, ``Theta0 - Theta*`` and ``Lambda - lambda_hat0``
    of the unfailed plant; ``k_max`` (gain units) defaults to the smallest bound condition (ii)
    allows, ``sqrt(V(t0) / gain_weight)``; ``r_max`` is the command-norm bound (command units).
    Returns the region, ``V(t0)`` (dimensionless) and whether the initial conditions are certified.
    """
    law, plant = loop.law, loop.plant
    theta_tilde0 = law.gains.Theta0 - FailureCase(loop).theta_star  # before any failure
    lambda_tilde0 = plant.Lambda - law.gains.lambda_hat0
    weights = lyapunov_weights(law, plant)
    V0 = weights.value(plant.x0, theta_tilde0, lambda_tilde0)
    K = float(np.sqrt(V0 / weights.gain_weight)) if k_max is None else k_max
    if law.n == 1 and law.m == 1:
        region: Theorem41 | Theorem42 = theorem_4_1(loop, r_max=r_max, k_max=K)
    else:
        region = theorem_4_2(loop, r_max=r_max, K_max=K)
    return region, V0, region.holds_for(plant.x0, theta_tilde0, lambda_tilde0)


@dataclass(frozen=True)
class EmpiricalRegion:
    """Sampled starts, their certificates and simulated outcomes (:func:`empirical_region`).

    Per-sample arrays: ``radius`` (``||x(t0)||``, state units), ``certified`` (conditions (i)
    and (ii) hold), ``diverged`` (left ``divergence_bound`` within the horizon) and ``x_peak``
    (largest saved ``||x(t)||``, state units).
    """

    radius: Array
    certified: Array
    diverged: Array
    x_peak: Array
    gain_error: float
    certified_radius: float
    state_bound: float

    @property
    def empirical_radius(self) -> float:
        """Largest sampled radius (state units) at and below which no sampled start diverged."""
        ok = self.radius[self.radius < self.diverged_radius]
        return float(ok.max()) if ok.size else 0.0

    @property
    def diverged_radius(self) -> float:
        """Smallest sampled radius (state units) with a diverged start (``inf`` if none).

        The sampled boundary lies in ``[empirical_radius, diverged_radius)``.
        """
        return float(self.radius[self.diverged].min()) if self.diverged.any() else np.inf

    @property
    def conservatism(self) -> float:
        """``certified_radius / empirical_radius`` (dimensionless; NaN if nothing was bounded)."""
        return self.certified_radius / self.empirical_radius if self.empirical_radius else np.nan

    @property
    def violations(self) -> int:
        """Certified starts that diverged or left ``||x|| < x_max``: 0 for a sound certificate."""
        bad = self.diverged | ~(self.x_peak < self.state_bound)
        return int(np.count_nonzero(self.certified & bad))

    def as_dict(self) -> dict[str, float | int]:
        """Summary numbers (radii in state units, gain error in gain units)."""
        return {
            "gain_error": self.gain_error,
            "certified_radius": self.certified_radius,
            "empirical_radius": self.empirical_radius,
            "diverged_radius": self.diverged_radius,
            "conservatism": self.conservatism,
            "samples": int(self.radius.size),
            "certified_samples": int(np.count_nonzero(self.certified)),
            "diverged_samples": int(np.count_nonzero(self.diverged)),
            "violations": self.violations,
        }


def empirical_region(
    loop: ClosedLoop,
    region: Theorem41 | Theorem42 | None,
    command: Command,
    *,
    radii: ArrayLike,
    gain_error: float = 0.0,
    n_directions: int = 16,
    seed: int = 0,
    t_final: float,
    dt: float,
    divergence_bound: float = 1e3,
    save_every: int = 10,
) -> EmpiricalRegion:
    """Sample starts, simulate them in one batch, and compare with the certified region.

    For each radius (state units) ``n_directions`` states ``x(t0)`` of that norm are drawn
    uniformly on the sphere, each with a gain error ``Theta(t0) - Theta*`` of Frobenius norm
    ``gain_error`` in a random direction (``numpy.random.default_rng(seed)``); ``lambda_hat(t0)``
    is the loop's. ``region=None`` certifies nothing (for loops no theorem covers, such as
    rectangular saturation).
    """
    radii = np.asarray(radii, dtype=float).reshape(-1)
    if radii.size == 0 or np.any(radii <= 0):
        raise ModelError("radii must be a non-empty list of positive state norms")
    law, plant = loop.law, loop.plant
    n, m, p = law.n, law.m, law.p
    rng = np.random.default_rng(seed)
    radius = np.repeat(radii, n_directions)
    x0 = rng.standard_normal((radius.size, n))
    x0 *= (radius / np.linalg.norm(x0, axis=1))[:, None]
    dtheta = rng.standard_normal((radius.size, m, p))
    dtheta *= gain_error / np.linalg.norm(dtheta, axis=(1, 2))[:, None, None]
    theta_star = ideal_gains(plant, law.reference, law.nominal)
    lambda_tilde0 = plant.Lambda - law.gains.lambda_hat0
    loops = [
        closed_loop(
            replace(plant, x0=x),
            replace(law, gains=replace(law.gains, Theta0=theta_star + d)),
        )
        for x, d in zip(x0, dtheta, strict=True)
    ]
    ds = simulate(
        loops, command, t_final=t_final, dt=dt, save="full", save_every=save_every,
        divergence_bound=divergence_bound,
    )  # fmt: skip
    certified = np.array(
        [region is not None and region.holds_for(x, d, lambda_tilde0) for x, d in zip(x0, dtheta, strict=True)]
    )
    return EmpiricalRegion(
        radius=radius,
        certified=certified,
        diverged=ds.diverged.values.astype(bool),
        x_peak=np.nanmax(np.linalg.norm(ds.x.values, axis=-1), axis=1),
        gain_error=float(gain_error),
        certified_radius=(0.0 if region is None else region.certified_radius(gain_error, lambda_tilde0)),
        state_bound=np.inf if region is None else region.state_bound,
    )
