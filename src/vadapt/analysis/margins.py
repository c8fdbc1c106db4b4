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

Which actuator commands the asymptote has: ``e = 0`` and ``x' = 0`` need only ``B Lambda Theta~
omega_mc = 0`` (``Theta~ = Theta - Theta*``), so ``u_eq = u* + nu`` with ``u* = K_x x_mc + K_r r_c +
Theta* omega_mc`` and ``nu`` in the null space of ``B Lambda``. With ``rank(B Lambda) = m`` (every
input reaches the plant independently) ``nu = 0`` and ``Theta*`` alone fixes ``u_eq``. Otherwise
(redundant actuators, a locked or dead one) the ideal gains are not unique, ``nu`` is whatever the
adaptive law integrated along the transient, and the saturation check needs the gains the loop
converged to (``theta_eq``, for example the end of a simulation of the constant command:
:func:`free_inputs` names the inputs concerned). Without them only the other inputs are checked,
and the result says which were not (``saturation_note``). The linearised loop itself is the same
on every point of that family: ``B Lambda nu = 0``.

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
from scipy.linalg import null_space

from vadapt.control.commands import Constant
from vadapt.errors import ModelError, VadaptError
from vadapt.models.validation import Array
from vadapt.sim.case import FailureCase
from vadapt.sim.closed_loop import ClosedLoop
from vadapt.sim.simulate import simulate

#: What ``vadapt margins`` says in place of simulated margins for a scenario the batched simulator does not run.
SIMULATED_NOTE = ("simulated margins run in the batched simulator (linear and transport plants); this scenario "
                  "runs elsewhere, so its margins here are predicted only (docs/margins.md)")  # fmt: skip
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
    delay_margin_all_inputs_s : float or None
        The same delay at every input at once (s; :func:`uniform_delay_margin`): what the
        simulator's input delay tests. Equal to ``delay_margin_s`` for one input; at most it
        for several (the loop-at-a-time margin keeps the other channels undelayed).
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
    delay_margin_all_inputs_s: float | None = None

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
            "delay_margin_all_inputs_s": num(self.delay_margin_all_inputs_s),
        }  # fmt: skip


@dataclass(frozen=True)
class Margins:
    """Predicted margins of the adaptive loop and of the nominal loop alone, at one operating point.

    ``r_c`` (command units), ``theta_xc`` (m x n, gain units) and ``gamma`` (-) say where the loop
    was linearised; ``loop`` and ``nominal_loop`` are the python-control loop transfers ``L``.
    ``operating_input`` is the actuator command on that asymptote (input units) whose limits were
    checked, ``theta_eq`` the converged gains it came from (``None``: ``Theta*``), and
    ``saturation_note`` says which inputs could not be checked and why (``""``: all were);
    ``unchecked_inputs`` are their indices: their entries of ``operating_input`` are ``Theta*``'s
    minimum-norm command, not the asymptote's (the transient sets it), so :meth:`as_dict` writes
    them as ``None``.
    """

    adaptive: LoopMargins
    nominal: LoopMargins
    r_c: Array
    theta_xc: Array
    gamma: float
    loop: object = field(repr=False)
    nominal_loop: object = field(repr=False)
    operating_input: Array = field(default_factory=lambda: np.zeros(0))
    theta_eq: Array | None = None
    saturation_note: str = ""
    unchecked_inputs: tuple[int, ...] = ()

    def as_dict(self) -> dict:
        """JSON-ready: the adaptive loop's margins at the top level, ``nominal`` beside them; the
        operating input's unchecked entries (``unchecked_inputs``) as ``None``."""
        out = self.adaptive.as_dict()
        out["nominal"] = self.nominal.as_dict()
        extra = {
            "operating_input": [
                None if i in self.unchecked_inputs else v for i, v in enumerate(self.operating_input.tolist())
            ],
            "saturation_check": self.saturation_note or "every input's limits checked at the operating input",
        }
        return {"delta_c": self.r_c.tolist(), "theta_xc": self.theta_xc.ravel().tolist(), "gamma": self.gamma,
                **out, **extra}  # fmt: skip


