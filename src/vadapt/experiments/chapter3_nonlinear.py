"""Thesis sections 3.5-3.7 on a nonlinear 6-DoF aircraft: JSBSim's Boeing 747 (figs 3-8 to 3-17).

The design is redone for this aircraft (its short period is slower than the thesis's, 3.2):

1. trim at Mach 0.3, 1000 m and identify the short-period model (3.3) (:mod:`vadapt.plants.jsbsim_plant`);
2. LQ-PI nominal controller (3.11)-(3.12) with the thesis's weights ``Q = diag(1, 1, 10)``, ``R = 1``;
3. adaptive augmentation (3.13) and RLAS (3.14): ``Gamma`` and ``Q`` chosen (docs/jsbsim.md) so that the
   RLAS meets (3.10) over the square wave's command levels, both with ``theta_xc = 0`` and with
   ``theta_xc`` read from a simulation of the design model (fig 2-1);
4. moderate and severe failures at t = 7 s under two elevator doublets (figs 3-8 to 3-11); the
   random-amplitude square wave under the severe failure (from t = 0) against the RLAS at 0-5 s and
   80-85 s (figs 3-12 to 3-17), and the phugoid's effect on ``q``.

:func:`vadapt.sim.jsbsim_loop.run_jsbsim` is the closed loop: JSBSim stepped from Python with the one
compiled adaptive law (:meth:`vadapt.control.law.AdaptiveLaw.evaluate`). Values the thesis prints for
its own aircraft are shown beside ours in the summary; they are not expected to agree (different aircraft).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path

import numpy as np
import xarray as xr

from vadapt.analysis.aircraft import longitudinal_modes, modes_json, short_period_modes
from vadapt.analysis.flying_qualities import get_spec
from vadapt.analysis.modes import Mode, modal_table
from vadapt.analysis.rlas import (
    estimate_theta_xc,
    mismatch_text,
    predict_window,
    rlas,
    skill_text,
    theta_xc_readout,
)
from vadapt.control.commands import Constant, Doublets, SquareWave
from vadapt.control.law import adaptive_law
from vadapt.errors import ModelError
from vadapt.experiments.summary import SummaryRow
from vadapt.models.gains import NominalGains, adaptive_gains
from vadapt.models.plant import ReferenceModel, linear_plant
from vadapt.models.validation import Array
from vadapt.plants.failures import ParameterChange
from vadapt.plants.jsbsim_plant import JSBSimPlant, Linearisation, TrimPoint
from vadapt.plants.short_period import (
    ShortPeriodDerivatives,
    ShortPeriodUncertainty,
    short_period_failure,
)
from vadapt.plotting import figure, save
from vadapt.scenario import Scenario, load_scenario
from vadapt.scenario.jsbsim import trimmed
from vadapt.sim.case import FailureCase
from vadapt.sim.closed_loop import ClosedLoop, closed_loop
from vadapt.sim.jsbsim_loop import DIVERGENCE_RAD, run_jsbsim
from vadapt.sim.simulate import simulate

SECTION = "Chapter 3: nonlinear 6-DoF aircraft (3.5-3.7), JSBSim B747"
#: The scenario whose [plant], [nominal] and [adaptive] tables hold the design (docs/jsbsim.md).
EXAMPLE = "b747_severe.toml"
MODERATE = ShortPeriodUncertainty(lambda_alpha=1.0, lambda_q=1.0, lambda_delta=0.5, d_trm=-0.05)
SEVERE = ShortPeriodUncertainty(lambda_alpha=-0.226, lambda_q=-1.0, lambda_delta=0.5, d_trm=-0.1)
T_FAIL = 7.0  # s
DOUBLETS = Doublets(amplitude=0.03, width=2.0, starts=(2.0, 20.0))  # alpha command: rad, s, s
SQUARE = SquareWave(amplitude=0.03, period=10.0, seed=3)  # alpha command: rad, s
T_DOUBLETS = 40.0  # s
T_SQUARE = 100.0  # s
WINDOW = 5.0  # s, RLAS verification windows (figs 3-14 to 3-17)
MISMATCH_T1 = (0.0, 20.0, 40.0, 60.0, 80.0)  # s, square-wave windows (each starts at a switch)
STEP = Constant(0.02)  # rad, constant alpha command of the Theorem 2.2 check
STEP_T1 = (2.0, 5.0, 10.0, 20.0, 40.0)  # s
T_STEP = 45.0  # s


@dataclass(frozen=True)
class FlightDesign:
    """The design of 3.5-3.7 for one trimmed aircraft (the laws of :data:`EXAMPLE`).

    ``adaptive`` and ``nominal`` are the loops on the identified short-period model with the
    integrator (3.11) (the design model); their laws are the ones flown on the nonlinear aircraft.
    """

    trim: TrimPoint
    linear: Linearisation
    dt: float
    k_x: Array
    adaptive: ClosedLoop
    nominal: ClosedLoop

    @property
    def derivatives(self) -> ShortPeriodDerivatives:
        """Identified short-period derivatives (1/s, per rad)."""
        return self.linear.short_period

    def failure(self, unc: ShortPeriodUncertainty, time: float) -> ParameterChange:
        """``unc`` of (3.1) at ``time`` (s) as a failure of the design model."""
        return short_period_failure(time, unc, self.derivatives, integrator=True)


@cache
def example() -> Scenario:
    """The scenario file :data:`EXAMPLE`: trim condition, LQ-PI weights and adaptation gains are its data."""
    return load_scenario(resources.files("vadapt") / "examples" / EXAMPLE)


def trimmed_plant() -> JSBSimPlant:
    """A fresh aircraft trimmed (and identified) at the example's condition (B747, Mach 0.3, 1000 m)."""
    flight = example().runner
    return trimmed(flight.aircraft, flight.mach, flight.altitude_m)


