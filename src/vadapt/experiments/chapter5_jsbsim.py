"""Chapter 5's reconfigurable controller on the nonlinear aircraft: JSBSim's B747 with 10 effectors.

The thesis shows its adaptive control allocation (5.4), (5.11)-(5.14) on a linear model only. Here
the same loops are built from the B747's identified 5-state model
(:func:`vadapt.plants.jsbsim_transport.identified_transport`, then :mod:`vadapt.scenario.transport`'s
``nominal_loop``, ``adaptive_loop`` with and without TSH, ``fixed_allocation_loop``), flown on JSBSim
(:func:`vadapt.sim.jsbsim_loop.run_jsbsim`, physical failures of
:mod:`vadapt.plants.jsbsim_effectors`) and, as the linear-model prediction, on the identified model in
the linear simulator under the same failures in (5.1)'s words
(:func:`vadapt.plants.jsbsim_transport.linear_failure`).

Cases (failure at :data:`T_FAIL`): the thesis's four failure classes with chapter 5's doublets
(:data:`CASES`: elevator half locked at 20 % up, left aileron locked 40 % down, left outboard engine
out, elevator half hard over at its upper stop, trailing edge up) and both rudder halves jammed at
50 % of their travel under chapter 5's allocation manoeuvre (E, A, R doublets, four 15 s cycles).
A loop *tracks* when it does not diverge and ``RMS ||e|| < 0.5 RMS ||x_m||`` over the last manoeuvre
(``e = x - x_m`` over ``alpha, q, beta, p, r``): the second doublet (16-30 s), or the last cycle of the
allocation manoeuvre, as chapter 5's allocation comparison.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
import xarray as xr

from vadapt.analysis.rlas import predict_window, rlas, skill_text, theta_xc_readout
from vadapt.control.commands import Command, Doublets, Schedule
from vadapt.errors import MatchingError, ModelError
from vadapt.experiments.chapter5 import ALLOC_CYCLE, ALLOC_T_FINAL, RECOVERY_LIMIT, allocation_command
from vadapt.experiments.summary import SummaryRow
from vadapt.models.validation import Array
from vadapt.plants.failures import ParameterChange, failure_event
from vadapt.plants.jsbsim_effectors import EffectorFailure, JSBSimEffectorPlant
from vadapt.plants.jsbsim_transport import identified_transport, linear_failure
from vadapt.plants.transport_aircraft import TransportModel
from vadapt.plotting import figure, save
from vadapt.scenario.jsbsim import trimmed
from vadapt.scenario.transport import adaptive_loop, fixed_allocation_loop, nominal_loop
from vadapt.sim.case import FailureCase
from vadapt.sim.closed_loop import ClosedLoop
from vadapt.sim.jsbsim_loop import run_jsbsim
from vadapt.sim.simulate import simulate

SECTION = "Chapter 5 on JSBSim's B747 (6-DoF, 10 effectors)"
AIRCRAFT, MACH, ALTITUDE_M = "B747", 0.3, 1000.0
T_FAIL = 6.0  # s
T_DOUBLETS = 30.0  # s
SECOND_DOUBLET = 10.0  # s after the first (chapter 5's doublets at 6 s and 16 s)
DT_LINEAR = 0.01  # s, the linear prediction's step (chapter 5's)


@dataclass(frozen=True)
class Case:
    """One failure case: its effector failures (all at :data:`T_FAIL`) and the pilot's doublets."""

    label: str
    failures: tuple[EffectorFailure, ...]
    channel: str | None  # pilot input of the doublets; None: chapter 5's allocation manoeuvre
    amplitude: float = 0.1


CASES = (
    Case("failure 1: left elevator half (e1) locked at 20 % of its upward travel",
         (EffectorFailure("e1", "lock", fraction=-0.2),), "E"),
    Case("failure 2: left aileron (a1) locked at 40 % of its downward travel",
         (EffectorFailure("a1", "lock", fraction=0.4),), "A"),
    Case("failure 3: left outboard engine (t1) out", (EffectorFailure("t1", "engine_out"),), "R", 0.3),
    Case("failure 4: left elevator half (e1) hard over at its upper-deflection stop",
         (EffectorFailure("e1", "hardover", fraction=-1.0),), "E"),
    Case("rudder jam: both rudder halves (r1, r2) locked at 50 % of their travel",
         (EffectorFailure("r1", "lock", fraction=0.5), EffectorFailure("r2", "lock", fraction=0.5)), None),
)  # fmt: skip
LOOPS = ("nominal", "fixed allocation", "adaptive", "adaptive + TSH")