#: A row of the orthonormal null-space basis of ``B Lambda`` longer than this makes its input free.
NULL_TOL = 1e-9


def free_inputs(case: FailureCase) -> tuple[int, ...]:
    """The inputs whose command on the asymptote the matching conditions do not fix (0-based).

    ``u_eq = u* + nu`` with ``nu`` in the null space of the final plant's ``B Lambda`` (module
    docstring): input ``i`` is free where that null space has a component along it (a row of its
    orthonormal basis longer than :data:`NULL_TOL`). None is with ``rank(B Lambda) = m``.
    """
    p = case.final_plant
    basis = null_space(p.B * p.Lambda)
    return tuple(int(i) for i in np.flatnonzero(np.linalg.norm(basis, axis=1) > NULL_TOL))


def converged_gains(case: FailureCase, r_c: float | Sequence[float], *, dt: float) -> tuple[Array | None, str]:
    """The gains the loop converges to under the constant command ``r_c``, for the saturation check.

    Only needed where the matching conditions leave inputs free (:func:`free_inputs`) and no leak
    fixes the asymptote (sigma-modification): there they are the gains at the end of the fig 2-1
    run (:func:`~vadapt.analysis.rlas.estimate_theta_xc`'s ``theta_end``, m x p, gain units), the
    simulation of ``r_c`` under the case's failures repeated with longer horizons until its
    ``theta_xc`` settles. The asymptote's command depends on them through ``nu`` only, not on the
    ``theta_xc`` a margin is linearised with (module docstring), so they serve any ``theta_xc``.
    This is :func:`converged_gains_batch` of one case.

    Returns
    -------
    theta_eq : ndarray or None
        The converged gains; ``None`` where none are needed or the iteration did not converge.
    why : str
        Where ``theta_eq`` is ``None`` although needed, why (one sentence); else ``""``.

    Raises
    ------
    VadaptError
        What the simulator refuses (a step outside the solver's stability region, a limit).
    """
    (out,) = converged_gains_batch([case], [r_c], dt=dt)
    if isinstance(out, VadaptError):
        raise out
    return out


def converged_gains_batch(cases: Sequence[FailureCase], r_c: Sequence[float | Sequence[float]], *,
                          dt: float | Sequence[float]) -> list[tuple[Array | None, str] | VadaptError]:  # fmt: skip
    """:func:`converged_gains` of several cases, the fig 2-1 runs of those that need them in one
    :func:`~vadapt.analysis.rlas.estimate_theta_xc_batch` (without the mode sensitivities); per
    case, in order, ``(theta_eq, why)`` or the error that :func:`converged_gains` raises for it."""
    from vadapt.analysis.rlas import estimate_theta_xc_batch

    steps = np.broadcast_to(np.asarray(dt, dtype=float), (len(cases),)).tolist()
    out: list[tuple[Array | None, str] | VadaptError] = [(None, "")] * len(cases)
    need = [i for i, c in enumerate(cases) if free_inputs(c) and c.loop.law.gains.modification.kind != "sigma"]
    ests = estimate_theta_xc_batch([cases[i] for i in need], [r_c[i] for i in need], dt=[steps[i] for i in need],
                                   sensitivity=False)  # fmt: skip
    for i, est in zip(need, ests, strict=True):
        if isinstance(est, VadaptError):
            out[i] = est
        elif not est.converged:
            out[i] = (None, f"the fig 2-1 run that gives the converged gains did not converge ({est.reason})")
        else:
            out[i] = (est.theta_end, "")
    return out