def make_design(plant: JSBSimPlant) -> FlightDesign:
    """The example's LQ-PI (3.11)-(3.12) + adaptive law (3.13) on ``plant``'s identified model (3.3)."""
    sc = example()
    return FlightDesign(plant.trim_point, plant.identified, plant.dt, sc.loop.law.nominal.K_x[0], sc.loop,
                        sc.baseline)  # fmt: skip


def closed_loop_phugoid(design: FlightDesign) -> Mode:
    """Phugoid of the 4-state model (section 3.5) under the LQ-PI loop (3.11): alpha held, V and theta free."""
    A, B = design.linear.A, design.linear.B[:, 0]
    A5 = np.zeros((5, 5))
    A5[:4, :4] = A
    A5[4, 1] = 1.0  # e_I_dot = alpha
    A5[:4] += np.outer(B, design.k_x @ np.eye(5)[[1, 3, 4]])  # delta = k_x^T [alpha, q, e_I]
    return next(m for m in modal_table(np.linalg.eigvals(A5)) if m.kind == "oscillatory")


def _gains_text(g) -> str:
    """``Gamma = 2000 diag(1, 1, 1, 0.01, 1e-5), Q = diag(0.2, 1.0, 2.0)`` of the adaptive law."""
    gamma, q = np.diag(g.Gamma_omega), np.diag(g.Q)
    scaled = ", ".join(f"{v / gamma[0]:g}".replace("e-0", "e-") for v in gamma)
    return f"Gamma = {gamma[0]:g} diag({scaled}), Q = diag{tuple(float(v) for v in q)}"


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in np.ravel(v)) + "]"


def _modes(modes: list[Mode]) -> str:
    return "; ".join(m.describe() for m in modes)


def _outcome(ds: xr.Dataset, t0: float) -> str:
    """Divergence time, or the alpha tracking error after ``t0`` (rad)."""
    if int(ds.diverged[0]):
        return f"diverged (|alpha - alpha_trim| > {DIVERGENCE_RAD} rad) at t = {float(ds.t_diverged[0]):.1f} s"
    e = (ds.x - ds.x_m).sel(state="alpha", time=slice(t0, None))[0].values
    return (
        f"tracks: RMS(alpha - alpha_m) = {np.sqrt(np.mean(e**2)):.2e} rad, max {np.abs(e).max():.2e} rad after {t0:g} s"
    )


def _prediction(design: FlightDesign, ds: xr.Dataset, failure: ParameterChange, theta_xc: Array, t1: float):
    """The RLAS at the command level at ``t1`` started from the trajectory there (2.6), over :data:`WINDOW`."""
    case = FailureCase(design.adaptive, (failure,))
    level = float(ds.r.sel(time=t1, method="nearest")[0, 0])
    model = rlas(design.adaptive, level, plant=case.final_plant, theta_xc=theta_xc)
    return level, predict_window(model, ds, case.theta_star, t1, WINDOW)


def _mismatch(design: FlightDesign, ds: xr.Dataset, failure: ParameterChange, theta_xc: Array, t1: float) -> str:
    """Section 2.6 / :func:`vadapt.analysis.rlas.verify` on one window: relative and RMS mismatch of ``e``."""
    pred = _prediction(design, ds, failure, theta_xc, t1)[1]
    rms = np.sqrt(np.mean(np.sum((pred.e_sim - pred.e_rlas) ** 2, axis=1)))
    return f"t1 = {t1:g} s: {mismatch_text(pred.relative_mismatch, '.0%')} ({rms:.1e})"


def _plot(out_dir: Path, name: str, title: str, ylabel: str, lines: list[tuple]) -> Path:
    """One figure of ``(t, y, style, label)`` lines."""
    fig, ax = figure()
    ax = ax[0, 0]
    for t, y, style, label in lines:
        ax.plot(t, y, style, label=label, lw=1.2)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return save(fig, out_dir, name, title)


def _dominant_frequency(t: Array, y: Array) -> float:
    """Frequency (rad/s) of the periodogram peak of ``y`` in 0.03-0.4 rad/s (mean removed)."""
    w = np.linspace(0.03, 0.4, 741)
    power = np.abs(np.exp(-1j * np.outer(w, t)) @ (y - y.mean())) ** 2
    return float(w[np.argmax(power)])