@cache
def design() -> tuple[JSBSimEffectorPlant, TransportModel]:
    """A trimmed B747 (read only: its identification) and chapter 5's model of it."""
    plant = trimmed(AIRCRAFT, MACH, ALTITUDE_M, effectors=True)
    return plant, identified_transport(plant)


def loops(model: TransportModel) -> dict[str, ClosedLoop]:
    """The loops of :data:`LOOPS`, built as chapter 5 builds them."""
    return {"nominal": nominal_loop(model), "fixed allocation": fixed_allocation_loop(model),
            "adaptive": adaptive_loop(model, tsh=False), "adaptive + TSH": adaptive_loop(model, tsh=True)}  # fmt: skip


def command(model: TransportModel, case: Case) -> tuple[Command | Schedule, float]:
    """The case's command and horizon (s)."""
    if case.channel is None:
        return allocation_command(model), ALLOC_T_FINAL
    doublets = Doublets(case.amplitude, 2.0, (T_FAIL, T_FAIL + SECOND_DOUBLET), model.command_names.index(case.channel))
    return doublets, T_DOUBLETS


@dataclass(frozen=True)
class Flown:
    """One case flown by the loops of :func:`fly`: JSBSim and the linear prediction (one Dataset per
    loop), and the failure of the identified model (5.1)."""

    case: Case
    jsbsim: dict[str, xr.Dataset]
    linear: dict[str, xr.Dataset]
    event: ParameterChange


def fly(case: Case, names: tuple[str, ...] = LOOPS) -> Flown:
    """The case under each loop of ``names`` (:data:`LOOPS`), on JSBSim (a fresh trimmed aircraft per
    flight) and on the identified model."""
    if unknown := [n for n in names if n not in LOOPS]:
        raise ModelError(f"no loop named {', '.join(map(repr, unknown))}: the loops are {', '.join(map(repr, LOOPS))}")
    plant, model = design()
    cmd, t_final = command(model, case)
    event = failure_event(model, T_FAIL, *(linear_failure(model, plant, f) for f in case.failures), label=case.label)
    physical = [(T_FAIL, f) for f in case.failures]
    on_jsbsim, on_model = {}, {}
    for name, loop in loops(model).items():
        if name not in names:
            continue
        aircraft = trimmed(AIRCRAFT, MACH, ALTITUDE_M, effectors=True)
        on_jsbsim[name] = run_jsbsim(aircraft, loop, cmd, t_final, None, physical)
        on_model[name] = simulate(loop, cmd, [event], t_final=t_final, dt=DT_LINEAR)
    return Flown(case, on_jsbsim, on_model, event)


def tracking(ds: xr.Dataset, case: Case) -> dict[str, float | bool]:
    """Over the last manoeuvre (the second doublet to the end; the last cycle of the allocation
    manoeuvre): ``rms`` = RMS ||e|| (rad, rad/s), ``relative`` = that / RMS ||x_m||, ``tracks`` (below
    :data:`RECOVERY_LIMIT`, not diverged); from the failure on: ``beta_max`` = max |beta - beta_m| (rad),
    ``diverged_s`` (NaN if not)."""
    t = ds.time.values
    start = ALLOC_T_FINAL - ALLOC_CYCLE if case.channel is None else T_FAIL + SECOND_DOUBLET
    e = (ds.x - ds.x_m)[0].values
    ok = np.isfinite(e).all(axis=1)
    w = (t >= start - 1e-9) & ok
    rms = np.sqrt(np.mean(np.sum(e[w] ** 2, axis=1))) if w.any() else np.nan
    rel = rms / np.sqrt(np.mean(np.sum(ds.x_m[0].values[t >= start - 1e-9] ** 2, axis=1)))
    diverged = bool(int(ds.diverged[0]))
    beta = np.abs(e[(t >= T_FAIL) & ok, list(ds.state.values).index("beta")])
    t_div = float(ds.t_diverged[0]) if diverged else float("nan")
    return {"rms": float(rms), "relative": float(rel), "tracks": bool(not diverged and rel < RECOVERY_LIMIT),
            "beta_max": float(beta.max()), "diverged_s": t_div}  # fmt: skip


def _cell(m: dict) -> str:
    if np.isfinite(m["diverged_s"]):
        return f"diverged at {m['diverged_s']:.1f} s"
    verdict = "tracks" if m["tracks"] else "does not track"
    return f"{verdict} ({m['relative']:.2f}, RMS ||e|| {m['rms']:.2g}; max |beta - beta_m| {m['beta_max']:.3f} rad)"