def operating_input(case: FailureCase, r_c: Array, theta_eq: Array | None = None) -> Array:
    """The actuator command on the asymptote of the constant command ``r_c`` (input units).

    Without ``theta_eq``, ``u* = K_x x_mc + K_r r_c + Theta* omega_mc``: the asymptote's command when
    ``rank(B Lambda) = m``, and the minimum-norm one otherwise. With ``theta_eq`` (m x p, the gains
    the loop converged to, e.g. at the end of a simulation of ``r_c``), ``u* + nu`` with ``nu`` the
    projection of ``K_x x_mc + K_r r_c + theta_eq omega_mc - u*`` on the null space of ``B Lambda``
    (the part of an unsettled run that still reaches the plant dropped; module docstring).
    """
    law = case.loop.law
    n = law.n
    w = case.omega_mc(r_c)
    fixed = law.nominal.K_x @ w[:n] + law.nominal.K_r @ np.atleast_1d(r_c)
    u_star = fixed + case.theta_star @ w
    if theta_eq is None:
        return u_star
    p = case.final_plant
    basis = null_space(p.B * p.Lambda)
    th = np.asarray(theta_eq, dtype=float).reshape(law.m, law.p)
    return u_star + basis @ (basis.T @ (fixed + th @ w - u_star))


def _check_unsaturated(
    case: FailureCase, r_c: Array, theta_eq: Array | None = None
) -> tuple[Array, str, tuple[int, ...]]:
    """The operating input (:func:`operating_input`) after checking it inside the limits (a one-line
    :class:`ModelError` when not), a note naming the inputs that could not be checked (free
    inputs without ``theta_eq``; ``""`` when every one was) and their indices."""
    law = case.loop.law
    sat = law.saturation
    if sat.rate_limited:
        raise ModelError("margins are predicted for magnitude limits only; the scenario's actuators are rate "
                         "limited (their relay has no linearisation): remove saturation.rate_max")  # fmt: skip
    names = case.loop.plant.input_names
    if law.gains.modification.kind == "sigma":  # the leak fixes the asymptote, free inputs included
        from vadapt.analysis.rlas import leakage_las

        las = leakage_las(case, r_c)
        w = np.r_[las.x_eq, np.atleast_1d(r_c), 1.0]
        u, free = law.nominal.K_x @ las.x_eq + law.nominal.K_r @ np.atleast_1d(r_c) + las.theta_eq @ w, ()
    else:
        u = operating_input(case, r_c, theta_eq)
        free = free_inputs(case) if theta_eq is None else ()
    note = ""
    if free:
        p = case.final_plant
        rank = int(np.linalg.matrix_rank(p.B * p.Lambda))
        unchecked = "the elliptical limit was" if sat.kind == "elliptical" else "their limits were"  # it couples all
        note = (f"rank(B Lambda) = {rank} < m = {law.m}: the ideal gains are not unique, so the asymptote's command "
                f"of {', '.join(names[i] for i in free)} is set by the transient, not by Theta*, and {unchecked} "
                "not checked; give the converged gains (theta_eq: converged_gains reads them at the end of the "
                "fig 2-1 run of the constant command, as vadapt margins does)")  # fmt: skip
    if sat.kind == "rectangular":
        checked = np.setdiff1d(np.arange(law.m), free)
        for i in checked[(u[checked] <= sat.u_min[checked]) | (u[checked] >= sat.u_max[checked])]:
            raise ModelError(f"the operating point at delta_c = {r_c.tolist()} saturates input {names[i]} "
                             f"(u = {u[i]:.4g}, limits [{sat.u_min[i]:.4g}, {sat.u_max[i]:.4g}]): choose a "
                             "smaller command; margins are linear and need the limits inactive")  # fmt: skip
    elif sat.kind == "elliptical" and not free and float(np.sum((u / sat.u_max) ** 2)) >= 1.0:
        raise ModelError(f"the operating point at delta_c = {r_c.tolist()} lies on the elliptical limit: choose a "
                         "smaller command; margins are linear and need the limits inactive")  # fmt: skip
    return u, note, tuple(int(i) for i in free)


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


#: A pole or a phase-crossover frequency below this fraction of the fastest pole's magnitude (1/s) counts as 0.
ORIGIN_TOL = 1e-9