def _identification_rows(plant: JSBSimPlant, design: FlightDesign, row) -> None:
    trim, der, lin = design.trim, design.derivatives, design.linear
    row("trim (Mach 0.3, 1000 m, gear up, flaps 0): alpha, elevator, throttle", "trimmed wings level",
        f"alpha = {trim.alpha_rad:.4f} rad, elevator = {trim.elevator_rad:.4f} rad, throttle = "
        f"{trim.throttle:.3f} (0-1), V = {trim.airspeed_mps:.1f} m/s", "JSBSim full trim (do_trim(1))")  # fmt: skip
    row("short-period derivatives L_alpha, L_q, M_alpha, M_q (1/s), M_delta (1/s^2 per rad)",
        "0.6582, -0.9705, -3.3105, -1.4741, -3.6764 (the thesis's aircraft)",
        f"{der.L_alpha:.4f}, {der.L_q:.4f}, {der.M_alpha:.4f}, {der.M_q:.4f}, {der.M_delta:.4f}",
        "central differences of JSBSim's state derivatives at trim; another aircraft")  # fmt: skip
    ref = plant.jsbsim_linearisation()
    row("linearisation vs jsbsim.FGLinearization (4-state A, B in SI)", "not applicable",
        f"max |difference| = {np.abs(lin.A - ref.A).max():.1e} (A), {np.abs(lin.B - ref.B).max():.1e} (B)",
        "x = [V m/s, alpha rad, theta rad, q rad/s], elevator in rad")  # fmt: skip
    ph = modes_json(lin)["phugoid"]
    row(
        "phugoid mode (4-state model, open loop)",
        "omega_n = 0.122 rad/s (cycle 51.5 s)",
        f"omega_n = {ph['omega_n']:.3f} rad/s, zeta = {ph['zeta']:.3f} (cycle {2 * np.pi / ph['omega_n']:.1f} s)",
    )
    row(
        "short-period mode (4-state model / approximation (3.3))",
        "not printed",
        f"{_modes(longitudinal_modes(lin)[-1:])} / {_modes(short_period_modes(lin))}",
    )
    row(
        "LQ-PI gain k_x (3.11)-(3.12), Q = diag(1, 1, 10), R = 1",
        "[1.2996, 0.5305, 3.1623]",
        _fmt(design.k_x),
        "on the B747's short-period model (ERRATA 10); delta = k_x^T [alpha, q, e_I]",
    )
    row(
        "reference model (3.12) modes",
        "not printed",
        _modes(modal_table(np.linalg.eigvals(design.adaptive.law.reference.A_m))),
    )


def _design_rows(design: FlightDesign, fail0: ParameterChange, theta_xc: Array, row) -> None:
    case = FailureCase(design.adaptive, (fail0,))
    plant_sev = case.final_plant
    spec = get_spec("thesis-3.10")
    row("adaptive design Gamma, Q (2.6)", "Gamma = 100 diag(1, 1, 1, 1, 0.0035), Q = diag(10, 0.5, 0.5)",
        _gains_text(design.adaptive.law.gains),
        "omega = [alpha, q, e_I, delta_c, 1]; RLAS in (3.10) at both command levels with theta_xc = 0 and "
        "iterated, and the JSBSim loop survives the severe failure (docs/jsbsim.md)")  # fmt: skip
    cases = (
        ("theta_xc = 0", None),
        (f"theta_xc = {_fmt(theta_xc)} (fig 2-1: square-wave run of the design model, t = 100 s)", theta_xc),
    )
    for label, th in cases:
        for dc in (0.25 * SQUARE.amplitude, SQUARE.amplitude):
            model = rlas(design.adaptive, dc, plant=plant_sev, theta_xc=th)
            verdict = "pass" if spec.check(model.modes)["pass"] else "FAIL"
            row(f"RLAS modes (3.14), severe failure, delta_c = {dc:g} rad, {label}",
                "zeta = 0.492, omega_n = 1.48 rad/s, tau = 0.294 s and 124.8 s", _modes(model.modes),
                f"{spec.name}: {verdict}")  # fmt: skip
    est = estimate_theta_xc(case, SQUARE.amplitude, dt=0.01)
    model = rlas(design.adaptive, SQUARE.amplitude, plant=plant_sev, theta_xc=est.theta_xc)
    verdict = "pass" if spec.check(model.modes)["pass"] else "FAIL"
    row(f"RLAS modes, theta_xc from a constant command (estimate_theta_xc), delta_c = {SQUARE.amplitude:g} rad",
        "not printed", _modes(model.modes),
        f"theta_xc = {_fmt(est.theta_xc)}; {spec.name}: {verdict}. A constant command only teaches Theta along "
        "Gamma omega_mc, so this theta_xc keeps most of the failure")  # fmt: skip


