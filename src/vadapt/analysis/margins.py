"""Stability margins of the adaptive loop, predicted from its linearisation about the RLAS operating point.

Near its asymptote at a constant command ``r_c`` the adaptive loop is linear (Theorem 2.2, the
RLAS (2.15)). Perturb the plant state about ``x_mc = -A_m^{-1} B_m r_c`` (``x = x_mc + xi``; the
reference model sits at ``x_mc``, so ``e = xi``) and the gains about
``Theta_eq = Theta* + Theta_c`` (``Theta = Theta_eq + Theta_a``, ``Theta_c omega_mc = 0``). With
``omega = omega_mc + [xi; 0; 0]`` the whole actuator command of (2.4), nominal plus adaptive,
``u = K_x x + K_r r + Theta omega``, moves to first order by::

    du      = (K_x + Theta_x,eq) xi + delta_a,       Theta_x,eq = Theta*_x + theta_xc
    delta_a = Theta_a omega_mc,   delta_a' = -gamma Gamma_u B_s^T P xi    (gamma = omega_mc^T Gamma_omega omega_mc)

and the failed plant by ``xi' = A xi + B Lambda du_p`` (``du_p``: what reaches the plant input).
Broken at the plant input, the controller is ``du = C(s) xi`` and the plant ``xi = G(s) du_p``::

    G(s) = (sI - A)^-1 B Lambda,      C(s) = (K_x + Theta_x,eq) - (gamma / s) Gamma_u B_s^T P

(With sigma-modification the asymptote and ``C(s)`` are those of
:func:`~vadapt.analysis.rlas.leakage_las`: the integrator becomes a set of lags; e-modification
and the dead zone have no linearisation there and are refused; a projection whose operating point
lies inside its inner ball leaves the loop unchanged, docs/modifications.md.)

The loop closes with ``du_p = du`` (positive feedback), so in python-control's convention
(negative unity feedback, ``1 + L = 0``) the loop transfer at the plant input is
``L(s) = -C(s) G(s)`` (m x m). Closed without delay, its state ``[xi; delta_a]`` obeys exactly
the RLAS (2.15): ``A + B Lambda (K_x + Theta*_x) = A_m`` (the matching condition) turns
``A + B Lambda (K_x + Theta_x,eq)`` into ``A_m + B Lambda theta_xc``. The nominal loop alone is
``L_nom(s) = -K_x G(s)`` on the same failed plant.

For m = 1, ``Gamma_u = 1``, ``B_s = b``: ``C(s) = (k_x + theta_x,eq) - (gamma / s) b^T P``, the
single-input short period of chapter 3. For m inputs (chapter 5, the transport) ``C(s)`` is the
same formula with matrices; ``L`` is m x m and the margins are (i) loop at a time: channel ``i``
broken, the other m - 1 closed, a SISO loop for ``control.stability_margins``, and (ii) all
channels at once: ``control.disk_margins`` (balanced disk, skew 0), which for m > 1 needs
slycot (its ``ab13md`` bound of the structured singular value). With ``rank(B Lambda) < m`` the
RLAS's zero eigenvalues are the directions of ``delta_a`` that do not reach the plant; they are
neither controllable nor observable in ``L`` and python-control's ``minreal`` removes them.

TSH ((4.18)): ``e_Delta' = A_m e_Delta + B_s diag(lambda_hat) Delta_u`` with ``Delta_u =
sat(u_c) - u_c``. At an operating point inside the limits the Jacobian of ``sat`` is the
identity, so ``Delta_u = 0`` to first order, ``e_Delta`` stays 0 and ``lambda_hat_dot =
Gamma_lambda diag(Delta_u) s`` is of second order: the linearised TSH loop is the loop above.
An operating point on a limit has no linearisation of this kind (it is refused).

The time-delay margin: with an input delay ``tau`` the characteristic equation is
``det(I + L(s) e^{-s tau}) = 0``; at a gain crossover ``w_c`` of a SISO loop with phase margin
``PM`` a pair reaches the imaginary axis at ``s = +/- j w_c`` when ``w_c tau = PM`` (mod 2 pi),
so ``tau = (PM mod 360 deg) / w_c``, the smallest over the crossovers python-control finds.
python-control has no delay-margin function; this is that formula applied to its crossovers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from vadapt.errors import ModelError
from vadapt.models.validation import Array
from vadapt.sim.case import FailureCase

#: What ``vadapt margins`` says in place of simulated margins.
SIMULATED_NOTE = ("simulated margins (an input delay line in the simulator) are not implemented yet; every "
                  "margin here is predicted from the linearised loop (docs/margins.md)")  # fmt: skip
#: Relative tolerance on the real part of a closed-loop pole called "on the imaginary axis".
STABILITY_TOL = 1e-9


@dataclass(frozen=True)
class Crossover:
    """One gain crossover of one loop: its frequency (rad/s), phase margin (deg), delay margin (s)."""

    channel: str
    frequency_rad_s: float
    phase_margin_deg: float
    delay_margin_s: float

    def as_dict(self) -> dict:
        """JSON-ready."""
        return {"channel": self.channel, "frequency_rad_s": self.frequency_rad_s,
                "phase_margin_deg": self.phase_margin_deg, "delay_margin_s": self.delay_margin_s}  # fmt: skip


@dataclass(frozen=True)
class LoopMargins:
    """Margins of one loop broken at the plant input (module docstring).

    Attributes
    ----------
    name : str
        ``"adaptive"`` or ``"nominal"``.
    stable : bool
        Whether the undelayed closed loop is asymptotically stable (poles in the open left half
        plane, zero poles that do not reach the loop removed). Without it no margin is defined
        and every margin below is ``None``.
    poles : numpy.ndarray
        Poles of the undelayed closed loop (1/s), slowest first.
    phase_margin_deg : float or None
        The smallest phase margin (deg) over every gain crossover (and channel).
    crossover_rad_s : float or None
        The gain-crossover frequency of that phase margin (rad/s).
    gain_margin_db : float or None
        python-control's gain margin nearest 0 dB (dB; negative: a gain reduction destabilises).
    gain_margin_range_db : tuple of float or None
        The loop gain may be scaled within ``(lower, upper)`` dB (``None``: unbounded side).
    phase_crossover_rad_s : float or None
        Frequency of ``gain_margin_db`` (rad/s).
    delay_margin_s : float or None
        The smallest time-delay margin over the crossovers (s; ``inf``: no crossover).
    crossovers : tuple of Crossover
        Every gain crossover, per channel for several inputs (loop at a time).
    disk : dict or None
        For several inputs, ``control.disk_margins`` at all inputs at once: ``alpha`` (-),
        ``gain_margin_db``, ``phase_margin_deg``, ``frequency_rad_s`` of the worst frequency.
    """

    name: str
    stable: bool
    poles: Array
    phase_margin_deg: float | None = None
    crossover_rad_s: float | None = None
    gain_margin_db: float | None = None
    gain_margin_range_db: tuple[float | None, float | None] | None = None
    phase_crossover_rad_s: float | None = None
    delay_margin_s: float | None = None
    crossovers: tuple[Crossover, ...] = ()
    disk: dict | None = None

    def as_dict(self) -> dict:
        """JSON-ready (``inf`` as ``None``; ``delay_margin_s`` ``None`` also means: no crossover)."""

        def num(v):
            return None if v is None or not np.isfinite(v) else float(v)

        return {
            "stable": self.stable,
            "closed_loop_poles": [[float(p.real), float(p.imag)] for p in self.poles],
            "crossover_rad_s": num(self.crossover_rad_s),
            "phase_margin_deg": num(self.phase_margin_deg),
            "gain_margin_db": num(self.gain_margin_db),
            "gain_margin_range_db": None if self.gain_margin_range_db is None
            else [num(v) for v in self.gain_margin_range_db],
            "phase_crossover_rad_s": num(self.phase_crossover_rad_s),
            "delay_margin_s": num(self.delay_margin_s),
            "crossovers": [c.as_dict() for c in self.crossovers],
            "disk_margin": self.disk,
        }  # fmt: skip


@dataclass(frozen=True)
class Margins:
    """Predicted margins of the adaptive loop and of the nominal loop alone, at one operating point.

    ``r_c`` (command units), ``theta_xc`` (m x n, gain units) and ``gamma`` (-) say where the loop
    was linearised; ``loop`` and ``nominal_loop`` are the python-control loop transfers ``L``.
    """

    adaptive: LoopMargins
    nominal: LoopMargins
    r_c: Array
    theta_xc: Array
    gamma: float
    loop: object = field(repr=False)
    nominal_loop: object = field(repr=False)

    def as_dict(self) -> dict:
        """JSON-ready: the adaptive loop's margins at the top level, ``nominal`` beside them."""
        out = self.adaptive.as_dict()
        out["nominal"] = self.nominal.as_dict()
        return {"delta_c": self.r_c.tolist(), "theta_xc": self.theta_xc.ravel().tolist(), "gamma": self.gamma,
                **out}  # fmt: skip