def _origin_pole(L) -> bool:
    """Whether the SISO loop ``L`` has an open-loop pole at ``s = 0`` (the adaptive law's integrator).

    Then ``|L(j0)|`` is infinite and the phase crossover at ``w = 0`` that
    ``control.stability_margins`` can report from the rounded pole (a "gain margin" near
    ``-300 dB``) is no margin: ``det(I + k L) = 0`` at ``s = 0`` only for ``k = 0``.
    """
    A = np.asarray(L.A, dtype=float)
    if A.size == 0:
        return False
    eig = np.abs(np.linalg.eigvals(A))
    return bool(eig.min() <= ORIGIN_TOL * max(1.0, float(eig.max())))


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
        Li = _channel_loop(Lmin, i)
        gm, pm, _, wpc, wgc, _ = ct.stability_margins(Li, returnall=True)
        for p, w in zip(np.atleast_1d(pm), np.atleast_1d(wgc), strict=True):
            crossings.append(Crossover(labels[i], float(w), float(p), float(np.deg2rad(np.remainder(p, 360.0)) / w)))
        origin = _origin_pole(Li)
        for g, w in zip(np.atleast_1d(gm), np.atleast_1d(wpc), strict=True):
            if np.isfinite(g) and g > 0 and not (origin and w <= ORIGIN_TOL * scale):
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
    out["delay_margin_all_inputs_s"] = out["delay_margin_s"] if m == 1 else uniform_delay_margin(Lmin, _grid(poles))
    if m > 1:
        omega = _grid(poles)
        dm, dgm, dpm = ct.disk_margins(Lmin, omega, skew=0.0, returnall=True)
        k = int(np.argmin(dm))
        out["disk"] = {"alpha": float(dm[k]), "gain_margin_db": float(dgm[k]), "phase_margin_deg": float(dpm[k]),
                       "frequency_rad_s": float(omega[k]), "skew": 0.0}  # fmt: skip
    return LoopMargins(name, True, poles, **out)


def uniform_delay_margin(L, omega: Array) -> float:
    """The smallest delay ``tau`` (s) that, applied to every input of the m x m loop ``L`` at once, puts a
    pole of ``det(I + L(s) e^{-s tau}) = 0`` on the imaginary axis (``inf``: none).

    At ``s = j w`` that needs an eigenvalue ``l`` of ``L(jw)`` on the unit circle, and then
    ``l e^{-j w tau} = -1``: ``tau = (angle(l) + pi mod 2 pi) / w``, the phase margin of that
    eigenvalue over ``w`` (the SISO formula, per characteristic locus). The loci are followed over
    the grid ``omega`` (rad/s): the eigenvalues at each point are matched to those at the previous
    one (the assignment of least total distance), and each interval where a locus's modulus
    passes 1 is refined by bisection to that locus's crossing, for every locus that crosses there.
    So a locus leaving the circle where another enters within one interval is seen (the count of
    eigenvalues outside it does not change there), and every eigenvalue on the circle at a crossing counts (two loci can
    cross at one frequency: ``L = R(phi) / s`` with a rotation ``R`` has ``e^{+/- j phi} / s``,
    margins ``pi/2 -/+ phi``). Loci that swap places within one interval can still be matched
    wrongly: the grid must be fine beside the loci's spacing (:func:`loop_margins` uses 400 points
    over the poles' decades +/- 3).
    """
    from scipy.optimize import linear_sum_assignment

    A, B, C, D = (np.asarray(M, dtype=float) for M in (L.A, L.B, L.C, L.D))
    eye = np.eye(A.shape[0])

    def eig(w: float) -> Array:
        return np.linalg.eigvals(C @ np.linalg.solve(1j * w * eye - A, B) + D)

    lam = [eig(float(w)) for w in omega]
    tracked = [lam[0]]
    for nxt in lam[1:]:  # reorder each point's eigenvalues to follow the previous point's
        _, col = linear_sum_assignment(np.abs(tracked[-1][:, None] - nxt[None, :]))
        tracked.append(nxt[col])
    out = np.abs(np.array(tracked)) > 1.0  # (points, loci): outside the unit circle

    def outside(w: float, near: complex) -> bool:
        """Whether the eigenvalue at ``w`` nearest ``near`` (the locus followed) is outside the circle."""
        e = eig(w)
        return bool(abs(e[np.argmin(np.abs(e - near))]) > 1.0)

    best = np.inf
    for i, k in zip(*np.nonzero(out[1:] != out[:-1]), strict=True):  # locus k crosses in (w_i, w_i+1)
        w0, w1 = float(omega[i]), float(omega[i + 1])
        lo, hi = w0, w1
        for _ in range(60):
            mid = np.sqrt(lo * hi)
            f = np.log(mid / w0) / np.log(w1 / w0)  # followed from the interval's ends
            near = (1 - f) * tracked[i][k] + f * tracked[i + 1][k]
            lo, hi = (mid, hi) if outside(mid, near) == out[i, k] else (lo, mid)
        w = np.sqrt(lo * hi)
        e = eig(w)
        gap = np.abs(np.abs(e) - 1.0)
        on = e[gap <= max(1e-6, float(gap.min()))]  # every eigenvalue on the circle there
        best = min(best, float((np.remainder(np.angle(on) + np.pi, 2 * np.pi) / w).min()))
    return best


