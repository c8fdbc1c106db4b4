"""Validated gains: the fixed nominal controller and the adaptive law's parameters.

The adaptive law (DESIGN.md, written once in :mod:`vadapt.control.law`)::

    u_c = K_nom_x x + K_nom_r r + Theta omega,   omega = [x; r; 1]
    Theta_dot      = -Gamma_u s omega^T Gamma_omega,    s = B_s^T P e_u
    lambda_hat_dot = +Gamma_lambda diag(Delta_u) s       (5.14)

Chapter 2/3 (2.6): ``Gamma_u = 1``, ``Gamma_omega = Gamma`` (size n+2), ``B_s = b``.
Chapter 4/5 (4.19), (5.11)-(5.13): ``Gamma_u = Gamma_i`` on the input side, ``Gamma_omega = I``.
Per-block rates ``Gamma_x = a G``, ``Gamma_r = b G``, ``Gamma_f = c G`` (the thesis's choices
all have this form) are ``Gamma_u = G`` with ``Gamma_omega = diag(a..., b..., c)`` (``a`` repeated
n times, ``b`` l times).

A subset of the regressor may be adapted (``adapted``): the rows and columns of ``Gamma_omega``
of the other entries are zero, so their columns of ``Theta`` keep ``Theta0`` (Astrom & Wittenmark's
example 5.7 adapts ``k_x`` and ``k_r`` only, no bias).

A robustness modification (:class:`Modification`, docs/modifications.md) changes the updates::

    sigma:       Theta_dot = -Gamma_u (s omega^T + sigma (Theta - Theta0)) Gamma_omega
                 lambda_hat_dot = Gamma_lambda (diag(Delta_u) s - sigma (lambda_hat - lambda_hat0))
    e:           the same with sigma -> mu ||e_u||
    projection:  each row of Theta (on the adapted entries) and lambda_hat by the smooth convex
                 projection operator, bounds theta_max (per row) and lambda_max
    dead_zone:   no update while sqrt(e_u^T P e_u) < e0
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from vadapt.errors import ModelError
from vadapt.models.validation import Array, as_gain, as_matrix, as_vector


@dataclass(frozen=True)
class NominalGains:
    """A fixed state-feedback / feed-forward controller ``u_nom = K_x x + K_r r`` (3.4).

    The sign convention is the thesis's: ``u = + K_x x``. python-control's ``lqr`` returns ``K``
    for ``u = -K x``; build from it with :meth:`from_lqr`, which negates it (ERRATA 7 notes the
    same difference for section 3.2's printed gain).

    Parameters
    ----------
    K_x : array_like
        State feedback (m x n).
    K_r : array_like
        Command feed-forward (m x l).

    Raises
    ------
    ModelError
        When a gain is not a finite matrix or the two have different numbers of rows.
    """

    K_x: Array
    K_r: Array

    @classmethod
    def from_lqr(cls, K: ArrayLike, K_r: ArrayLike) -> NominalGains:
        """Nominal gains from python-control's LQ gain ``K`` (``u = -K x``): ``K_x = -K``.

        Parameters
        ----------
        K : array_like
            The first return value of ``control.lqr(A, B, Q, R)`` (m x n), for ``u = -K x``.
        K_r : array_like
            Command feed-forward (m x l) in vadapt's convention ``u = K_x x + K_r r``, for example
            :func:`~vadapt.control.nominal.tracking_feedforward`.

        Returns
        -------
        NominalGains
            ``u = -K x + K_r r``.

        Examples
        --------
        >>> import control
        >>> import vadapt as va
        >>> K, _, _ = control.lqr([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], [[1.0, 0.0], [0.0, 1.0]], [[1.0]])
        >>> va.NominalGains.from_lqr(K, [[1.0]]).K_x.round(4)
        array([[-1.    , -1.7321]])
        """
        return cls(-np.atleast_2d(np.asarray(K, dtype=float)), K_r)

    def __post_init__(self) -> None:
        K_x = np.atleast_2d(np.array(self.K_x, dtype=float))
        K_x = as_matrix("K_nom_x", K_x, (None, None))
        K_r = as_matrix("K_nom_r", np.atleast_2d(np.array(self.K_r, dtype=float)), (K_x.shape[0], None))
        object.__setattr__(self, "K_x", K_x)
        object.__setattr__(self, "K_r", K_r)


MODIFICATIONS = ("none", "sigma", "e", "projection", "dead_zone")
#: The parameters of each modification (the others must not be given).
MODIFICATION_PARAMETERS = {"none": (), "sigma": ("sigma",), "e": ("mu",),
                           "projection": ("theta_max", "lambda_max", "projection_tolerance"),
                           "dead_zone": ("e0",)}  # fmt: skip


@dataclass(frozen=True)
class Modification:
    """A robustness modification of the adaptive law (module docstring; docs/modifications.md).

    Build with :func:`modification`. ``kind = "none"`` is the law of the thesis. ``sigma``
    (sigma-modification, dimensionless) and ``mu`` (e-modification, 1/state units: ``mu ||e_u||``
    is dimensionless) are leakage rates that scale the adaptation rates; ``theta_max`` (m, gain
    units) bounds the norm of each row of ``Theta`` on its adapted entries, ``lambda_max``
    (dimensionless; ``inf``: no projection) the norm of ``lambda_hat``; ``tolerance`` is the
    projection's ``epsilon``: the operator acts in the band
    ``theta_max / sqrt(1 + epsilon) < ||theta|| <= theta_max``; ``e0`` is the dead zone's width
    on ``sqrt(e_u^T P e_u)`` (state units).
    """

    kind: str = "none"
    sigma: float = 0.0
    mu: float = 0.0
    theta_max: Array | None = None
    lambda_max: float = np.inf
    tolerance: float = 0.1
    e0: float = 0.0

    @property
    def leakage(self) -> bool:
        """Whether the updates have a leakage term (sigma- or e-modification)."""
        return self.kind in ("sigma", "e")

    @property
    def rank_one(self) -> bool:
        """Whether ``Theta_dot`` stays the rank-one ``-v w^T`` of the thesis's law (none, dead zone)."""
        return self.kind in ("none", "dead_zone")


def modification(kind: str = "none", *, m: int = 1, prefix: str = "", **params: object) -> Modification:
    """Create a validated :class:`Modification`.

    Parameters
    ----------
    kind : {"none", "sigma", "e", "projection", "dead_zone"}
        Which modification.
    m : int, default 1
        Number of inputs (rows of ``Theta``): ``theta_max`` is one value or ``m``.
    prefix : str, default ""
        Prepended to the parameter names in error messages (a scenario file's ``"adaptive."``).
    **params
        ``sigma`` (> 0) for ``"sigma"``; ``mu`` (> 0) for ``"e"``; ``theta_max`` (> 0, one or m
        values), ``lambda_max`` (> 0, optional) and ``projection_tolerance`` (epsilon > 0,
        default 0.1) for ``"projection"``; ``e0`` (> 0) for ``"dead_zone"``.

    Returns
    -------
    Modification

    Raises
    ------
    ModelError
        On an unknown kind, a parameter of another modification, a missing, non-finite or
        non-positive parameter; the message names the parameter.

    Examples
    --------
    >>> import vadapt as va
    >>> va.modification("sigma", sigma=0.01).sigma
    0.01
    >>> va.modification("projection", m=2, theta_max=5.0).theta_max.tolist()
    [5.0, 5.0]
    """
    if kind not in MODIFICATIONS:
        raise ModelError(f"'{prefix}modification' = {kind!r} is not a modification; use "
                         + ", ".join(repr(k) for k in MODIFICATIONS))  # fmt: skip
    allowed = MODIFICATION_PARAMETERS[kind]
    for name in params:
        if name not in allowed:
            owner = next((k for k, v in MODIFICATION_PARAMETERS.items() if name in v), None)
            why = f"is a parameter of modification = {owner!r}" if owner else "is not a parameter of any modification"
            raise ModelError(f"'{prefix}{name}' {why}, but modification = {kind!r}; remove it or change the "
                             "modification")  # fmt: skip

    def positive(name: str, required: bool = True) -> Array | None:
        if name not in params or params[name] is None:
            if required:
                raise ModelError(f"modification = {kind!r} needs '{prefix}{name}' (a number > 0)")
            return None
        value = np.atleast_1d(np.asarray(params[name], dtype=float))
        if not np.all(np.isfinite(value)) or not np.all(value > 0):
            shown = float(value[0]) if value.size == 1 else value.tolist()
            raise ModelError(f"'{prefix}{name}' = {shown} must be finite and > 0")
        return value

    if kind == "sigma":
        return Modification(kind, sigma=float(positive("sigma")[0]))
    if kind == "e":
        return Modification(kind, mu=float(positive("mu")[0]))
    if kind == "dead_zone":
        return Modification(kind, e0=float(positive("e0")[0]))
    if kind == "projection":
        th = positive("theta_max")
        if th.size not in (1, m):
            raise ModelError(f"'{prefix}theta_max' has {th.size} values; give one, or one per input ({m})")
        lam = positive("lambda_max", required=False)
        eps = positive("projection_tolerance", required=False)
        return Modification(kind, theta_max=np.broadcast_to(th, (m,)).copy(),
                            lambda_max=np.inf if lam is None else float(lam[0]),
                            tolerance=0.1 if eps is None else float(eps[0]))  # fmt: skip
    return Modification()


@dataclass(frozen=True)
class AdaptiveGains:
    """Parameters of the adaptive law (2.6), (4.19), (5.11)-(5.14).

    Build with :func:`adaptive_gains`. ``adaptive=False`` freezes ``Theta`` at ``Theta0``: a fixed
    controller is the same structure with zero adaptation rates (DESIGN.md). ``adapted`` marks the
    regressor entries whose column of ``Theta`` adapts; ``Gamma_omega`` is zero outside them.
    """

    Q: Array
    Gamma_u: Array
    Gamma_omega: Array
    Gamma_lambda: Array
    B_s: Array
    Theta0: Array
    lambda_hat0: Array
    tsh: bool = False
    adapt_lambda: bool = False
    adaptive: bool = True
    adapted: Array | None = None
    modification: Modification = Modification()

    def __post_init__(self) -> None:
        mask = np.ones(self.p, bool) if self.adapted is None else np.asarray(self.adapted, bool)
        object.__setattr__(self, "adapted", mask)

    @property
    def Gamma_omega_inv(self) -> Array:
        """Inverse of ``Gamma_omega`` on the adapted entries (zero elsewhere): the weight of
        ``Theta_tilde`` in the Lyapunov function (2.10), (4.20), which counts adapted entries only."""
        k = np.flatnonzero(self.adapted)
        out = np.zeros_like(self.Gamma_omega)
        out[np.ix_(k, k)] = np.linalg.inv(self.Gamma_omega[np.ix_(k, k)])
        return out

    @property
    def n(self) -> int:
        """Number of states."""
        return self.B_s.shape[0]

    @property
    def m(self) -> int:
        """Number of inputs."""
        return self.B_s.shape[1]

    @property
    def p(self) -> int:
        """Length of the regressor ``omega = [x; r; 1]``."""
        return self.Gamma_omega.shape[0]


def adaptive_gains(
    *,
    B_s: ArrayLike,
    n_commands: int,
    Q: ArrayLike,
    Gamma: ArrayLike | None = None,
    Gamma_u: ArrayLike | None = None,
    Gamma_lambda: ArrayLike | None = None,
    Theta0: ArrayLike | None = None,
    lambda_hat0: ArrayLike = 1.0,
    tsh: bool = False,
    adapt_lambda: bool | None = None,
    adaptive: bool = True,
    adapted: ArrayLike | None = None,
    modification: Modification | None = None,
    prefix: str = "",
) -> AdaptiveGains:
    """Create validated :class:`AdaptiveGains`.

    Parameters
    ----------
    B_s : array_like
        The known input matrix the law uses in ``s = B_s^T P e_u`` (n x m): ``b`` in (3.8),
        ``B_p`` in (5.11).
    n_commands : int
        l, the number of commands in ``omega = [x; r; 1]`` (p = n + l + 1).
    Q : array_like
        The Lyapunov weight of ``A_m^T P + P A_m = -Q`` (scalar, diagonal or matrix; SPD).
    Gamma : array_like, optional
        Regressor-side rate ``Gamma_omega`` (p x p, SPD; default I), as in (2.6).
    Gamma_u : array_like, optional
        Input-side rate (m x m, SPD; default I), as ``Gamma_i`` in (5.11)-(5.13).
    Gamma_lambda : array_like, optional
        Rate of ``lambda_hat`` in (5.14) (m x m, SPD; default I).
    Theta0 : array_like, optional
        Initial ``Theta = [K_x K_r k_f]`` (m x p; default zeros).
    lambda_hat0 : array_like, default 1.0
        Initial effectiveness estimate.
    tsh : bool, default False
        Training signal hedging on (4.18) (``e_Delta`` integrated) or off (``e_Delta = 0``).
    adapt_lambda : bool, optional
        Adapt ``lambda_hat`` by (5.14); defaults to ``tsh``.
    adaptive : bool, default True
        ``False`` freezes ``Theta`` (a fixed-gain controller).
    adapted : array_like of bool, optional
        Which regressor entries adapt (p booleans; default all). ``Gamma``'s rows and columns of
        the others are set to zero (their ``Theta`` columns stay at ``Theta0``); ``Gamma`` must be
        SPD on the adapted entries.
    modification : Modification, optional
        A robustness modification (:func:`modification`; default none).
    prefix : str, default ""
        Prepended to the modification's parameter names in error messages.

    Returns
    -------
    AdaptiveGains

    Raises
    ------
    ModelError
        On a wrong shape or a NaN; :class:`~vadapt.errors.NotPositiveDefiniteError` when ``Q`` or
        a rate is not symmetric positive definite.

    Examples
    --------
    >>> import vadapt as va
    >>> g = va.adaptive_gains(B_s=[0.0, -3.6764], n_commands=1, Q=[2.0, 1.0], Gamma=[100, 100, 100, 1])
    >>> g.n, g.m, g.p, g.Theta0.tolist()               # omega = [alpha, q, delta_c, 1]
    (2, 1, 4, [[0.0, 0.0, 0.0, 0.0]])
    """
    B_arr = np.array(B_s, dtype=float)
    if B_arr.ndim == 1:
        B_arr = B_arr.reshape(-1, 1)
    B_arr = as_matrix("B_s", B_arr, (None, None))
    n, m = B_arr.shape
    if n_commands < 1:
        raise ModelError("n_commands must be >= 1 (the regressor holds at least one command)")
    p = n + n_commands + 1
    Q_arr = as_gain("Q", Q, n)
    mask = np.ones(p, bool) if adapted is None else np.asarray(adapted, bool)
    if mask.shape != (p,) or not mask.any():
        raise ModelError(f"adapted must give {p} booleans (omega = [x; r; 1]) with at least one true")
    Gw = np.array(1.0 if Gamma is None else Gamma, dtype=float)
    if Gw.ndim == 1 and Gw.size == p:
        Gw = np.diag(Gw)
    if Gw.ndim == 2 and Gw.shape == (p, p):
        Gw[~mask, :] = 0.0
        Gw[:, ~mask] = 0.0
        Gw = Gw[np.ix_(mask, mask)]
    k = np.flatnonzero(mask)
    Gw_full = np.zeros((p, p))
    Gw_full[np.ix_(k, k)] = as_gain("Gamma" if mask.all() else "Gamma (on the adapted entries)", Gw, k.size)
    Gu = as_gain("Gamma_u", np.ones(m) if Gamma_u is None else Gamma_u, m)
    Gl = as_gain("Gamma_lambda", np.ones(m) if Gamma_lambda is None else Gamma_lambda, m)
    Th0 = np.zeros((m, p)) if Theta0 is None else np.array(Theta0, dtype=float)
    if Th0.ndim == 1 and m == 1:
        Th0 = Th0.reshape(1, -1)
    Th0 = as_matrix("Theta0", Th0, (m, p))
    lh0 = as_vector("lambda_hat0", lambda_hat0, m)
    mod = modification or Modification()
    if mod.kind == "projection":
        _check_projection(mod, Gu, Th0, mask, lh0, prefix)
    return AdaptiveGains(
        Q=Q_arr,
        Gamma_u=Gu,
        Gamma_omega=Gw_full,
        Gamma_lambda=Gl,
        B_s=B_arr,
        Theta0=Th0,
        lambda_hat0=lh0,
        tsh=bool(tsh),
        adapt_lambda=bool(tsh if adapt_lambda is None else adapt_lambda),
        adaptive=bool(adaptive),
        adapted=mask,
        modification=mod,
    )


def _check_projection(mod: Modification, Gamma_u: Array, Theta0: Array, mask: Array, lambda_hat0: Array,
                      prefix: str) -> None:  # fmt: skip
    """The projection needs rows that adapt independently (``Gamma_u`` diagonal) and a start inside
    its bounds: ``||Theta0 row i|| <= theta_max_i`` (adapted entries), ``||lambda_hat0|| <= lambda_max``."""
    if np.count_nonzero(Gamma_u - np.diag(np.diag(Gamma_u))):
        raise ModelError(f"'{prefix}modification' = 'projection' bounds each row of Theta and needs a diagonal "
                         "Gamma_u (rows that adapt independently); give Gamma_u as one value per input")  # fmt: skip
    norms = np.linalg.norm(Theta0[:, mask], axis=1)
    for i in np.flatnonzero(norms > mod.theta_max):
        raise ModelError(f"'{prefix}theta_max' = {mod.theta_max[i]:g} is below the norm of the initial gains "
                         f"(row {i} of Theta0: {norms[i]:.4g}); the projection keeps ||Theta row|| <= theta_max "
                         "from the start: give a larger theta_max")  # fmt: skip
    if np.linalg.norm(lambda_hat0) > mod.lambda_max:
        raise ModelError(f"'{prefix}lambda_max' = {mod.lambda_max:g} is below the norm of lambda_hat0 "
                         f"({np.linalg.norm(lambda_hat0):.4g}): give a larger lambda_max")  # fmt: skip