def operating_input(case: FailureCase, r_c: Array) -> Array:
    """The actuator command on the asymptote, ``u_eq = K_x x_mc + K_r r_c + Theta* omega_mc`` (input units)."""
    law = case.loop.law
    n = law.n
    w = case.omega_mc(r_c)
    return law.nominal.K_x @ w[:n] + law.nominal.K_r @ np.atleast_1d(r_c) + case.theta_star @ w


def _check_unsaturated(case: FailureCase, r_c: Array) -> None:
    sat = case.loop.law.saturation
    if sat.rate_limited:
        raise ModelError("margins are predicted for magnitude limits only; the scenario's actuators are rate "
                         "limited (their relay has no linearisation): remove saturation.rate_max")  # fmt: skip
    u = operating_input(case, r_c)
    names = case.loop.plant.input_names
    if sat.kind == "rectangular":
        for i in np.flatnonzero((u <= sat.u_min) | (u >= sat.u_max)):
            raise ModelError(f"the operating point at delta_c = {r_c.tolist()} saturates input {names[i]} "
                             f"(u = {u[i]:.4g}, limits [{sat.u_min[i]:.4g}, {sat.u_max[i]:.4g}]): choose a "
                             "smaller command; margins are linear and need the limits inactive")  # fmt: skip
    elif sat.kind == "elliptical" and float(np.sum((u / sat.u_max) ** 2)) >= 1.0:
        raise ModelError(f"the operating point at delta_c = {r_c.tolist()} lies on the elliptical limit: choose a "
                         "smaller command; margins are linear and need the limits inactive")  # fmt: skip