def predicted_margins(case: FailureCase, r_c: float | Sequence[float], theta_xc: Array | None = None, *,
                      theta_eq: Array | None = None) -> Margins:  # fmt: skip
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
    theta_eq : array_like, optional
        The gains the loop converged to (m x p, gain units), for example at the end of the fig 2-1
        run: the saturation check's operating input when ``rank(B Lambda) < m`` (module docstring).
        Without them the limits of the :func:`free_inputs` are not checked (``saturation_note``).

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
    u_eq, note, unchecked = _check_unsaturated(case, r, theta_eq)
    _check_modification(case, r, th)
    if law.gains.modification.kind == "sigma":  # the leak fixes the asymptote: theta_c is its gain error
        from vadapt.analysis.rlas import leakage_las

        th = leakage_las(case, r).theta_eq[:, : law.n] - case.theta_star[:, : law.n]
    L = loop_transfer(case, r, th)
    L_nom = loop_transfer(case, r, adaptive=False)
    w = case.omega_mc(r)
    gamma = float(w @ law.gains.Gamma_omega @ w)
    th_eq = None if theta_eq is None else np.asarray(theta_eq, dtype=float).reshape(law.m, law.p)
    return Margins(loop_margins(L, "adaptive"), loop_margins(L_nom, "nominal"), r, th, gamma, L, L_nom, u_eq, th_eq,
                   note, unchecked)  # fmt: skip


# --- simulated time-delay margins: the delay line of the simulator, bisected in batches ---

#: Delays tried per bisection round: one batched run (2 chunks of 8 lanes).
DELAYS_PER_ROUND = 16


@dataclass(frozen=True)
class SimulatedDelayMargin:
    """A time-delay margin found by simulation (:func:`local_delay_margin`, :func:`from_rest_delay_margin`).

    Attributes
    ----------
    margin_s : float
        The largest delay tried (s) that passed the test; the smallest that failed is
        ``margin_s + dt_s`` (the search ends at one step), ``inf`` when every delay up to
        ``searched_to_s`` passed, 0 when the undelayed loop fails already.
    dt_s : float
        The simulation step (s): the delays are whole steps, so this is the resolution.
    searched_to_s : float
        The largest delay tried (s).
    runs : int
        Batched runs (bisection rounds), each over up to :data:`DELAYS_PER_ROUND` delays.
    test : str
        What "passed" means.
    """

    margin_s: float
    dt_s: float
    searched_to_s: float
    runs: int
    test: str

    def as_dict(self) -> dict:
        """JSON-ready (``inf`` as ``None``)."""
        return {"margin_s": float(self.margin_s) if np.isfinite(self.margin_s) else None, "dt_s": self.dt_s,
                "searched_to_s": self.searched_to_s, "runs": self.runs, "test": self.test}  # fmt: skip