def rows(flown: Flown) -> list[SummaryRow]:
    """Per loop: the JSBSim result beside the linear-model prediction."""
    out = []
    window = ("the last 15 s cycle" if flown.case.channel is None
              else f"the second doublet on ({T_FAIL + SECOND_DOUBLET:g}-{T_DOUBLETS:g} s)")  # fmt: skip
    for name in LOOPS:
        ds = flown.jsbsim[name]
        nl, lin = tracking(ds, flown.case), tracking(flown.linear[name], flown.case)
        speed = np.asarray(ds.airspeed[0].values)
        speed = speed[np.isfinite(speed)]
        airspeed = f", airspeed {speed[0]:.0f} -> {speed[-1]:.0f} m/s" if flown.case.channel is None else ""
        out.append(SummaryRow(SECTION, f"{flown.case.label}: {name}", "not shown (linear model only)",
                              f"JSBSim: {_cell(nl)}{airspeed}; linear prediction: {_cell(lin)}",
                              f"RMS ||e|| / RMS ||x_m|| over {window}, tracks below {RECOVERY_LIMIT}; e over alpha, "
                              f"q, beta, p, r (rad, rad/s); failure at {T_FAIL:g} s"))  # fmt: skip
    return out


#: RLAS windows after each failure (s): after the second doublet (the command back at 0), and the end
#: of the last allocation cycle's quiet part for the rudder jam; window lengths (s).
RLAS_T1, RLAS_WINDOW = (20.0, 24.0), 5.0
JAM_RLAS_T1, JAM_RLAS_WINDOW = (ALLOC_T_FINAL - 3.0,), 3.0


def rlas_skill(flown: Flown) -> dict[str, Array]:
    """The RLAS (2.15) of the adaptive allocation (no TSH) after the case's failure, started from each
    flight at each window (2.6): per window (rows) and state (columns), its skill over the reference
    model alone, ``1 - ||x - x_rlas|| / ||x - x_m||``, on JSBSim and on the linear prediction.

    The RLAS is the identified model's under the failure (5.1), at the command level of the window's
    start, with ``theta_xc = Theta_x(t1) - Theta_x*`` read from the linear prediction's run (fig 2-1's
    read-out). Raises :class:`~vadapt.errors.MatchingError` where the failed model has no ideal gains.
    """
    loop = loops(design()[1])["adaptive"]
    case = FailureCase(loop, (flown.event,))
    starts, window = (JAM_RLAS_T1, JAM_RLAS_WINDOW) if flown.case.channel is None else (RLAS_T1, RLAS_WINDOW)
    lin = flown.linear["adaptive"]
    out = {}
    for where, ds in (("JSBSim", flown.jsbsim["adaptive"]), ("linear", lin)):
        skill = []
        for t1 in starts:
            r_c = ds.r.sel(time=t1, method="nearest")[0].values
            model = rlas(case, r_c, theta_xc=theta_xc_readout(case, lin, t1)[:, : loop.law.n])
            skill.append(predict_window(model, ds, case.theta_star, t1, window).skill)
        out[where] = np.array(skill)
    return out


def rlas_row(flown: Flown) -> SummaryRow:
    """The RLAS skill after the case's failure, JSBSim beside the linear prediction."""
    starts, window = (JAM_RLAS_T1, JAM_RLAS_WINDOW) if flown.case.channel is None else (RLAS_T1, RLAS_WINDOW)
    names = ", ".join(str(s) for s in flown.linear["adaptive"].state.values)
    try:
        skill = rlas_skill(flown)
    except MatchingError as exc:
        cells = f"no RLAS: {exc}"
    else:
        cells = "; ".join(f"{where}: " + "; ".join(f"{t1:g} s: " + ", ".join(skill_text(v) for v in row)
                                                   for t1, row in zip(starts, sk, strict=True))
                          for where, sk in skill.items())  # fmt: skip
    return SummaryRow(SECTION, f"{flown.case.label}: RLAS skill over the reference model alone, adaptive allocation "
                      f"(per window start: {names})", "not shown", cells,
                      f"1 - ||x - x_rlas|| / ||x - x_m|| over {window:g} s (1 exact, 0 no better than x = x_m); "
                      "RLAS of the identified model under the failure, theta_xc read from the linear run")  # fmt: skip


T_SIDESLIP = 120.0  # s, the engine-out sideslip check's horizon
SIDESLIP_WINDOWS = 30.0  # s