def _check_modification(case: FailureCase, r_c: Array, theta_xc: Array) -> None:
    """Which modified laws have the linearisation used here (docs/modifications.md)."""
    g = case.loop.law.gains
    mod, n = g.modification, case.loop.law.n
    if mod.kind == "e":
        raise ModelError("e-modification's leak mu ||e_u|| is not differentiable on the asymptote (e = 0): its "
                         "loop has no linearisation there; predict the margins of the scenario without it")  # fmt: skip
    if mod.kind == "dead_zone":
        raise ModelError("on the asymptote the error lies inside the dead zone and adaptation stops: the loop is "
                         "the fixed-gain loop at the frozen gains; predict margins without the dead zone")  # fmt: skip
    if mod.kind == "projection":
        theta = case.theta_star.copy()
        theta[:, :n] += theta_xc
        norms = np.linalg.norm(theta[:, g.adapted], axis=1)
        inner = mod.theta_max / np.sqrt(1.0 + mod.tolerance)
        for i in np.flatnonzero(norms >= inner):
            raise ModelError(f"the operating point's gains (row {i}: ||Theta* + theta_c|| = {norms[i]:.4g}) lie in "
                             f"the projection's band (inner radius {inner[i]:.4g}), where the operator acts: no "
                             "linearisation of the unmodified law applies; give a larger theta_max")  # fmt: skip