def margin_step(dt: float, tau_guess: float | None, resolution: float = 0.005) -> float:
    """The step for a delay search: ``dt`` divided by the smallest whole number that makes it at most
    ``resolution`` times the expected margin ``tau_guess`` (s), so the delays resolve it to that fraction."""
    if tau_guess is None or not np.isfinite(tau_guess) or tau_guess <= 0:
        return float(dt)
    return float(dt) / max(1, int(np.ceil(dt / (resolution * tau_guess))))


def _bisect(passes, dt: float, hi_steps: int, max_steps: int, test: str) -> SimulatedDelayMargin:
    """Largest whole number of steps that ``passes`` (a batched test of delays in s -> bools), assuming
    the passing delays are an interval from 0: rounds of up to :data:`DELAYS_PER_ROUND` delays,
    each round's grid inside the last bracket; the first round doubles its reach until a delay fails."""
    lo, runs = 0, 0
    while True:  # bracket: lo passes (0 is tested in the first round), hi fails
        grid = np.unique(np.linspace(lo, hi_steps, DELAYS_PER_ROUND).round().astype(int))
        ok = np.asarray(passes(grid * dt), dtype=bool)
        runs += 1
        if runs == 1 and not ok[0]:
            return SimulatedDelayMargin(0.0, dt, float(hi_steps * dt), runs, test)
        bad = np.flatnonzero(~ok)
        if bad.size:
            first = int(bad[0])
            lo, hi_steps = int(grid[first - 1]), int(grid[first])
            break
        lo = int(grid[-1])
        if hi_steps >= max_steps:
            return SimulatedDelayMargin(np.inf, dt, float(hi_steps * dt), runs, test)
        hi_steps = min(2 * hi_steps, max_steps)
    while hi_steps - lo > 1:  # the delays strictly inside the bracket
        grid = np.unique(np.linspace(lo, hi_steps, DELAYS_PER_ROUND).round().astype(int))[1:-1]
        ok = np.asarray(passes(grid * dt), dtype=bool)
        runs += 1
        bad = np.flatnonzero(~ok)
        if bad.size == 0:
            lo = int(grid[-1])
            continue
        hi_steps = int(grid[bad[0]])
        lo = int(grid[bad[0] - 1]) if bad[0] > 0 else lo
    return SimulatedDelayMargin(float(lo * dt), dt, float(hi_steps * dt), runs, test)


def equilibrium_state(case: FailureCase, r_c: float | Sequence[float], theta_xc: Array | None = None,
                      theta_eq: Array | None = None) -> Array:  # fmt: skip
    """The closed-loop state on the undelayed asymptote of the constant command ``r_c``: ``x = x_m = x_mc``,
    ``e_Delta = 0``, ``Theta = Theta* + Theta_c`` with ``Theta_c = [theta_xc, 0, -theta_xc x_mc + nu]``
    (so ``Theta_c omega_mc = nu``: 0 without ``theta_eq``, else the null-space part of its operating
    input, :func:`operating_input`), ``lambda_hat`` at its initial value (module docstring). With
    sigma-modification the leak's own equilibrium (:func:`~vadapt.analysis.rlas.leakage_las`:
    ``x = x_eq``, ``Theta = Theta_eq``; ``theta_xc`` and ``theta_eq`` unused)."""
    loop = case.loop
    law, lay = loop.law, loop.layout
    n, m = law.n, law.m
    r = np.atleast_1d(np.asarray(r_c, dtype=float))
    w = case.omega_mc(r)
    y = loop.initial_state()
    y[lay.x_m] = w[:n]
    y[lay.e_delta] = 0.0
    if law.gains.modification.kind == "sigma":
        from vadapt.analysis.rlas import leakage_las

        las = leakage_las(case, r)
        y[lay.x], y[lay.theta] = las.x_eq, las.theta_eq.ravel()
        return y
    th = np.zeros((m, n)) if theta_xc is None else np.asarray(theta_xc, dtype=float).reshape(m, n)
    theta_c = np.zeros((m, law.p))
    theta_c[:, :n] = th
    theta_c[:, -1] = -th @ w[:n]
    if theta_eq is not None:
        theta_c[:, -1] += operating_input(case, r, theta_eq) - operating_input(case, r)
    y[lay.x] = w[:n]
    y[lay.theta] = (case.theta_star + theta_c).ravel()
    return y


