"""The RLAS (Reduced Linear Asymptotic System), its theta_xc estimate and the verification of 2.6.

For a constant command ``r_c`` (Theorem 2.2), ``omega_mc = [x_mc; r_c; 1]`` and
``gamma = omega_mc^T Gamma_omega omega_mc`` (ERRATA 2), the RLAS (2.15) generalised to m inputs
(``delta_a = Theta_a omega_mc``, derivation in docs/rlas.md) is::

    d/dt [e_a; delta_a] = [[A_m + B Lambda Theta_xc,  B Lambda],
                           [-gamma Gamma_u B_s^T P,   0       ]] [e_a; delta_a]

For m = 1, ``Gamma_u = 1`` this is (2.15)/(3.9)/(3.14). Its nonzero eigenvalues are the LAS's
(2.11) nonzero ones; with ``rank(B Lambda) < m`` it also has ``m - rank`` zero eigenvalues.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import xarray as xr
from scipy.linalg import expm

from vadapt.analysis.modes import Mode, modal_table
from vadapt.control.commands import Constant
from vadapt.errors import ModelError, VadaptError, VerdictError
from vadapt.models.plant import LinearPlant
from vadapt.models.validation import Array
from vadapt.sim.case import FailureCase
from vadapt.sim.closed_loop import ClosedLoop, las_matrix, rlas_matrix
from vadapt.sim.simulate import simulate
from vadapt.strict_json import plain

if TYPE_CHECKING:
    import control
    from matplotlib.figure import Figure


@dataclass(frozen=True)
class RLAS:
    """An RLAS (2.15) for one command level, with its modal table.

    Attributes
    ----------
    matrix : numpy.ndarray
        The RLAS matrix ((n + m) x (n + m)) of the state ``[e_a; delta_a]``.
    gamma : float
        ``omega_mc^T Gamma_omega omega_mc`` (ERRATA 2).
    r_c : numpy.ndarray
        The constant command (command units).
    omega_mc : numpy.ndarray
        ``[x_mc; r_c; 1]``.
    theta_xc : numpy.ndarray
        The limit of the state-feedback gain error (m x n, gain units).
    n : int
        Number of plant states.
    state_names, input_names : tuple of str
        Names of the plant's states and inputs (they label :meth:`to_ss`'s signals).
    """

    matrix: Array
    gamma: float
    r_c: Array
    omega_mc: Array
    theta_xc: Array
    n: int
    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()

    @property
    def eigenvalues(self) -> Array:
        """Eigenvalues, slowest first."""
        eig = np.linalg.eigvals(self.matrix)
        return eig[np.argsort(np.abs(eig))]

    @property
    def modes(self) -> list[Mode]:
        """Modal table (damping, rad/s, s), every zero eigenvalue left out (:attr:`judged_modes` keeps
        those beyond :attr:`structural_zeros`)."""
        return modal_table(self.eigenvalues)

    @property
    def structural_zeros(self) -> int:
        """``m - rank(B Lambda)``: the zero eigenvalues the RLAS has by its structure, ``delta_a`` in
        the null space of ``B Lambda`` (the upper right block of :attr:`matrix`), which no error drives."""
        b_lambda = self.matrix[: self.n, self.n :]
        return b_lambda.shape[1] - int(np.linalg.matrix_rank(b_lambda))

    @property
    def judged_modes(self) -> list[Mode]:
        """Modal table with the :attr:`structural_zeros` left out and any further zero eigenvalue kept
        as a ``zero`` mode (one that does not decay: every spec fails it)."""
        return modal_table(self.eigenvalues, structural_zeros=self.structural_zeros)

    def plot(self, ax=None) -> Figure:
        """The RLAS eigenvalues in the complex plane, each mode labelled (zeta, omega_n or tau).

        Parameters
        ----------
        ax : matplotlib.axes.Axes, optional
            Where to draw (default: a new figure).

        Returns
        -------
        matplotlib.figure.Figure

        Examples
        --------
        >>> import vadapt as va
        >>> sc = va.load_scenario(va.example("short_period_severe"))
        >>> fig = va.rlas(sc.case, 0.1).plot()
        >>> fig.axes[0].get_xlabel(), fig.axes[0].get_ylabel()
        ('real part [1/s]', 'imaginary part [rad/s]')
        """
        from vadapt.sim.trajectory import axes_or_new

        fig, ax = axes_or_new(ax)
        for mode in self.modes:
            lam = mode.eigenvalue
            pts = [lam, lam.conjugate()] if mode.kind == "oscillatory" else [lam]
            ax.plot([z.real for z in pts], [z.imag for z in pts], "x", ms=8, mew=2, label=mode.describe())
        ax.axvline(0.0, color="k", lw=0.6)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlabel("real part [1/s]")
        ax.set_ylabel("imaginary part [rad/s]")
        ax.set_title(f"RLAS (2.15) eigenvalues at r_c = {np.round(self.r_c, 4).tolist()}", fontsize=9)
        ax.legend(fontsize=7)
        return fig

    def to_ss(self) -> control.StateSpace:
        """The RLAS as a python-control system, driven by an input disturbance.

        ::

            d/dt [e_a; delta_a] = M [e_a; delta_a] + [B Lambda; 0] w,    y = [e_a; delta_a]

        ``M`` is :attr:`matrix`; ``w`` (m inputs) adds to ``delta_a`` where it enters the plant, so
        ``control.step_response`` gives the asymptotic error's response to a step disturbance at the
        plant input, ``control.initial_response`` the free response of :meth:`propagate`, and
        ``sys.poles()`` the RLAS eigenvalues (:attr:`modes`).

        Returns
        -------
        control.StateSpace
            States and outputs ``e_<state>``, ``delta_a_<input>``; inputs ``w_<input>``.

        Examples
        --------
        >>> import numpy as np
        >>> import vadapt as va
        >>> sc = va.load_scenario(va.example("short_period_severe"))
        >>> model = va.rlas(sc.case, 0.1)
        >>> sys = model.to_ss()
        >>> sys.nstates, sys.ninputs, sys.noutputs
        (3, 1, 3)
        >>> bool(np.allclose(np.sort_complex(sys.poles()), np.sort_complex(model.eigenvalues)))
        True
        """
        import control

        n, m = self.n, self.matrix.shape[0] - self.n
        states = self.state_names or tuple(f"x{i + 1}" for i in range(n))
        inputs = self.input_names or tuple(f"u{i + 1}" for i in range(m))
        names = [f"e_{s}" for s in states] + [f"delta_a_{u}" for u in inputs]
        B = np.vstack([self.matrix[:n, n:], np.zeros((m, m))])  # B Lambda: the top-right block of M
        return control.ss(self.matrix, B, np.eye(n + m), np.zeros((n + m, m)), states=names, outputs=names,
                          inputs=[f"w_{u}" for u in inputs], name="RLAS")  # fmt: skip

    def propagate(self, e0: Array, delta0: Array, times: Array) -> Array:
        """``e_a(t0 + times)`` from ``e_a(t0) = e0``, ``delta_a(t0) = delta0`` (rows: times)."""
        z0 = np.r_[np.asarray(e0, dtype=float), np.atleast_1d(delta0)]
        dt = np.diff(times, prepend=times[0])
        out = np.empty((times.size, z0.size))
        z = expm(self.matrix * (times[0])) @ z0 if times[0] else z0
        step_cache: dict[float, Array] = {}
        for k, h in enumerate(dt):
            if h:
                key = round(float(h), 12)
                if key not in step_cache:
                    step_cache[key] = expm(self.matrix * h)
                z = step_cache[key] @ z
            out[k] = z
        return out[:, : self.n]


def rlas(
    system: ClosedLoop | FailureCase,
    r_c: float | Sequence[float],
    *,
    plant: LinearPlant | None = None,
    theta_xc: Array | None = None,
) -> RLAS:
    """Build the RLAS (2.15) for a constant command ``r_c`` (command units).

    Parameters
    ----------
    system : ClosedLoop or FailureCase
        A closed loop (the failed ``plant`` defaults to the loop's) or a failure case (``plant``
        defaults to its final plant).
    r_c : float or sequence of float
        The constant command, one value per command (command units).
    plant : LinearPlant, optional
        The failed plant whose ``B Lambda`` enters the error dynamics.
    theta_xc : array_like, optional
        The limit of the state-feedback gain error (m x n, default 0), for example
        :func:`estimate_theta_xc`'s.

    Returns
    -------
    RLAS
        The matrix, ``gamma``, ``omega_mc``, eigenvalues and modal table; ``to_ss()`` makes it a
        python-control system.

    Examples
    --------
    For one state, ``x_dot = -x + u`` following ``x_m_dot = -2 x_m + 2 r`` with ``Q = 2`` (so
    ``P = 1/2``) and ``Gamma = I``, the RLAS is ``[[-2, 1], [-gamma / 2, 0]]`` with
    ``gamma = x_mc^2 + r_c^2 + 1``:

    >>> import numpy as np
    >>> import vadapt as va
    >>> ref = va.ReferenceModel([[-2.0]], [[2.0]])
    >>> law = va.adaptive_law(ref, va.adaptive_gains(B_s=[[1.0]], n_commands=1, Q=2.0))
    >>> model = va.rlas(va.closed_loop(va.linear_plant([[-1.0]], [[1.0]]), law), 1.0)
    >>> model.gamma, model.matrix.tolist()
    (3.0, [[-2.0, 1.0], [-1.5, 0.0]])
    >>> bool(np.allclose(np.sort_complex(model.eigenvalues), np.sort_complex(np.roots([1.0, 2.0, 1.5]))))
    True
    """
    if isinstance(system, FailureCase):
        loop, plant = system.loop, plant or system.final_plant
    else:
        loop = system
    r = np.atleast_1d(np.asarray(r_c, dtype=float))
    matrix, gamma, omega_mc = rlas_matrix(loop, r, plant=plant, theta_xc=theta_xc)
    m, n = loop.law.m, loop.law.n
    th = np.zeros((m, n)) if theta_xc is None else np.asarray(theta_xc, dtype=float).reshape(m, n)
    return RLAS(matrix, gamma, r, omega_mc, th, n, loop.plant.state_names, loop.plant.input_names)


def las_eigenvalues(loop: ClosedLoop, r_c, *, plant=None, theta_xc=None) -> Array:
    """Eigenvalues of the LAS (2.11) (n + m p of them; m (p - 1) are zero)."""
    return np.linalg.eigvals(las_matrix(loop, np.atleast_1d(r_c), plant=plant, theta_xc=theta_xc))


@dataclass
class ThetaXcEstimate:
    """Result of the fig 2-1 iteration: the estimate, its history and the mode sensitivities.

    ``reason`` says, when ``converged`` is false, in one sentence with units what did not converge,
    over which runs, and what to change. ``saturated`` names the inputs clipped at the end of the
    last run: at such an operating point the RLAS (2.15), which assumes inactive limits, does not
    describe the loop. ``theta_end`` are the adaptive gains at the end of the last run (m x p, gain
    units): where ``rank(B Lambda) < m`` they, not ``Theta*``, fix the asymptote's actuator commands
    (:func:`vadapt.analysis.margins.operating_input`).
    """

    theta_xc: Array
    converged: bool
    history: list[dict] = field(default_factory=list)
    sensitivity: list[dict] = field(default_factory=list)
    reason: str = ""
    saturated: tuple[str, ...] = ()
    theta_end: Array | None = None

    def info(self) -> dict:
        """JSON-ready: ``theta_xc_source`` (``"iterated (fig 2-1)"``), ``iterations``, ``converged``,
        ``diverged`` (a simulation of the iteration diverged), ``runs`` (each run's horizon
        ``t_final_s``, the estimate's ``change``, the RLAS's ``slowest_tau_s`` and the
        ``saturated_inputs`` at its end), ``saturated_inputs`` (of the last run), ``theta_end`` (its
        gains at the end, m x p flattened, gain units), ``sensitivity`` and, when not converged,
        the ``reason``."""
        keys = ("t_final_s", "change", "slowest_tau_s", "saturated_inputs")
        info = {"theta_xc_source": "iterated (fig 2-1)", "iterations": len(self.history), "converged": self.converged,
                "diverged": any(h.get("diverged", False) for h in self.history),
                "runs": [{k: h.get(k) for k in keys} for h in self.history], "saturated_inputs": list(self.saturated),
                "theta_end": None if self.theta_end is None else self.theta_end.ravel().tolist(),
                "sensitivity": self.sensitivity}  # fmt: skip
        return info | ({"reason": self.reason} if self.reason else {})


SETTLING_TIME_CONSTANTS = 5.0
"""A run of the theta_xc iteration lasts at least this many of the slowest RLAS time constants
after the last failure (the slow mode then has ``exp(-5)``, 0.7 %, of its excursion left)."""


def slowest_time_constant(modes: Sequence[Mode]) -> float:
    """``1 / min(-Re lambda)`` over the stable modes (s): the time scale the loop settles on
    (0 when no mode is stable; zero eigenvalues are not modes, :func:`modal_table`)."""
    rates = [-m.eigenvalue.real for m in modes if m.eigenvalue.real < 0]
    return 1.0 / min(rates) if rates else 0.0


def theta_xc_readout(case: FailureCase, ds: xr.Dataset, at: float | None = None, *, scenario: int = 0) -> Array:
    """fig 2-1's read-out: ``Theta(t) - Theta*`` (m x p) at the saved sample nearest ``at`` (s; default
    the last), ``Theta*`` the ideal gains of the case's final plant. Its first ``n`` columns are the
    ``theta_xc`` of the RLAS; the command and bias columns are kept for the analyses that use them.

    An ``at`` outside the run (before its first sample or after the scenario's horizon, ``t_final``)
    is refused (:class:`~vadapt.errors.ModelError`): the nearest sample would be the run's end, read
    silently as if it were the asked time."""
    theta = ds.theta.isel(scenario=scenario)
    if at is None:
        return theta.isel(time=-1).values - case.theta_star
    time = ds.time.values
    end = float(ds.t_final[scenario]) if "t_final" in ds else float(ds.attrs.get("t_final_s", time[-1]))
    slack = 1e-9 * max(1.0, abs(end))  # a time computed as a sum of steps
    if not time[0] - slack <= at <= end + slack:  # NaN included
        raise ModelError(f"at = {at!r} s lies outside the run, which spans {time[0]:g} to {end:g} s (scenario "
                         f"{scenario}): read Theta at a time within it, or simulate a longer t_final")  # fmt: skip
    kept = theta.sel(time=slice(None, end + slack))  # per-scenario horizons: samples after this one's end are NaN
    return kept.sel(time=at, method="nearest").values - case.theta_star


def estimate_theta_xc(
    case: FailureCase,
    r_c: float | Sequence[float],
    *,
    dt: float,
    t_settle: float = 60.0,
    rtol: float = 1e-3,
    max_iter: int = 6,
) -> ThetaXcEstimate:
    """Estimate ``theta_xc`` by the simulate-and-iterate procedure of fig 2-1, automated.

    Each iteration simulates the constant command ``r_c`` under the case's failures (applied at
    their times), reads ``theta_x - theta_x*`` at the end (:func:`theta_xc_readout`), and rebuilds
    the RLAS. It stops when the estimate changes by less than ``rtol`` (relative, floor 1e-6). The
    first run lasts ``t_settle`` after the last failure; each next one twice the previous, and at
    least :data:`SETTLING_TIME_CONSTANTS` times the slowest time constant of the RLAS just built
    (a loop with a mode of hours settles in hours, not in the doubling's minutes), within the step
    limit (:mod:`vadapt.limits`). Also returns the sensitivity of each RLAS mode to each element of
    ``theta_xc`` (central differences). This is :func:`estimate_theta_xc_batch` of one case.

    Parameters
    ----------
    case : FailureCase
        The adaptive loop under its failures.
    r_c : float or sequence of float
        The constant command (command units).
    dt : float
        Simulation step (s).
    t_settle : float, default 60.0
        First horizon after the last failure (s).
    rtol : float, default 1e-3
        Relative change of the estimate that stops the iteration.
    max_iter : int, default 6
        Most simulations.

    Returns
    -------
    ThetaXcEstimate
        ``theta_xc`` (m x n, gain units), ``converged`` (and the ``reason`` when not), the
        ``history`` of the iterations (each run's ``t_final_s``, estimate, change and the RLAS's
        ``slowest_tau_s``) and the mode ``sensitivity``.

    Raises
    ------
    VadaptError
        What the simulator refuses (a step outside the solver's stability region, a limit).

    Examples
    --------
    >>> import vadapt as va
    >>> sc = va.load_scenario(va.example("short_period_severe"))
    >>> est = va.estimate_theta_xc(sc.case, 0.1, dt=sc.dt)
    >>> est.converged, est.theta_xc.shape
    (True, (1, 2))
    """
    (est,) = estimate_theta_xc_batch([case], [r_c], dt=dt, t_settle=t_settle, rtol=rtol, max_iter=max_iter)
    if isinstance(est, VadaptError):
        raise est
    return est


def estimate_theta_xc_batch(
    cases: Sequence[FailureCase],
    r_c: Sequence[float | Sequence[float]],
    *,
    dt: float | Sequence[float],
    t_settle: float = 60.0,
    rtol: float = 1e-3,
    max_iter: int = 6,
    sensitivity: bool = True,
) -> list[ThetaXcEstimate | VadaptError]:
    """:func:`estimate_theta_xc` of several cases, each iteration one batched simulation.

    Iteration ``k`` of every case still iterating runs in one :func:`~vadapt.sim.simulate.simulate`
    call per step ``dt``, each case to its own horizon (a horizon per scenario: the batch runs
    to the longest and each lane ends at its own, so cases whose failure times differ, and the
    later runs, whose horizons depend on each case's RLAS, still run together); a case that has
    converged, diverged or stopped drops out. Each case's estimate is the one it gets alone: the
    lanes of the batched kernel are independent, bitwise equal to the one-lane kernel of a single
    scenario, and each ends as a run to its horizon would. A batch the simulator refuses runs
    again case by case, so only the cases it refuses alone get its error.

    Parameters
    ----------
    cases : sequence of FailureCase
        The adaptive loops under their failures.
    r_c : sequence of (float or sequence of float)
        The constant command of each case (command units).
    dt : float or sequence of float
        Simulation step (s): one, or one per case.
    t_settle, rtol, max_iter : as for :func:`estimate_theta_xc`.
    sensitivity : bool, default True
        Compute the mode sensitivities (``ThetaXcEstimate.sensitivity``; empty when false).

    Returns
    -------
    list of ThetaXcEstimate or VadaptError
        Per case, in order: its estimate, or the error that :func:`estimate_theta_xc` raises for it.
    """
    from vadapt import limits

    if len(r_c) != len(cases):
        raise ModelError(f"r_c has {len(r_c)} commands for {len(cases)} cases; give one per case")
    steps = np.broadcast_to(np.asarray(dt, dtype=float), (len(cases),)).tolist()
    runs = [_Iteration(case, r, step, limits.current().max_steps * step, t_settle)
            for case, r, step in zip(cases, r_c, steps, strict=True)]  # fmt: skip
    out: list[ThetaXcEstimate | VadaptError] = [run.est for run in runs]
    active = list(range(len(cases)))
    for k in range(max_iter):
        groups: dict[float, list[int]] = {}
        for i in active:
            groups.setdefault(runs[i].dt, []).append(i)
        going = []
        for step, idx in groups.items():
            ends = _constant_runs([runs[i].case for i in idx], [runs[i].r_c for i in idx],
                                  [runs[i].horizon for i in idx], step)  # fmt: skip
            for i, end in zip(idx, ends, strict=True):
                try:
                    if isinstance(end, VadaptError):
                        raise end
                    if runs[i].advance(k, end, rtol, k == max_iter - 1):
                        going.append(i)
                except VadaptError as exc:
                    out[i] = exc
        active = sorted(going)
    for i, run in enumerate(runs):
        if not sensitivity or run.diverged or isinstance(out[i], VadaptError):
            continue
        try:
            run.est.sensitivity = mode_sensitivity(run.case.loop, run.r_c, run.case.final_plant, run.est.theta_xc)
        except VadaptError as exc:
            out[i] = exc
    return out


def _constant_runs(cases: Sequence[FailureCase], r_c: Sequence, horizons: Sequence[float],
                   dt: float) -> list[tuple[bool, Array, Array, Array] | VadaptError]:  # fmt: skip
    """One run of fig 2-1 for each case (the constant command under the case's failures, to its
    own horizon, s), in one batched simulation: whether it diverged, and ``Theta``, ``u_c`` and
    ``u`` at its horizon (each case's lane ends there); or the simulator's error. A refused batch
    runs again case by case."""
    try:
        ds = simulate([c.loop for c in cases], [Constant(r) for r in r_c], [list(c.failures) for c in cases],
                      t_final=list(horizons), dt=dt, save="metrics")  # fmt: skip
    except VadaptError as exc:
        if len(cases) == 1:
            return [exc]
        return [end for c, r, h in zip(cases, r_c, horizons, strict=True) for end in _constant_runs([c], [r], [h], dt)]
    diverged = ds["diverged"].values
    theta, u_c, u = (ds[v].values for v in ("theta_end", "u_c_end", "u_end"))  # at each case's horizon
    return [(bool(diverged[j]), theta[j], u_c[j], u[j]) for j in range(len(cases))]


class _Iteration:
    """One case's fig 2-1 iteration in progress (:func:`estimate_theta_xc_batch`): its next run's
    ``horizon`` (s) and the estimate so far."""

    def __init__(self, case: FailureCase, r_c, dt: float, longest: float, t_settle: float) -> None:
        self.case, self.r_c, self.dt = case, r_c, dt
        self.longest = longest  # the longest run the step limit allows (s)
        self.horizon = min(t_settle + case.t_last, longest)
        self.prev = np.zeros((case.loop.law.m, case.loop.law.n))
        self.est = ThetaXcEstimate(self.prev, False)
        self.diverged = False  # a run diverged (the estimate then has no sensitivities)

    def advance(self, k: int, end: tuple[bool, Array, Array, Array], rtol: float, last: bool) -> bool:
        """Take the end of run ``k`` (:func:`_constant_runs`); true while another run is needed
        (``horizon`` is then its length)."""
        case, est, horizon = self.case, self.est, self.horizon
        loop = case.loop
        diverged, theta, u_c, u = end
        if diverged:
            self.diverged = True
            est.history.append({"iteration": k + 1, "t_final_s": horizon, "diverged": True})
            est.reason = f"the simulation of the constant command diverged (run {k + 1}, {horizon:.6g} s)"
            return False
        current = (theta - case.theta_star)[:, : loop.law.n]  # theta_xc_readout at the last sample
        modes = rlas(case, self.r_c, theta_xc=current).modes
        tau = slowest_time_constant(modes)
        change = float(np.abs(current - self.prev).max())
        clipped = np.abs(u_c - u) > 1e-9 * (1.0 + np.abs(u_c))
        est.saturated = tuple(name for name, c in zip(loop.plant.input_names, clipped, strict=True) if c)
        est.history.append(
            {"iteration": k + 1, "t_final_s": horizon, "theta_xc": current.ravel().tolist(),
             "change": change, "modes": [md.as_dict() for md in modes], "slowest_tau_s": tau,
             "saturated_inputs": list(est.saturated)}
        )  # fmt: skip
        est.theta_xc = current
        est.theta_end = np.array(theta)  # the gains at the end of the run (m x p)
        scale = max(1e-6 / rtol, float(np.abs(current).max()))
        if k > 0 and change <= rtol * scale:
            est.converged = True
            return False
        self.prev = current
        wanted = max(2 * horizon, case.t_last + SETTLING_TIME_CONSTANTS * tau)
        if horizon >= self.longest or last:
            est.reason = _unconverged_reason(est.history, case.t_last, rtol * scale, wanted > self.longest)
            return False
        self.horizon = min(wanted, self.longest)
        return True


def _unconverged_reason(history: list[dict], t_last: float, tolerance: float, step_limited: bool) -> str:
    """One sentence, with units, of why the fig 2-1 iteration stopped unconverged and what to change."""
    last = history[-1]
    runs = ", ".join(f"{h['t_final_s']:.6g}" for h in history)
    tau = last["slowest_tau_s"]
    settle = t_last + SETTLING_TIME_CONSTANTS * tau
    why = (f"theta_x changed by {last['change']:.3g} (largest element, gain units) between the last two runs, "
           f"tolerance {tolerance:.3g}; runs of the constant command to t = {runs} s (last failure at "
           f"{t_last:g} s); the slowest RLAS mode has a time constant of {tau:.4g} s, so the loop settles "
           f"in about {settle:.4g} s")  # fmt: skip
    if step_limited:
        return why + ", beyond the step limit: raise it (--max-steps), or give theta_xc"
    return why + "; give theta_xc, or another constant command (delta_c)"


def choose_theta_xc(
    case: FailureCase,
    r_c: float | Sequence[float],
    *,
    dt: float,
    given: Array | None = None,
    source: str = "given",
) -> tuple[Array, dict]:
    """The ``theta_xc`` (m x n) an RLAS is built with, and where it came from.

    ``given`` (from the command line, the scenario's ``[rlas] theta_xc`` or zero) is taken as it
    is and ``source`` names it; without it ``theta_xc`` is iterated by fig 2-1
    (:func:`estimate_theta_xc`). The second value is JSON-ready: ``theta_xc_source`` and, when
    iterated, the rest of :meth:`ThetaXcEstimate.info`.
    """
    law = case.loop.law
    if given is not None:
        return np.asarray(given, dtype=float).reshape(law.m, law.n), {"theta_xc_source": source}
    est = estimate_theta_xc(case, r_c, dt=dt)
    return est.theta_xc, est.info()


def mode_sensitivity(loop: ClosedLoop, r_c, plant: LinearPlant, theta_xc: Array, h: float = 1e-4) -> list[dict]:
    """d(zeta, omega_n, tau)/d(theta_xc[i, j]) of each RLAS mode, by central differences."""
    base = rlas(loop, r_c, plant=plant, theta_xc=theta_xc).modes
    out = []
    for idx in np.ndindex(theta_xc.shape):
        dp = theta_xc.copy()
        dm = theta_xc.copy()
        dp[idx] += h
        dm[idx] -= h
        mp = rlas(loop, r_c, plant=plant, theta_xc=dp).modes
        mm = rlas(loop, r_c, plant=plant, theta_xc=dm).modes
        rows = []
        for b0, a, c in zip(base, mp, mm, strict=False):
            if a.kind != b0.kind or c.kind != b0.kind:
                rows.append({"kind": b0.kind, "note": "mode changes kind within the step"})
                continue
            if b0.kind == "oscillatory":
                rows.append({"kind": b0.kind, "dzeta": (a.zeta - c.zeta) / (2 * h),
                             "domega_n": (a.omega_n - c.omega_n) / (2 * h)})  # fmt: skip
            else:
                rows.append({"kind": b0.kind, "dtau": (a.tau - c.tau) / (2 * h)})
        out.append({"element": list(idx), "modes": rows})
    return out


#: Where ``||x - x_m||`` over a window is rounding, relative to the size of the signals compared:
#: a thousand roundings (``1000 eps``, about 2.2e-13). The simulator computes ``x`` and ``x_m`` with
#: the same arithmetic, so a loop that follows its model exactly (before a failure) shows
#: ``||x - x_m||`` of about ``1 eps`` of ``||x_m||``; any error an RLAS could describe is far above.
ROUNDING_LEVEL = 1e3 * float(np.finfo(float).eps)
#: Why a skill or a mismatch is not given (JSON ``undefined.reason``, the verify table's footnote).
AT_ROUNDING = ("x = x_m to rounding over the window (||x - x_m|| at most 1000 eps of the signals' size): "
               "there is no error to predict, and the ratio would compare two rounding errors")  # fmt: skip


def skill_text(value: float) -> str:
    """A skill (or any ratio of :class:`WindowPrediction`) as printed: ``+0.97``, or ``n/a`` where it is
    undefined (NaN: ``x = x_m`` to rounding, :data:`AT_ROUNDING`)."""
    return f"{value:+.2f}" if np.isfinite(value) else "n/a"


#: A relative mismatch that is undefined (:data:`AT_ROUNDING`), as printed.
UNDEFINED_MISMATCH = "n/a (x = x_m to rounding)"


def mismatch_text(value: float | None, spec: str = ".1%", *, percent: bool = False) -> str:
    """A relative mismatch (:attr:`WindowPrediction.relative_mismatch`, -) as printed: ``format(value, spec)``,
    or with ``percent`` ``format(100 value, spec)`` followed by `` %``; :data:`UNDEFINED_MISMATCH` where it
    is undefined (NaN, or ``None`` as JSON writes it: ``x = x_m`` to rounding)."""
    if value is None or not np.isfinite(value):
        return UNDEFINED_MISMATCH
    return f"{format(100 * value, spec)} %" if percent else format(value, spec)


@dataclass(frozen=True)
class WindowPrediction:
    """The RLAS started from a simulated adaptive state: samples of ``e_a = x - x_m`` over a window.

    ``time`` are the trajectory's sample times (s) in the window, ``e_sim`` the simulated ``e``,
    ``e_rlas`` the RLAS's and ``x_m`` the reference model's state (rows: times; state units).
    """

    time: Array
    e_sim: Array
    e_rlas: Array
    x_m: Array

    @property
    def rounding_level(self) -> Array:
        """Per state, the rounding level of ``||x - x_m||`` over the window (state units):
        :data:`ROUNDING_LEVEL` times ``max(||x||, ||x_m||)``, 2-norms over the window's samples."""
        size = np.maximum(np.linalg.norm(self.x_m + self.e_sim, axis=0), np.linalg.norm(self.x_m, axis=0))
        return ROUNDING_LEVEL * size

    @property
    def at_rounding(self) -> Array:
        """Per state, whether ``||x - x_m||`` is at most :attr:`rounding_level` (``x = x_m`` to rounding,
        for example before a failure): there the ratios below compare rounding errors and are undefined."""
        return self.reference_error <= self.rounding_level

    @property
    def relative_mismatch(self) -> float:
        """``||e_sim - e_rlas|| / ||e_sim||`` (2-norms over the window's samples and states; NaN where
        every state is :attr:`at_rounding`).

        ``||e_sim||`` is the error of the reference model alone as a predictor (``x = x_m``, so
        ``e = 0``): above 1 the RLAS predicts the state worse than ``x_m`` does (:attr:`skill`).
        """
        if np.all(self.at_rounding):
            return float("nan")
        return float(np.linalg.norm(self.e_sim - self.e_rlas) / np.linalg.norm(self.e_sim))

    @property
    def rlas_error(self) -> Array:
        """Per state, ``||x_sim - x_rlas|| = ||e_sim - e_rlas||`` over the window (state units)."""
        return np.linalg.norm(self.e_sim - self.e_rlas, axis=0)

    @property
    def reference_error(self) -> Array:
        """Per state, the error of the reference model alone as a predictor, ``||x_sim - x_m|| = ||e_sim||``."""
        return np.linalg.norm(self.e_sim, axis=0)

    @property
    def skill(self) -> Array:
        """Per state, ``1 - rlas_error / reference_error`` (dimensionless; NaN where :attr:`at_rounding`).

        1: the RLAS predicts the state exactly; 0: no better than the reference model alone
        (``x = x_m``); negative: worse than it. What the RLAS adds to ``x_m`` is the adaptive error
        dynamics (2.15) started from the simulated ``e_a`` and ``delta_a``. Where ``x = x_m`` to
        rounding (``reference_error`` at most :attr:`rounding_level`, :data:`ROUNDING_LEVEL` of the
        signals' size) the ratio is one of two rounding errors, about 1e14 in size: not a result.
        """
        ref = self.reference_error
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.at_rounding, np.nan, 1.0 - self.rlas_error / ref)


def predict_window(
    model: RLAS, trajectory: xr.Dataset, theta_star: Array, t1: float, window: float, *, scenario: int = 0
) -> WindowPrediction:
    """The RLAS (2.15) ``model`` started from the adaptive system's state at ``t1`` (s), over ``window`` s.

    The start is the saved sample nearest ``t1``: ``e_a = x - x_m`` and ``delta_a = (Theta -
    Theta*) omega_mc`` there (``theta_star``: the ideal gains of the failed plant, m x (n + l + 1)),
    propagated to every saved sample up to ``window`` s later (2.6). The command need not be
    constant over the trajectory; ``model`` is the RLAS of the level the prediction assumes.
    """
    time = trajectory.time.values
    k0 = int(np.argmin(np.abs(time - t1)))
    k1 = int(np.searchsorted(time, time[k0] + window + 1e-9))
    x_m = trajectory.x_m.isel(scenario=scenario).values[k0:k1]
    e_sim = trajectory.x.isel(scenario=scenario).values[k0:k1] - x_m
    delta0 = (trajectory.theta.isel(scenario=scenario).values[k0] - theta_star) @ model.omega_mc
    e_rlas = model.propagate(e_sim[0], delta0, time[k0:k1] - time[k0])
    return WindowPrediction(time[k0:k1], e_sim, e_rlas, x_m)


@dataclass(frozen=True)
class VerificationResult:
    """The RLAS verification of section 2.6: the RLAS started from the simulation, window by window.

    Attributes
    ----------
    rlas : RLAS
        The model the windows were predicted with.
    theta_xc : numpy.ndarray
        Its ``theta_xc`` (m x n, gain units).
    window_s : float
        Length of each window (s).
    windows : tuple of WindowPrediction
        One per window start: sample times (s), the simulated and the RLAS's ``e = x - x_m``.
    trajectory : xarray.Dataset
        The simulation the windows were read from (:func:`~vadapt.sim.simulate.simulate`).

    Examples
    --------
    >>> import vadapt as va
    >>> sc = va.load_scenario(va.example("short_period_severe"))
    >>> res = va.verify(sc.case, 0.1, t1=[5.0, 10.0], window=5.0, dt=sc.dt, theta_xc=[[0.0, 0.0]])
    >>> res.t1.tolist(), res.as_dict()["windows"][0]["t1"]
    ([5.0, 10.0], 5.0)
    >>> fig = res.plot(window=1)
    """

    rlas: RLAS
    theta_xc: Array
    window_s: float
    windows: tuple[WindowPrediction, ...]
    trajectory: xr.Dataset

    @property
    def t1(self) -> Array:
        """Window start times (s): the saved samples nearest the requested ones."""
        return np.array([float(w.time[0]) for w in self.windows])

    @property
    def relative_mismatch(self) -> Array:
        """``||e_sim - e_rlas|| / ||e_sim||`` per window (dimensionless)."""
        return np.array([w.relative_mismatch for w in self.windows])

    def as_dict(self) -> dict:
        """JSON-ready: ``theta_xc``, ``window_s`` and ``windows`` (``t1`` s, ``relative_mismatch``, and
        per state ``skill``, :attr:`WindowPrediction.skill`: 1 - the RLAS's error / the reference
        model's). Where a state's ``x = x_m`` to rounding its skill is null and the window carries
        ``undefined``: the ``states`` concerned and the ``reason`` (:data:`AT_ROUNDING`); the
        mismatch is null when every state is.
        """
        names = [str(s) for s in self.trajectory.state.values]

        def window(t: float, w: WindowPrediction) -> dict:
            out = {"t1": t, "relative_mismatch": plain(w.relative_mismatch),
                   "skill": {n: plain(v) for n, v in zip(names, w.skill, strict=True)}}  # fmt: skip
            if np.any(w.at_rounding):
                out["undefined"] = {"states": [n for n, r in zip(names, w.at_rounding, strict=True) if r],
                                    "reason": AT_ROUNDING}  # fmt: skip
            return out

        return {"theta_xc": self.theta_xc.ravel().tolist(), "window_s": self.window_s,
                "windows": [window(t, w) for t, w in zip(self.t1.tolist(), self.windows, strict=True)]}  # fmt: skip

    def plot(self, window: int = 0, ax=None) -> Figure:
        """Simulated and RLAS-predicted ``e = x - x_m`` over one window, each state in its units.

        Parameters
        ----------
        window : int, default 0
            Which window (an index into :attr:`windows`).
        ax : matplotlib.axes.Axes, optional
            Where to draw (default: a new figure).

        Returns
        -------
        matplotlib.figure.Figure
        """
        from vadapt.sim.trajectory import axes_or_new, unit_label

        fig, ax = axes_or_new(ax)
        pred = self.windows[window]
        ds = self.trajectory
        for j, name in enumerate(ds.state.values):
            (line,) = ax.plot(pred.time, pred.e_sim[:, j], label=f"e_{name} simulated {unit_label(ds.x, name)}")
            ax.plot(pred.time, pred.e_rlas[:, j], "--", color=line.get_color(), label=f"e_{name} RLAS")
        ax.set_xlabel(f"time {unit_label(ds.time)}")
        ax.set_ylabel("e = x - x_m (state units in the legend)")
        shown = mismatch_text(pred.relative_mismatch)
        ax.set_title(f"RLAS vs simulation from t1 = {pred.time[0]:g} s: mismatch {shown}", fontsize=9)
        ax.legend(fontsize=7)
        return fig


def verify(
    case: FailureCase,
    r_c: float | Sequence[float],
    *,
    t1: Sequence[float],
    window: float,
    dt: float,
    theta_xc: Array | None = None,
    trajectory: xr.Dataset | None = None,
) -> VerificationResult:
    """RLAS verification procedure of section 2.6 for a constant command.

    For each window start ``t1`` the RLAS is started from the adaptive system's state
    (:func:`predict_window`), propagated over ``window`` s and compared with the simulated ``e``:
    ``relative_mismatch = ||e_sim - e_rlas|| / ||e_sim||`` (2-norms over the window's samples).

    Parameters
    ----------
    case : FailureCase
        The adaptive loop under its failures (applied at their times); the RLAS is that of the
        final plant.
    r_c : float or sequence of float
        The constant command (command units).
    t1 : sequence of float
        Window start times (s).
    window : float
        Window length (s).
    dt : float
        Simulation step (s).
    theta_xc : array_like, optional
        The RLAS's ``theta_xc`` (m x n); default the fig 2-1 estimate (:func:`estimate_theta_xc`).
    trajectory : xarray.Dataset, optional
        A simulation of the same case and command to reuse (default: simulated here, up
        to ``max(t1) + window``).

    Returns
    -------
    VerificationResult
        The model, ``theta_xc``, one :class:`WindowPrediction` per window and the trajectory.

    Raises
    ------
    MatchingError
        When the failed plant has no ideal gains (the RLAS is not defined).
    ModelError
        Window starts that are not times >= 0 s, a window length <= 0 s, or a ``trajectory`` that
        ends before the last window does.
    VerdictError
        When the simulation diverged before the last window ends.

    Examples
    --------
    >>> import vadapt as va
    >>> sc = va.load_scenario(va.example("short_period_severe"))
    >>> res = va.verify(sc.case, 0.1, t1=[10.0], window=5.0, dt=sc.dt)
    >>> bool(res.relative_mismatch[0] < 0.05)
    True
    """
    starts = np.asarray(t1, dtype=float).reshape(-1)
    if not (np.isfinite(window) and window > 0) or not starts.size or not np.all(np.isfinite(starts) & (starts >= 0)):
        raise ModelError(f"t1 = {starts.tolist()} and window = {window!r}: give window start times >= 0 s (at "
                         "least one) and a window length > 0 s")  # fmt: skip
    if trajectory is not None:  # a shorter run would cut the last windows short without a word
        time = trajectory.time.values
        end, need = float(time[-1]), float(starts.max()) + window
        if end < need - 0.5 * (float(time[1] - time[0]) if time.size > 1 else dt):  # within half a sample
            raise ModelError(f"the trajectory ends at t = {end:g} s, before the last window ends ({need:g} s = max(t1) "
                             "+ window): simulate to that horizon, or give earlier t1 or a shorter window")  # fmt: skip
    if theta_xc is None:
        theta_xc = estimate_theta_xc(case, r_c, dt=dt).theta_xc
    model = rlas(case, r_c, theta_xc=theta_xc)
    ds = trajectory
    if ds is None:
        ds = simulate(case.loop, Constant(r_c), list(case.failures), t_final=max(t1) + window, dt=dt)
    t_div = float(ds.t_diverged.values[0])
    if np.isfinite(t_div) and t_div <= max(t1) + window:  # a diverged run matches nothing: never a verdict
        raise VerdictError(
            f"the simulation diverged at t = {t_div:.4g} s (plant state beyond the divergence "
            "bound): the RLAS, a model of the bounded asymptote, cannot be verified with it"
        )
    predictions = tuple(predict_window(model, ds, case.theta_star, start, window) for start in t1)
    return VerificationResult(model, np.asarray(theta_xc, dtype=float), float(window), predictions, ds)


def root_locus_gamma(case: FailureCase, r_c, theta_xc: Array, scales: Array) -> Array:
    """RLAS eigenvalues for ``gamma`` scaled by each of ``scales`` (rows: scales)."""
    base = rlas(case, r_c, theta_xc=theta_xc)
    n = base.n
    out = []
    for s in scales:
        M = base.matrix.copy()
        M[n:, :n] *= s
        out.append(np.linalg.eigvals(M))
    return np.array(out)


def root_locus_theta(case: FailureCase, r_c, theta_xc: Array, element: tuple[int, int], values: Array) -> Array:
    """RLAS eigenvalues as ``theta_xc[element]`` sweeps ``values`` (rows: values)."""
    out = []
    for v in values:
        th = np.array(theta_xc, dtype=float)
        th[element] = v
        out.append(rlas(case, r_c, theta_xc=th).eigenvalues)
    return np.array(out)


@dataclass(frozen=True)
class LeakageLAS:
    """The asymptote of a sigma-modified law at a constant command, and the LAS about it.

    With the leak (docs/modifications.md, (M.2)) the equilibrium is unique:
    ``Theta_eq = Theta0 - s_eq omega_eq^T / sigma`` on the adapted entries and ``e_eq != 0``. The
    state of the linearisation is ``[xi; vec(Theta_a)]`` (``xi = x - x_eq``, ``Theta_a`` on the
    adapted entries, row-major), and the loop broken at the plant input has the controller
    ``du = D_c xi + C_c z``, ``z_dot = A_c z + B_c xi`` (``z = vec(Theta_a)``).

    Attributes
    ----------
    x_eq, e_eq : numpy.ndarray
        The plant state and the tracking error at the equilibrium (state units).
    theta_eq : numpy.ndarray
        The gains at the equilibrium (m x p, gain units).
    matrix : numpy.ndarray
        The LAS ((n + k) x (n + k), 1/s), ``k`` the number of adapted entries of ``Theta``.
    controller : tuple of numpy.ndarray
        ``(A_c, B_c, C_c, D_c)``.
    """

    x_eq: Array
    e_eq: Array
    theta_eq: Array
    matrix: Array
    controller: tuple[Array, Array, Array, Array]

    @property
    def eigenvalues(self) -> Array:
        """Eigenvalues, slowest first (1/s)."""
        eig = np.linalg.eigvals(self.matrix)
        return eig[np.argsort(np.abs(eig))]


def leakage_las(case: FailureCase, r_c: float | Sequence[float]) -> LeakageLAS:
    """Equilibrium and LAS of a sigma-modified law at the constant command ``r_c`` (docs/modifications.md).

    The equilibrium solves, for the tracking error ``e`` (``x = x_mc + e``, the reference model at
    ``x_mc``), ``x_dot = 0`` with ``Theta = Theta0 - B_s^T P e omega^T / sigma`` on the adapted entries
    (SciPy's ``root`` from ``e = 0``); the actuators are assumed inside their limits (so
    ``e_Delta = 0`` and ``lambda_hat = lambda_hat0``). Linearised about it::

        xi_dot = (A + B Lambda (K_x + Theta_eq,x)) xi + B Lambda Theta_a omega_eq
        Theta_a_dot = -Gamma_u (B_s^T P xi omega_eq^T + s_eq [xi; 0; 0]^T + sigma Theta_a) Gamma_omega

    With ``sigma -> 0`` this is the LAS (2.11) about ``theta_c``; the leak makes every eigenvalue
    stable (no zero eigenvalues).

    Raises
    ------
    ModelError
        When the law has no sigma-modification or no equilibrium is found.
    """
    from scipy.optimize import root

    law, plant = case.loop.law, case.final_plant
    g, mod = law.gains, law.gains.modification
    if mod.kind != "sigma" or not g.adaptive:
        raise ModelError("leakage_las needs a law with modification = 'sigma'")
    n, m, p = law.n, law.m, law.p
    r = np.atleast_1d(np.asarray(r_c, dtype=float))
    x_mc = law.reference.steady_state(r)
    BL = plant.B * plant.Lambda
    a = np.flatnonzero(g.adapted)

    idx = [i * p + j for i in range(m) for j in a]  # adapted entries of vec(Theta), row-major

    def unpack(z: Array) -> tuple[Array, Array, Array, Array]:
        e = z[:n]
        theta = g.Theta0.copy().ravel()
        theta[idx] = z[n:]
        return e, theta.reshape(m, p), np.r_[x_mc + e, r, 1.0], law.BsTP @ e

    def residual(z: Array) -> Array:  # x_dot = 0 and Theta_dot = 0 (on the adapted entries)
        _, theta, omega, s = unpack(z)
        u = law.nominal.K_x @ omega[:n] + law.nominal.K_r @ r + theta @ omega
        x_dot = plant.A @ omega[:n] + BL @ u + plant.B @ plant.f + plant.E @ r + plant.d
        leak = (np.outer(s, omega) + mod.sigma * (theta - g.Theta0)).ravel()[idx]
        return np.r_[x_dot - law.reference.A_m @ x_mc - law.reference.B_m @ r, leak]

    try:  # from the unmodified law's asymptote with theta_c = 0
        start = case.theta_star.ravel()[idx]
    except ModelError:
        start = g.Theta0.ravel()[idx]
    sol = root(residual, np.r_[np.zeros(n), start], tol=1e-14)
    if not sol.success or not np.all(np.isfinite(sol.x)):
        raise ModelError(f"no equilibrium of the sigma-modified loop found at delta_c = {r.tolist()} ({sol.message})")
    e, theta, omega, s = unpack(sol.x)
    G = np.kron(g.Gamma_u, g.Gamma_omega)[np.ix_(idx, idx)]
    Sx = np.zeros((p, n))
    Sx[:n, :] = np.eye(n)
    B_c = -G @ (np.kron(law.BsTP, omega[:, None]) + np.kron(s[:, None], Sx))[idx]
    A_c = -mod.sigma * G
    C_c = np.kron(np.eye(m), omega[None, :])[:, idx]
    D_c = law.nominal.K_x + theta[:, :n]
    top = np.hstack([plant.A + BL @ D_c, BL @ C_c])
    matrix = np.vstack([top, np.hstack([B_c, A_c])])
    return LeakageLAS(x_mc + e, e, theta, matrix, (A_c, B_c, C_c, D_c))