def loop_transfer(case: FailureCase, r_c: float | Sequence[float], theta_xc: Array | None = None, *,
                  adaptive: bool = True):  # fmt: skip
    """The loop transfer ``L(s) = -C(s) G(s)`` at the plant input (module docstring), m x m.

    Parameters
    ----------
    case : FailureCase
        The loop under its failures; ``G`` is the final plant's.
    r_c : float or sequence of float
        The constant command of the operating point (command units).
    theta_xc : array_like, optional
        The limit of the state-feedback gain error (m x n, gain units; default 0).
    adaptive : bool, default True
        False: the nominal loop alone, ``L = -K_x G``.

    Returns
    -------
    control.StateSpace
        Inputs ``du_p_<input>`` (at the plant), outputs ``du_<input>`` (the controller's, sign
        reversed); states ``xi_<state>`` and, adaptive, ``delta_a_<input>``.
    """
    import control as ct

    law, plant = case.loop.law, case.final_plant
    n, m = law.n, law.m
    r = np.atleast_1d(np.asarray(r_c, dtype=float))
    states = [f"xi_{s}" for s in case.loop.plant.state_names]
    inputs = case.loop.plant.input_names
    G = ct.ss(plant.A, plant.B * plant.Lambda, np.eye(n), np.zeros((n, m)), states=states,
              inputs=[f"du_p_{u}" for u in inputs], outputs=states)  # fmt: skip
    if adaptive and law.gains.modification.kind == "sigma":  # the leak's own asymptote (docs/modifications.md)
        from vadapt.analysis.rlas import leakage_las

        A_c, B_c, C_c, D_c = leakage_las(case, r).controller
        C = ct.ss(A_c, B_c, C_c, D_c, states=[f"theta_a_{k}" for k in range(A_c.shape[0])])
    elif adaptive:
        th = np.zeros((m, n)) if theta_xc is None else np.asarray(theta_xc, dtype=float).reshape(m, n)
        w = case.omega_mc(r)
        gamma = float(w @ law.gains.Gamma_omega @ w)
        K_eq = law.nominal.K_x + case.theta_star[:, :n] + th
        C = ct.ss(np.zeros((m, m)), -gamma * law.gains.Gamma_u @ law.BsTP, np.eye(m), K_eq,
                  states=[f"delta_a_{u}" for u in inputs])  # fmt: skip
    else:
        C = ct.ss([], [], [], law.nominal.K_x)
    L = -ct.series(G, C)
    L.output_labels = [f"du_{u}" for u in inputs]
    L.input_labels = [f"du_p_{u}" for u in inputs]
    return L


def _channel_loop(L, i: int):
    """Loop at a time: channel ``i`` broken, the others closed (``u_j = -y_j``, j != i)."""
    import control as ct

    m = L.ninputs
    if m == 1:
        return L
    others = np.eye(m)
    others[i, i] = 0.0
    T = ct.feedback(L, others)
    return ct.ss(T.A, T.B[:, [i]], T.C[[i], :], T.D[[i], [i]])


def _grid(poles: Array) -> Array:
    mags = np.abs(poles)
    mags = mags[mags > 1e-9]
    lo, hi = (mags.min(), mags.max()) if mags.size else (1.0, 1.0)
    return np.logspace(np.log10(lo) - 3, np.log10(hi) + 3, 400)


def loop_margins(L, name: str) -> LoopMargins:
    """Gain, phase, delay (and, for m > 1, disk) margins of the loop transfer ``L`` (negative feedback).

    Parameters
    ----------
    L : control.StateSpace
        The loop transfer at the plant input (:func:`loop_transfer`), m x m.
    name : str
        A label (``"adaptive"``, ``"nominal"``).

    Returns
    -------
    LoopMargins
        ``control.stability_margins`` on each channel's loop (loop at a time), the delay margin
        of each gain crossover, and ``control.disk_margins`` at all inputs for m > 1.
    """
    import control as ct

    m = L.ninputs
    Lmin = ct.minreal(L, verbose=False) if m > 1 else L
    cl = ct.feedback(Lmin, np.eye(m))
    poles = np.asarray(cl.poles(), dtype=complex)
    poles = poles[np.argsort(np.abs(poles))]
    scale = max(1.0, float(np.abs(poles).max(initial=0.0)))
    stable = bool(np.all(poles.real < -STABILITY_TOL * scale))
    if not stable:
        return LoopMargins(name, False, poles)
    labels = [s.removeprefix("du_") for s in L.output_labels]
    crossings, gains = [], []
    for i in range(m):
        gm, pm, _, wpc, wgc, _ = ct.stability_margins(_channel_loop(Lmin, i), returnall=True)
        for p, w in zip(np.atleast_1d(pm), np.atleast_1d(wgc), strict=True):
            crossings.append(Crossover(labels[i], float(w), float(p), float(np.deg2rad(np.remainder(p, 360.0)) / w)))
        for g, w in zip(np.atleast_1d(gm), np.atleast_1d(wpc), strict=True):
            if np.isfinite(g) and g > 0:
                gains.append((float(20 * np.log10(g)), float(w)))
    out = {"crossovers": tuple(crossings), "delay_margin_s": np.inf}
    if crossings:
        pm_row = min(crossings, key=lambda c: abs(c.phase_margin_deg))
        out |= {"phase_margin_deg": pm_row.phase_margin_deg, "crossover_rad_s": pm_row.frequency_rad_s,
                "delay_margin_s": min(c.delay_margin_s for c in crossings)}  # fmt: skip
    if gains:
        db, wpc = min(gains, key=lambda g: abs(g[0]))
        lower = max((g for g, _ in gains if g < 0), default=None)
        upper = min((g for g, _ in gains if g > 0), default=None)
        out |= {"gain_margin_db": db, "phase_crossover_rad_s": wpc, "gain_margin_range_db": (lower, upper)}
    else:
        out |= {"gain_margin_db": np.inf, "gain_margin_range_db": (None, None)}
    if m > 1:
        omega = _grid(poles)
        dm, dgm, dpm = ct.disk_margins(Lmin, omega, skew=0.0, returnall=True)
        k = int(np.argmin(dm))
        out["disk"] = {"alpha": float(dm[k]), "gain_margin_db": float(dgm[k]), "phase_margin_deg": float(dpm[k]),
                       "frequency_rad_s": float(omega[k]), "skew": 0.0}  # fmt: skip
    return LoopMargins(name, True, poles, **out)