def local_delay_margin(case: FailureCase, r_c: float | Sequence[float], theta_xc: Array | None = None, *,
                       dt: float, tau_guess: float | None = None, horizon: float = 60.0,
                       perturbation: float = 1e-4, resolution: float = 0.005,
                       theta_eq: Array | None = None) -> SimulatedDelayMargin:  # fmt: skip
    """The simulated time-delay margin about the asymptote: does the linearisation hold?

    Each run starts on the undelayed asymptote (:func:`equilibrium_state`, plant state ``x_eq``,
    ``x_mc`` without a leak; the delayed input before ``t = tau`` is the operating input, so the
    start is an equilibrium of the delayed loop too) with the plant state moved by ``perturbation``
    (relative to ``|x_eq|``, at least 1e-6 absolute) along every state, at the constant command
    ``r_c``. A delay passes when the perturbation decays: the largest ``||x - x_eq||`` over the
    last third of ``horizon`` (s) is below that over the middle third, or below 1e-6 of the
    initial perturbation (decayed to rounding, where the two are noise).

    Parameters
    ----------
    case, r_c, theta_xc, theta_eq : as :func:`predicted_margins` (the same operating point; with
        ``theta_eq`` the free inputs' commands are its asymptote's, :func:`equilibrium_state`).
    dt : float
        The scenario's step (s); the search step is :func:`margin_step` of it and ``tau_guess``.
    tau_guess : float, optional
        An expected margin (s), for example the predicted one: sets the step (``resolution`` times
        it, :func:`margin_step`) and the first round's reach (2x).
    """
    r = np.atleast_1d(np.asarray(r_c, dtype=float))
    _check_unsaturated(case, r, theta_eq)
    th = None if theta_xc is None else np.asarray(theta_xc, dtype=float).reshape(case.loop.law.m, -1)
    _check_modification(case, r, np.zeros((case.loop.law.m, case.loop.law.n)) if th is None else th)
    loop = ClosedLoop(case.final_plant, case.loop.law)  # every failure in force from t = 0
    law, lay = loop.law, loop.layout
    y0 = equilibrium_state(case, r, theta_xc, theta_eq)
    x_eq = y0[lay.x].copy()
    omega = np.r_[x_eq, r, 1.0]
    u_eq = law.nominal.K_x @ x_eq + law.nominal.K_r @ r + y0[lay.theta].reshape(law.m, law.p) @ omega
    y0[lay.x] = x_eq + max(perturbation * float(np.linalg.norm(x_eq)), 1e-6)
    h = margin_step(dt, tau_guess, resolution)
    every = max(1, round(0.02 / h))  # 50 samples per s are enough for a window's peak
    third = horizon / 3.0

    e0 = float(np.linalg.norm(y0[lay.x] - x_eq))

    def passes(delays: Array) -> Array:
        ds = simulate(loop, Constant(r.tolist()), [], t_final=horizon, dt=h, save_every=every,
                      input_delay=delays, input_hold=u_eq, y0=y0)  # fmt: skip
        e = np.linalg.norm(ds.x.values - x_eq, axis=2)  # the perturbation (x_eq = x_m without a leak)
        t = ds.time.values
        late = np.nanmax(np.where(t >= 2 * third, e, -np.inf), axis=1)
        mid = np.nanmax(np.where((t >= third) & (t < 2 * third), e, -np.inf), axis=1)
        return (ds.diverged.values == 0) & np.isfinite(late) & ((late < mid) | (late < 1e-6 * e0))

    hi = round(2 * tau_guess / h) if tau_guess and np.isfinite(tau_guess) else round(1.0 / h)
    test = (f"perturbation {perturbation:g} x |x_eq| about the asymptote decays: peak ||x - x_eq|| over "
            f"{2 * third:g}-{horizon:g} s below that over {third:g}-{2 * third:g} s")  # fmt: skip
    return _bisect(passes, h, max(hi, 2), round(20.0 / h), test)