def _doublets(design: FlightDesign, plant: JSBSimPlant, out_dir: Path, row) -> list[Path]:
    """Figs 3-8 to 3-11: nominal vs adaptive, two doublets, moderate and severe failures at t = 7 s."""
    figs = []
    cases = ((MODERATE, "moderate", ("3-8", "3-9"), "1, 1, 0.5, 0.1563"),
             (SEVERE, "severe", ("3-10", "3-11"), "-0.226, 0.470 (text: -0.470), 0.5, 0.2623"))  # fmt: skip
    for unc, kind, nums, printed in cases:
        row(f"{kind} failure at t = 7 s: lambda_alpha, lambda_q, lambda_delta, d_trm (rad)", printed,
            f"{unc.lambda_alpha:g}, {unc.lambda_q:g}, {unc.lambda_delta:g}, {unc.d_trm:g}",
            "d_trm as in (3.1), on the elevator perturbation; JSBSim channel lambda_delta (command + d) with "
            f"d = {plant.channel_offset(unc):.4f} rad on the whole command (trim + perturbation)")  # fmt: skip
        runs = {name: run_jsbsim(trimmed_plant(), loop, DOUBLETS, T_DOUBLETS, (T_FAIL, unc))
                for name, loop in (("nominal", design.nominal), ("adaptive", design.adaptive))}  # fmt: skip
        claim = {
            "nominal": "similar to adaptive" if kind == "moderate" else "diverges",
            "adaptive": "similar to nominal" if kind == "moderate" else "maintains stability and tracking",
        }
        for name, ds in runs.items():
            row(
                f"{kind} failure, doublets: {name} loop",
                claim[name],
                _outcome(ds, T_FAIL),
                f"alpha-command doublets of {DOUBLETS.amplitude} rad, {DOUBLETS.width} s, at {DOUBLETS.starts} s",
            )
        ad, nom = runs["adaptive"], runs["nominal"]
        t = ad.time.values
        for num, (state, ylabel) in zip(nums, (("alpha", "alpha - alpha_trim [rad]"), ("q", "q [rad/s]")), strict=True):
            lines = [(t, ad.x_m.sel(state=state)[0], "k--", "reference model"),
                     (t, nom.x.sel(state=state)[0], ":", "nominal (nom)"),
                     (t, ad.x.sel(state=state)[0], "-", "adaptive (ad)")]  # fmt: skip
            if state == "alpha":
                lines.append((t, ad.r[0, :, 0], "0.6", "command delta_c"))
            figs.append(_plot(out_dir, f"fig{num}", f"Fig {num} (B747): {state}, {kind} failure at t = 7 s, "
                              "two doublets", ylabel, lines))  # fmt: skip
    return figs


LATE_STARTS = (80.0, 80.5, 81.0, 82.0)  # s: window starts tried for figs 3-16/3-17
TRACKS = 0.5  # the RLAS "tracks" a response when its relative alpha mismatch is below this
SKILL_T1 = MISMATCH_T1 + LATE_STARTS[1:]  # s: windows of the skill rows
#: The plants the same adaptive loop flies under the same failure and square wave (keys of the runs):
#: in the linear simulator the design model, the B747's short-period linearisation (the design model
#: plus the elevator's lift) and its 4-state linearisation (plus the phugoid); then the nonlinear
#: aircraft on JSBSim.
PLANTS = {
    "model": "design model (3.11)",
    "short_period": "B747's short-period linearisation (elevator lift)",
    "longitudinal": "B747's 4-state linearisation (phugoid)",
    "b747": "JSBSim B747",
}
_LIN = {"V": 0, "alpha": 1, "theta": 2, "q": 3}  # rows of Linearisation.A