def predicted_margins(case: FailureCase, r_c: float | Sequence[float], theta_xc: Array | None = None) -> Margins:
    """Predicted stability margins of the adaptive loop at the plant input, and of the nominal loop alone.

    The loop is linearised about the RLAS operating point of the constant command ``r_c``
    (``x = x_mc``, ``Theta = Theta* + theta_xc``; closed without delay it is the RLAS (2.15)) and
    broken at the plant input, the whole actuator command (module docstring).

    Parameters
    ----------
    case : FailureCase
        The adaptive loop under its failures (the final plant is analysed).
    r_c : float or sequence of float
        The constant command, one value per command (command units).
    theta_xc : array_like, optional
        The limit of the state-feedback gain error (m x n, gain units; default 0), for example
        :func:`~vadapt.analysis.rlas.estimate_theta_xc`'s.

    Returns
    -------
    Margins
        ``adaptive`` and ``nominal`` :class:`LoopMargins`; ``as_dict()`` for JSON.

    Raises
    ------
    ModelError
        When the law does not adapt, ``theta_xc`` has the wrong shape, or the operating point
        saturates an input; :class:`~vadapt.errors.MatchingError` without ideal gains.

    Examples
    --------
    >>> import vadapt as va
    >>> sc = va.load_scenario(va.example("short_period_severe"))
    >>> mg = va.predicted_margins(sc.case, 0.1, theta_xc=[[-2.262, 0.0829]])
    >>> round(mg.adaptive.delay_margin_s, 3), round(mg.adaptive.phase_margin_deg, 1)
    (0.444, 64.2)
    >>> mg.nominal.stable                  # the LQ loop alone does not survive the failure
    False
    """
    law = case.loop.law
    if not law.gains.adaptive:
        raise ModelError("the scenario's controller does not adapt (Gamma = 0): its margins are the nominal "
                         "loop's; give an [adaptive] controller")  # fmt: skip
    r = np.atleast_1d(np.asarray(r_c, dtype=float))
    if r.shape != (law.l,) or not np.all(np.isfinite(r)):
        raise ModelError(f"delta_c needs {law.l} finite values (one per command), got {r.tolist()}")
    th = np.zeros((law.m, law.n)) if theta_xc is None else np.asarray(theta_xc, dtype=float)
    if th.size != law.m * law.n or not np.all(np.isfinite(th)):
        raise ModelError(f"theta_xc needs {law.m * law.n} finite values (m x n = {law.m} x {law.n}), "
                         f"got {th.size}")  # fmt: skip
    th = th.reshape(law.m, law.n)
    _check_unsaturated(case, r)
    _check_modification(case, r, th)
    if law.gains.modification.kind == "sigma":  # the leak fixes the asymptote: theta_c is its gain error
        from vadapt.analysis.rlas import leakage_las

        th = leakage_las(case, r).theta_eq[:, : law.n] - case.theta_star[:, : law.n]
    L = loop_transfer(case, r, th)
    L_nom = loop_transfer(case, r, adaptive=False)
    w = case.omega_mc(r)
    gamma = float(w @ law.gains.Gamma_omega @ w)
    return Margins(loop_margins(L, "adaptive"), loop_margins(L_nom, "nominal"), r, th, gamma, L, L_nom)