def from_rest_delay_margin(sc, *, tau_guess: float | None = None, tail: float = 0.2,
                           resolution: float = 0.005) -> SimulatedDelayMargin:  # fmt: skip
    """The simulated time-delay margin of the scenario as written: from rest, its command, its failures.

    A delay passes when the run stays bounded (no divergence within ``t_final``) and converges: the
    peak ``||x - x_m||`` over the last ``tail`` of the horizon is at most that over the ``tail``
    before it (a residual that grows, an oscillation building up, fails).

    Parameters
    ----------
    sc : Scenario
        A linear scenario (the batched simulator runs it).
    tau_guess, resolution : float, optional
        As :func:`local_delay_margin`'s.
    """
    if not sc.batched:
        raise ModelError(f"{sc.name}: simulated margins run in the batched simulator; this scenario runs on "
                         f"{sc.model}")  # fmt: skip
    h = margin_step(sc.dt, tau_guess, resolution)
    every = max(1, round(0.02 / h))
    T = round(sc.t_final / h) * h
    base = sc.input_path.delay_s

    def passes(delays: Array) -> Array:
        ds = simulate(sc.loop, sc.command, list(sc.failures), t_final=T, dt=h, save_every=every,
                      divergence_bound=sc.divergence_bound, input_delay=np.asarray(delays) + base,
                      input_gain=sc.input_path.gain)  # fmt: skip
        e = np.linalg.norm((ds.x - ds.x_m).values, axis=2)
        t = ds.time.values
        last = np.nanmax(np.where(t >= (1 - tail) * T, e, -np.inf), axis=1)
        before = np.nanmax(np.where((t >= (1 - 2 * tail) * T) & (t < (1 - tail) * T), e, -np.inf), axis=1)
        return (ds.diverged.values == 0) & np.isfinite(last) & (last <= before)

    hi = round(2 * tau_guess / h) if tau_guess and np.isfinite(tau_guess) else round(1.0 / h)
    test = (f"from rest, bounded over {T:g} s (divergence bound {sc.divergence_bound:g}) and converging: peak "
            f"||x - x_m|| over the last {tail:.0%} of the run at most that over the {tail:.0%} before")  # fmt: skip
    return _bisect(passes, h, max(hi, 2), round(min(20.0, T / 2) / h), test)


def simulated_margins(sc, r_c: float | Sequence[float], theta_xc: Array | None, predicted: Margins) -> dict:
    """Both simulated time-delay margins of a scenario, JSON-ready: ``delay_margin_local_s`` (about the
    operating point of ``predicted``, :func:`local_delay_margin`) and ``delay_margin_from_rest_s``
    (:func:`from_rest_delay_margin`), each with its search (``local``, ``from_rest``), and the
    relative gap of the local margin to the predicted one for the same delay at every input
    (``local_vs_predicted``, -; ``delay_margin_all_inputs_s``)."""
    tau = predicted.adaptive.delay_margin_all_inputs_s if predicted.adaptive.stable else None
    loc = local_delay_margin(sc.case, r_c, theta_xc, dt=sc.dt, tau_guess=tau, theta_eq=predicted.theta_eq)
    rest = from_rest_delay_margin(sc, tau_guess=tau)

    def num(v: float) -> float | None:
        return float(v) if np.isfinite(v) else None

    gap = (loc.margin_s - tau) / tau if tau and np.isfinite(tau) and np.isfinite(loc.margin_s) else None
    return {"delay_margin_local_s": num(loc.margin_s), "delay_margin_from_rest_s": num(rest.margin_s),
            "local_vs_predicted": gap, "local": loc.as_dict(), "from_rest": rest.as_dict()}  # fmt: skip