def linearised_case(design: FlightDesign, which: str, unc: ShortPeriodUncertainty, time: float,
                    *, phugoid_coupling: bool = True) -> FailureCase:  # fmt: skip
    """The design's adaptive law on a linearisation of the aircraft, failed by ``unc`` of (3.1) at ``time`` (s).

    ``which = "short_period"``: ``x = [alpha, q, e_I]`` (3.11) with the identified ``B`` (the elevator's
    lift in the alpha row, which (3.1) leaves out); ``"longitudinal"``: ``x = [alpha, q, e_I, V, theta]``,
    the 4-state model of :meth:`~vadapt.plants.jsbsim_plant.JSBSimPlant.linearise` with the integrator.
    The law is the design's, unchanged on ``[alpha, q, e_I]``: on the longer state its reference model
    is ``blockdiag(A_m, -I)``, ``Q = blockdiag(Q, I)`` and ``B_s`` zero in the ``V``, ``theta`` rows (so
    ``P`` is block diagonal and ``B_s^T P e`` is the design law's), and the ``V``, ``theta`` columns of
    ``Theta`` and ``K_nom`` are zero and not adapted. ``phugoid_coupling=False`` zeroes the coupling of
    ``V``, ``theta`` to ``alpha``, ``q`` (both ways) and the elevator's lift: the design model exactly,
    with two decoupled states beside it (the check of this construction). The failure makes the pitch
    row ``lambda_alpha M_alpha, lambda_q M_q`` and the elevator ``lambda_delta (delta + d_trm)``, as on
    the JSBSim aircraft.
    """
    base = design.adaptive
    lin, law = design.linear, base.law
    names = ("alpha", "q", "e_I") + (("V", "theta") if which == "longitudinal" else ())
    n = len(names)
    A, B = np.zeros((n, n)), np.zeros(n)
    for i, a in enumerate(names):
        B[i] = lin.B[_LIN[a], 0] if a in _LIN else 0.0
        for j, b in enumerate(names):
            A[i, j] = lin.A[_LIN[a], _LIN[b]] if a in _LIN and b in _LIN else 0.0
    A[2, :3], E = base.plant.A[2], np.r_[base.plant.E[:, 0], np.zeros(n - 3)].reshape(n, 1)  # e_I_dot
    if not phugoid_coupling:
        A[:2, 3:] = A[3:, :2] = 0.0
        B[0] = 0.0
    units = dict(zip(base.plant.state_names, base.plant.state_units, strict=True)) | {"V": "m/s", "theta": "rad"}
    plant = linear_plant(A, B, E=E, state_names=names, input_names=base.plant.input_names,
                         state_units=[units[a] for a in names], input_units=base.plant.input_units)  # fmt: skip
    extra = n - 3

    def pad(M: Array, rows: int, cols: int, fill: float = 0.0) -> Array:
        out = np.zeros((M.shape[0] + rows, M.shape[1] + cols))
        out[: M.shape[0], : M.shape[1]] = M
        out[M.shape[0] :, M.shape[1] :] = fill * np.eye(rows) if rows == cols else 0.0
        return out

    ref = ReferenceModel(pad(law.reference.A_m, extra, extra, -1.0), pad(law.reference.B_m, extra, 0),
                         law.reference.command_names, law.reference.command_units)  # fmt: skip
    g = law.gains
    if g.modification.kind != "none":  # its norms of e and Theta would see the added states
        raise ModelError(f"linearised_case embeds the thesis's law only, not a {g.modification.kind} modification")
    at = np.r_[np.arange(3), np.arange(3, g.p) + extra]  # the design's regressor entries in the longer one
    p = g.p + extra
    Gw = np.zeros((p, p))
    Gw[np.ix_(at, at)] = g.Gamma_omega
    adapted = np.zeros(p, bool)
    adapted[at] = g.adapted
    theta0 = np.zeros((g.m, p))
    theta0[:, at] = g.Theta0
    gains = adaptive_gains(B_s=pad(g.B_s, extra, 0), n_commands=ref.l, Q=pad(g.Q, extra, extra, 1.0), Gamma=Gw,
                           Gamma_u=g.Gamma_u, Gamma_lambda=g.Gamma_lambda, Theta0=theta0, lambda_hat0=g.lambda_hat0,
                           tsh=g.tsh, adapt_lambda=g.adapt_lambda, adaptive=g.adaptive, adapted=adapted)  # fmt: skip
    nominal = NominalGains(pad(law.nominal.K_x, 0, extra), law.nominal.K_r)
    loop = closed_loop(plant, adaptive_law(ref, gains, nominal, law.saturation))
    der = design.derivatives
    A_f = A.copy()
    A_f[1, 0], A_f[1, 1] = unc.lambda_alpha * der.M_alpha, unc.lambda_q * der.M_q
    fail = ParameterChange(
        time=time,
        A=A_f,
        Lambda=np.array([unc.lambda_delta]),
        f=np.array([unc.lambda_delta * unc.d_trm]),
        label=short_period_failure(time, unc).label,
    )
    return FailureCase(loop, (fail,))  # fmt: skip


def design_view(ds: xr.Dataset) -> xr.Dataset:
    """``ds`` restricted to the design model's states ``[alpha, q, e_I]`` and regressor entries
    (what the design's RLAS is compared with)."""
    keep = ["alpha", "q", "e_I"]
    reg = [str(r) for r in ds.regressor.values if r not in ("V", "theta")]
    return ds.sel(state=keep, regressor=reg)


def same_loop_runs(design: FlightDesign, ds_lin: xr.Dataset, t_final: float) -> dict:
    """The adaptive loop under the severe failure from t = 0 and :data:`SQUARE` on each of :data:`PLANTS`.

    ``ds_lin`` is the design model's run. The linearisations (:func:`linearised_case`) fly in the linear
    simulator (restricted to the design's states by :func:`design_view`), the B747 on JSBSim.
    """

    def linear(which: str) -> xr.Dataset:
        case = linearised_case(design, which, SEVERE, 0.0)
        return design_view(simulate(case.loop, SQUARE, list(case.failures), t_final=t_final, dt=design.dt))

    return {"model": ds_lin, "short_period": linear("short_period"), "longitudinal": linear("longitudinal"),
            "b747": run_jsbsim(trimmed_plant(), design.adaptive, SQUARE, t_final, (0.0, SEVERE))}  # fmt: skip