def sideslip_after_engine_out() -> dict[str, list[float]]:
    """Failure 3 (left outboard engine out at :data:`T_FAIL`, its rudder doublets) flown for
    :data:`T_SIDESLIP` on JSBSim by the fixed-gain loop (``nominal``, ``K_nom``) and the adaptive
    allocation (with and without TSH): max ``|beta - beta_m|`` (rad) per :data:`SIDESLIP_WINDOWS` s,
    from the failure on (the last window is what is left of the horizon)."""
    model = design()[1]
    case = CASES[2]
    cmd, _ = command(model, case)
    out = {}
    for name in ("nominal", "adaptive", "adaptive + TSH"):
        aircraft = trimmed(AIRCRAFT, MACH, ALTITUDE_M, effectors=True)
        ds = run_jsbsim(aircraft, loops(model)[name], cmd, T_SIDESLIP, None, [(T_FAIL, f) for f in case.failures])
        t = ds.time.values
        beta = np.abs((ds.x - ds.x_m).sel(state="beta")[0].values)
        edges = np.arange(T_FAIL, T_SIDESLIP, SIDESLIP_WINDOWS)
        out[name] = [float(np.nanmax(beta[(t >= a) & (t < a + SIDESLIP_WINDOWS)])) for a in edges]
        out[name + " diverged"] = [float(int(ds.diverged[0]))]
    return out


def sideslip_row(check: dict[str, list[float]]) -> SummaryRow:
    """The acceptance row: does the adaptive allocation keep sideslip bounded after an engine out where
    the fixed-gain loop does not?"""
    cells = "; ".join(f"{name}: {', '.join(f'{v:.4f}' for v in check[name])}"
                      for name in ("nominal", "adaptive", "adaptive + TSH"))  # fmt: skip
    nom, ad = check["nominal"], check["adaptive"]
    diverged = any(check[f"{n} diverged"][0] for n in ("nominal", "adaptive", "adaptive + TSH"))
    verdict = ("the adaptive allocation regulates sideslip (max |beta - beta_m| "
               f"{ad[-1]:.4f} rad in the last window); the fixed-gain loop keeps it bounded (no divergence in "
               f"{T_SIDESLIP:g} s) but does not regulate it ({min(nom):.3f}-{max(nom):.3f} rad)"
               if not diverged and ad[-1] < 0.1 * min(nom) else "see the numbers")  # fmt: skip
    quantity = (
        f"after the left outboard engine out: max |beta - beta_m| (rad) per {SIDESLIP_WINDOWS:g} s from "
        f"{T_FAIL:g} s to {T_SIDESLIP:g} s, JSBSim"
    )
    return SummaryRow(SECTION, quantity, "not shown (linear model only)",
                      f"{cells}. {verdict}", "failure 3's rudder doublets (6 s, 16 s), then no command; the 5-state "
                      "design has no bank-angle or airspeed loop")  # fmt: skip


def _figure(flown: Flown, out_dir: Path, name: str) -> Path:
    fig, ax = figure(2, 1, height=2.8)
    for loop, style in zip(LOOPS, ("C3", "C1", "C0", "C2"), strict=True):
        for label, runs, ls in (("JSBSim", flown.jsbsim, "-"), ("linear", flown.linear, "--")):
            ds = runs[loop]
            e = np.linalg.norm((ds.x - ds.x_m)[0].values, axis=1)
            ax[0, 0].plot(ds.time, e, ls, color=style, lw=1.0, label=f"{loop} ({label})")
            ax[1, 0].plot(ds.time, ds.x.sel(state="beta")[0], ls, color=style, lw=1.0)
    ax[0, 0].set_ylabel("||x - x_m|| [rad, rad/s]")
    ax[1, 0].set_ylabel("beta [rad]")
    ax[1, 0].set_xlabel("time [s]")
    for a in ax[:, 0]:
        a.grid(True, alpha=0.3)
    ax[0, 0].legend(fontsize=6, ncol=2)
    return save(fig, out_dir, name, f"B747 on JSBSim (solid) and its identified model (dashed): {flown.case.label}")


def reproduce(out_dir: Path) -> tuple[list[SummaryRow], list[Path]]:
    """Fly every case; write one figure per case; return summary rows and figures."""
    out_dir = Path(out_dir)
    plant, model = design()
    K = nominal_loop(model).law.nominal.K_x
    summary = [SummaryRow(SECTION, "identified model, K_nom and reference model (5.3), Appendix A's construction",
                          "Appendix A (the thesis's transport)",
                          f"A_m eigenvalues {', '.join(f'{z:.3g}' for z in np.linalg.eigvals(model.reference.A_m))}; "
                          f"max |K_nom_x| {np.abs(K).max():.3g}; trim throttle {plant.trim_positions[0]:.3f}",
                          "the 5-state model identified at trim (phi left out); A_m = A_p with -p, -r rows, B_m "
                          "from B_p B_a; Gamma_i and Q Appendix A's")]  # fmt: skip
    figs = []
    for k, case in enumerate(CASES):
        flown = fly(case)
        summary += [*rows(flown), rlas_row(flown)]
        figs.append(_figure(flown, out_dir, f"fig5-jsbsim-{k + 1}"))
    summary.append(sideslip_row(sideslip_after_engine_out()))
    return summary, figs