def window_skill(design: FlightDesign, ds: xr.Dataset, failure: ParameterChange, theta_xc: Array,
                 starts: tuple[float, ...]) -> Array:  # fmt: skip
    """Per window start (rows) and state (columns): the RLAS's skill over the reference model alone,
    ``1 - ||x - x_rlas|| / ||x - x_m||`` (:attr:`vadapt.analysis.rlas.WindowPrediction.skill`)."""
    return np.array([_prediction(design, ds, failure, theta_xc, t1)[1].skill for t1 in starts])


def late_window_check(design: FlightDesign, runs: dict, failure: ParameterChange, theta_xc: Array) -> dict:
    """Figs 3-16/3-17: does the RLAS track the adaptive alpha at 80-85 s, and what stops it on the B747?

    ``runs`` are :func:`same_loop_runs`'. The window is started at :data:`LATE_STARTS` (the first is
    a command switch) on each plant. The cause is measured: how far the B747's alpha error is from
    the design model's and from its 4-state linearisation's over the window (``gap`` and
    ``gap_longitudinal``, relative to the B747's), and how far its adaptive gains are at 80 s from
    the design model run's (``theta_gap``, relative to that run's gain error). Returns those, the
    relative alpha mismatch per start on each plant (keys of :data:`PLANTS`), the RMS alpha
    errors (rad) and the summary ``row``.
    """

    def alpha_mismatch(ds: xr.Dataset, t1: float) -> float:
        pred = _prediction(design, ds, failure, theta_xc, t1)[1]
        return float(np.linalg.norm(pred.e_sim[:, 0] - pred.e_rlas[:, 0]) / np.linalg.norm(pred.e_sim[:, 0]))

    out: dict = {key: [alpha_mismatch(ds, t1) for t1 in LATE_STARTS] for key, ds in runs.items()}
    ad = runs["b747"]
    t = ad.time.values
    w = (t >= LATE_STARTS[0]) & (t <= LATE_STARTS[0] + WINDOW)

    def e_alpha(ds: xr.Dataset) -> Array:
        return (ds.x - ds.x_m).sel(state="alpha")[0].interp(time=t[w]).values

    e_b747 = e_alpha(ad)
    gap = {key: np.linalg.norm(e_b747 - e_alpha(runs[key])) / np.linalg.norm(e_b747)
           for key in ("model", "longitudinal")}  # fmt: skip
    theta_star = FailureCase(design.adaptive, (failure,)).theta_star
    th_b747, th_model = (ds.theta.sel(time=LATE_STARTS[0], method="nearest")[0].values
                         for ds in (ad, runs["model"]))  # fmt: skip
    th_gap = np.linalg.norm(th_b747 - th_model) / np.linalg.norm(th_model - theta_star)
    verdict = "reproduced" if min(out["b747"]) < TRACKS else "NOT reproduced"
    pct = lambda xs: ", ".join(f"{x:.0%}" for x in xs)  # noqa: E731
    rms = lambda e: np.sqrt(np.mean(e**2))  # noqa: E731
    starts = ", ".join(f"{s:g}" for s in LATE_STARTS)
    row = (
        "figs 3-16/3-17 (80-85 s): does the RLAS track the adaptive alpha response? (relative alpha mismatch "
        "||alpha - alpha_rlas|| / ||alpha - alpha_m||)",
        "yes: the RLAS tracks the adaptive response well after the transients",
        f"{verdict} on the B747: {pct(out['b747'])} for window starts {starts} s. The same loop on the B747's "
        f"4-state linearisation (phugoid): {pct(out['longitudinal'])}; on its short-period linearisation: "
        f"{pct(out['short_period'])}; the design model in the linear simulator: {pct(out['model'])}",
        f"cause: mostly the phugoid, a linear mode the design model leaves out (not the window start): adding V "
        f"and theta to the linear model takes the {LATE_STARTS[0]:g} s mismatch from {out['short_period'][0]:.0%} "
        f"to {out['longitudinal'][0]:.0%}; the nonlinearity adds the rest (the B747's alpha error over "
        f"{LATE_STARTS[0]:g}-{LATE_STARTS[0] + WINDOW:g} s is {gap['longitudinal']:.0%} of its size away from the "
        f"4-state linearisation's, {gap['model']:.0%} from the design model's; RMS {rms(e_b747):.1e} rad on the "
        f"B747, {rms(e_alpha(runs['model'])):.1e} rad on the model), while the adaptive gains at "
        f"{LATE_STARTS[0]:g} s agree with the model run's (within {th_gap:.0%} of its gain error). Above 100 % "
        "the RLAS predicts alpha worse than the reference model alone (skill rows)",
    )
    return out | {"gap": float(gap["model"]), "gap_longitudinal": float(gap["longitudinal"]),
                  "theta_gap": float(th_gap), "rms_b747": float(rms(e_b747)),
                  "rms_model": float(rms(e_alpha(runs["model"]))), "row": row}  # fmt: skip


def _skill_rows(design: FlightDesign, runs: dict, failure: ParameterChange, theta_xc: Array, out_dir: Path,
                row) -> Path:  # fmt: skip
    """One row per plant of the RLAS's skill per window and state, and the figure of alpha's."""
    names = [str(s) for s in runs["model"].state.values]
    fig, ax = figure()
    ax = ax[0, 0]
    for key, ds in runs.items():
        sk = window_skill(design, ds, failure, theta_xc, SKILL_T1)
        cells = "; ".join(f"{t1:g} s: " + ", ".join(skill_text(v) for v in s) for t1, s in zip(SKILL_T1, sk,
                                                                                             strict=True))  # fmt: skip
        row(f"RLAS skill over the reference model alone, square wave, severe failure: {PLANTS[key]} "
            f"(per window start: {', '.join(names)})", "not printed (figs 3-14 to 3-17 compare by eye)", cells,
            f"skill = 1 - ||x - x_rlas|| / ||x - x_m|| over {WINDOW:g} s per state (1 exact, 0 no better than "
            "x = x_m, negative worse); the same law, failure and command on every plant; design theta_xc; "
            "windows up to 80 s start at a command switch")  # fmt: skip
        ax.plot(SKILL_T1, sk[:, 0], "o-", label=PLANTS[key], lw=1.2)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("window start t1 [s]")
    ax.set_ylabel("alpha skill: 1 - ||alpha - alpha_rlas|| / ||alpha - alpha_m|| [-]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return save(fig, out_dir, "fig3-16_skill", "B747: what the RLAS adds to the reference model, alpha, "
                "per 5 s window, square wave, severe failure")  # fmt: skip


def _square_wave(design: FlightDesign, fail0: ParameterChange, theta_xc: Array, ds_lin: xr.Dataset, out_dir: Path,
                 row) -> list[Path]:  # fmt: skip
    """Figs 3-12 to 3-17, the RLAS mismatch per window, and the phugoid's effect on q."""
    figs = []
    same = same_loop_runs(design, ds_lin, T_SQUARE)
    runs = {"nominal": run_jsbsim(trimmed_plant(), design.nominal, SQUARE, T_SQUARE, (0.0, SEVERE)),
            "adaptive": same["b747"]}  # fmt: skip
    ad = runs["adaptive"]
    t = ad.time.values
    for name, ds in runs.items():
        row(f"square wave, severe failure from t = 0: {name} loop",
            "unstable" if name == "nominal" else "adequate model following after ~5 s", _outcome(ds, 5.0),
            f"alpha command: amplitude {SQUARE.amplitude} rad (magnitudes 25-100 %), period {SQUARE.period} s, "
            f"seed {SQUARE.seed}")  # fmt: skip
    states = (("alpha", "alpha - alpha_trim [rad]"), ("q", "q [rad/s]"))
    for num, (state, ylabel) in zip(("3-12", "3-13"), states, strict=True):
        figs.append(_plot(out_dir, f"fig{num}", f"Fig {num} (B747): {state}, square wave, severe failure",
                          ylabel, [(t, ad.x_m.sel(state=state)[0], "k--", "reference model"),
                                   (t, runs["nominal"].x.sel(state=state)[0], ":", "nominal (until it departs)"),
                                   (t, ad.x.sel(state=state)[0], "-", "adaptive")]))  # fmt: skip
    per_state = []
    for t1, nums in ((0.0, ("3-14", "3-15")), (80.0, ("3-16", "3-17"))):
        level, pred = _prediction(design, ad, fail0, theta_xc, t1)
        win = ad.isel(scenario=0).sel(time=pred.time)
        x_rlas = win.x_m.values + pred.e_rlas  # the RLAS's x: reference plus its error
        for j, (num, (state, ylabel)) in enumerate(zip(nums, states, strict=True)):
            per_state.append(
                f"{t1:g}-{t1 + WINDOW:g} s {state}: "
                f"{np.linalg.norm(pred.e_sim[:, j] - pred.e_rlas[:, j]) / np.linalg.norm(pred.e_sim[:, j]):.1%}"
            )
            figs.append(_plot(out_dir, f"fig{num}", f"Fig {num} (B747): {state}, {t1:g}-{t1 + WINDOW:g} s, RLAS at "
                              f"delta_c = {level:.4f} rad", ylabel,
                              [(win.time, win.x_m.sel(state=state), "k--", "reference model"),
                               (win.time, x_rlas[:, j], "-.", "RLAS + reference"),
                               (win.time, win.x.sel(state=state), "-", "adaptive (JSBSim)")]))  # fmt: skip
    row("RLAS vs JSBSim per state, figs 3-14 to 3-17: ||x - x_rlas|| / ||x - x_m||",
        "transient at 0-5 s (frequency right); close at 80-85 s, q offset from the phugoid", "; ".join(per_state),
        "design theta_xc; RLAS at the window's command level, started from the JSBSim state")  # fmt: skip
    row(*late_window_check(design, same, fail0, theta_xc)["row"])
    figs.append(_skill_rows(design, same, fail0, theta_xc, out_dir, row))
    for label, ds in (("JSBSim B747", ad), ("linear design model", ds_lin)):
        row(f"RLAS vs {label}, square wave: ||e - e_rlas|| / ||e|| (RMS ||e - e_rlas||) over {WINDOW:g} s",
            "RLAS frequency right at 0-5 s, tracks closely at 80-85 s",
            "; ".join(_mismatch(design, ds, fail0, theta_xc, t1) for t1 in MISMATCH_T1),
            "e = [alpha, q, e_I] - model (rad, rad/s, rad s); design theta_xc; RLAS at the window's command level "
            "from the trajectory's state (2.6); each window starts at a command switch")  # fmt: skip
    q_lin = ds_lin.x.sel(state="q")[0].interp(time=t).values
    resid = ad.x.sel(state="q")[0].values - q_lin
    keep = t >= 10.0
    w_q = _dominant_frequency(t[keep], resid[keep])
    w_v = _dominant_frequency(t[keep], ad.airspeed[0].values[keep])
    ph_open = modes_json(design.linear)["phugoid"]["omega_n"]
    ph_loop = closed_loop_phugoid(design)
    row("phugoid seen in q (fig 3-13): periodogram peak of q(JSBSim) - q(design model) and of V, 10-100 s",
        "omega_n = 0.122 rad/s, cycle 51.5 s, agrees with the oscillation in q",
        f"q difference: {w_q:.3f} rad/s, V: {w_v:.3f} rad/s; phugoid of the linearised model {ph_open:.3f} rad/s "
        f"open loop, {ph_loop.omega_n:.3f} rad/s (zeta {ph_loop.zeta:.3f}) with the LQ-PI alpha loop",
        f"RMS of the q difference {np.sqrt(np.mean(resid[keep] ** 2)):.1e} rad/s; under two cycles in the record; "
        "holding alpha moves the phugoid towards sqrt(2) g / V = "
        f"{np.sqrt(2) * 9.80665 / design.trim.airspeed_mps:.3f} rad/s")  # fmt: skip
    figs.append(_plot(out_dir, "fig3-13_phugoid", "B747: the phugoid in q, square wave, severe failure (adaptive)",
                      "q [rad/s]", [(t, q_lin, "--", "design model (no phugoid)"), (t, ad.x.sel(state="q")[0], "-",
                                    "JSBSim"), (t, resid, "k-", "difference")]))  # fmt: skip
    figs.append(
        _plot(
            out_dir,
            "fig3-13_airspeed",
            "B747: airspeed, square wave, severe failure (adaptive)",
            "V - V_trim [m/s]",
            [(t, ad.airspeed[0] - design.trim.airspeed_mps, "-", "JSBSim")],
        )
    )
    return figs


def _step_check(design: FlightDesign, fail0: ParameterChange, row) -> None:
    """Theorem 2.2 on both plants: constant command, severe failure from t = 0, windows after the step."""
    est = estimate_theta_xc(FailureCase(design.adaptive, (fail0,)), STEP.value, dt=0.01)
    runs = {
        "JSBSim B747": run_jsbsim(trimmed_plant(), design.adaptive, STEP, T_STEP, (0.0, SEVERE)),
        "linear design model": simulate(design.adaptive, STEP, [fail0], t_final=T_STEP, dt=design.dt),
    }
    for label, ds in runs.items():
        row(f"RLAS vs {label}, constant delta_c = {STEP.value} rad: ||e - e_rlas|| / ||e|| (RMS ||e - e_rlas||) "
            f"over {WINDOW:g} s", "converges to the RLAS (Theorem 2.2)",
            "; ".join(_mismatch(design, ds, fail0, est.theta_xc, t1) for t1 in STEP_T1),
            f"theta_xc = {_fmt(est.theta_xc)} (estimate_theta_xc); on JSBSim e keeps a residual the RLAS cannot "
            "have (phugoid, nonlinearity), so the relative mismatch grows as e decays")  # fmt: skip


def reproduce(out_dir: Path) -> tuple[list[SummaryRow], list[Path]]:
    """Run 3.5-3.7 on the B747; write figures to ``out_dir``; return summary rows and figures."""
    out_dir = Path(out_dir)
    rows: list[SummaryRow] = []

    def row(quantity: str, thesis: str, computed: str, notes: str = "") -> None:
        rows.append(SummaryRow(SECTION, quantity, thesis, computed, notes))

    plant = trimmed_plant()
    design = make_design(plant)
    _identification_rows(plant, design, row)
    fail0 = design.failure(SEVERE, 0.0)
    ds_lin = simulate(design.adaptive, SQUARE, [fail0], t_final=T_SQUARE, dt=design.dt)
    theta_xc = theta_xc_readout(FailureCase(design.adaptive, (fail0,)), ds_lin, T_SQUARE)[:, :3]
    _design_rows(design, fail0, theta_xc, row)
    figs = _doublets(design, plant, out_dir, row)
    figs += _square_wave(design, fail0, theta_xc, ds_lin, out_dir, row)
    _step_check(design, fail0, row)
    return rows, figs
