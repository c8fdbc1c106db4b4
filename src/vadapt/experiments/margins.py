"""Stability margins at the plant input: the thesis's section 3.4 severe case and the transport.

Not in the thesis: the time-delay margin of the adaptive loop linearised about its RLAS operating
point (:mod:`vadapt.analysis.margins`, docs/margins.md), against a scale factor on the adaptation
gain Gamma (0.01x to 100x) and against the severity of the failure, beside the nominal LQ loop's;
and the simulated margins (the simulator's exact input delay, bisected over batches of delays):
about the asymptote (local, which tests the linearisation) and from rest (the scenario as written).
"""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path

import control as ct
import numpy as np

from vadapt.analysis.margins import (
    converged_gains,
    from_rest_delay_margin,
    local_delay_margin,
    loop_margins,
    loop_transfer,
    predicted_margins,
)
from vadapt.analysis.rlas import estimate_theta_xc, rlas
from vadapt.control.law import adaptive_law
from vadapt.experiments.chapter3 import example_path, load_example
from vadapt.experiments.summary import SummaryRow
from vadapt.plotting import figure, save
from vadapt.scenario import Scenario, example, load_scenario, parse_scenario
from vadapt.sim.case import FailureCase
from vadapt.sim.closed_loop import closed_loop

SECTION3 = "Chapter 3: predicted stability margins at the plant input (3.4 severe case)"
SECTION5 = "Chapter 5: predicted stability margins at the plant input (transport, failure 1)"
GAMMA_SCALES = np.logspace(-2, 2, 41)
#: Scales at which theta_xc is re-iterated by simulation (fig 2-1) for the trade-off figure.
ITERATED_SCALES = (0.1, 1.0, 10.0, 100.0)
#: Scales at which the delay margins are also simulated (local and from rest).
SIMULATED_SCALES = (0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0)
#: Resolution of the simulated margins in the trade-off figure (a fraction of the predicted margin).
SIMULATED_RESOLUTION = 0.01
SEVERITIES = np.linspace(0.0, 1.0, 21)
ITERATED_SEVERITIES = (0.25, 0.5, 0.75, 1.0)


def scaled_gamma(case: FailureCase, scale: float) -> FailureCase:
    """``case`` with the adaptation gain ``Gamma_omega`` multiplied by ``scale`` (``P`` unchanged: same ``Q``)."""
    law = case.loop.law
    gains = replace(law.gains, Gamma_omega=law.gains.Gamma_omega * scale)
    return case.with_loop(closed_loop(case.loop.plant, adaptive_law(law.reference, gains, law.nominal,
                                                                    law.saturation)))  # fmt: skip


def at_severity(severity: float) -> Scenario:
    """The 3.4 scenario with its failure scaled: ``lambda = 1 + severity (lambda_severe - 1)``, ``d_trm`` likewise
    (0: no failure, 1: the severe failure)."""
    data = tomllib.loads(example_path().read_text())
    fail = data["failures"][0]
    for key in ("lambda_alpha", "lambda_q", "lambda_delta"):
        fail[key] = 1.0 + severity * (fail[key] - 1.0)
    fail["d_trm"] = severity * fail["d_trm"]
    return parse_scenario(data, name=f"severity {severity:g}")


def _delay(case: FailureCase, dc: float, theta_xc) -> float:
    """The adaptive loop's predicted delay margin (s); 0 when the undelayed loop is unstable."""
    mg = predicted_margins(case, dc, theta_xc).adaptive
    return float(mg.delay_margin_s) if mg.stable else 0.0


def _nominal_delay(case: FailureCase, dc: float) -> float:
    mg = loop_margins(loop_transfer(case, dc, adaptive=False), "nominal")
    return float(mg.delay_margin_s) if mg.stable else 0.0


def reproduce(out_dir: Path) -> tuple[list[SummaryRow], list[Path]]:
    """The margin rows and the trade-off figures; returns summary rows and figure paths."""
    sc = load_example()
    dc = sc.rlas.delta_c[0]
    est = estimate_theta_xc(sc.case, dc, dt=sc.dt)
    mg = predicted_margins(sc.case, dc, est.theta_xc)
    a = mg.adaptive
    rows: list[SummaryRow] = []
    figs: list[Path] = []
    eig = rlas(sc.case, dc, theta_xc=est.theta_xc).eigenvalues
    pole_err = float(np.abs(np.sort_complex(a.poles) - np.sort_complex(eig)).max())
    w, tau = a.crossover_rad_s, a.delay_margin_s
    residual = abs(1.0 + complex(mg.loop(1j * w)) * np.exp(-1j * w * tau))
    num, den = ct.pade(tau, 14)
    pade_poles = ct.feedback(ct.series(ct.tf(num, den), mg.loop), 1).poles()
    pade_re = float(pade_poles[np.argmin(np.abs(pade_poles - 1j * w))].real)
    lower, upper = a.gain_margin_range_db
    side = "a gain reduction" if a.gain_margin_db < 0 else "a gain increase"
    other = ("no upper limit" if upper is None else f"upper limit {upper:.2f} dB") if a.gain_margin_db < 0 else (
        "no lower limit" if lower is None else f"lower limit {lower:.2f} dB")  # fmt: skip
    rows.append(SummaryRow(
        SECTION3, "adaptive loop: time-delay margin [s], phase margin [deg] at the gain crossover [rad/s], "
        "gain margin [dB]", "not in the thesis",
        f"{tau:.4f} s; {a.phase_margin_deg:.2f} deg at {w:.4f} rad/s; {a.gain_margin_db:.2f} dB at "
        f"{a.phase_crossover_rad_s:.4f} rad/s ({side}; {other})",
        f"linearised at delta_c = {dc} rad, theta_xc iterated = {np.round(est.theta_xc, 4).tolist()}; undelayed "
        f"closed-loop poles = RLAS (2.15) eigenvalues to {pole_err:.1e} 1/s; exact delay at the margin: "
        f"|1 + L(jw) e^(-jw tau)| = {residual:.1e}, 14th-order Pade pole real part {pade_re:.1e} 1/s"))  # fmt: skip
    zero = predicted_margins(sc.case, dc).adaptive
    rows.append(SummaryRow(
        SECTION3, "adaptive loop with theta_xc = 0: time-delay margin [s]", "not in the thesis",
        f"{zero.delay_margin_s:.4f} s ({zero.phase_margin_deg:.2f} deg at {zero.crossover_rad_s:.4f} rad/s)",
        "the operating point matters: theta_xc moves the margin as it moves the RLAS modes"))  # fmt: skip
    loc = local_delay_margin(sc.case, dc, est.theta_xc, dt=sc.dt, tau_guess=tau)
    rest = from_rest_delay_margin(sc, tau_guess=tau)
    rows.append(SummaryRow(
        SECTION3, "adaptive loop: simulated time-delay margin [s], local (about the asymptote) and from rest",
        "not in the thesis",
        f"local {loc.margin_s:.4f} s ({100 * (loc.margin_s / tau - 1):+.2f} % vs predicted {tau:.4f} s); from rest "
        f"{rest.margin_s:.4f} s",
        f"exact input delay of whole steps of {loc.dt_s * 1e3:.3g} ms, bisected in {loc.runs} + {rest.runs} batched "
        "runs of 16 delays; local: a perturbation of the asymptote decays; from rest: the scenario (square wave, "
        "100 s) stays bounded and its error stops growing; the RLAS margin is local (docs/margins.md)"))  # fmt: skip
    before = loop_margins(loop_transfer(FailureCase(sc.loop), dc, adaptive=False), "nominal")
    pole = float(mg.nominal.poles.real.max())
    rows.append(SummaryRow(
        SECTION3, "nominal LQ loop alone: time-delay margin [s]", "unstable under the severe failure",
        f"under the failure: unstable (closed-loop pole {pole:+.4f} 1/s), no margin; before it: "
        f"{before.delay_margin_s:.4f} s, phase margin {before.phase_margin_deg:.2f} deg at "
        f"{before.crossover_rad_s:.4f} rad/s",
        "the LQ loop before the failure has Kalman's guaranteed margins (phase margin >= 60 deg)"))  # fmt: skip

    # --- trade-off: delay margin vs a scale on Gamma ---
    fixed = np.array([_delay(scaled_gamma(sc.case, s), dc, est.theta_xc) for s in GAMMA_SCALES])
    iterated = []
    for s in ITERATED_SCALES:
        scaled = scaled_gamma(sc.case, s)
        th = estimate_theta_xc(scaled, dc, dt=sc.dt, max_iter=4)
        iterated.append((s, _delay(scaled, dc, th.theta_xc), th.converged))
    sim_local, sim_rest = [], []
    for s in SIMULATED_SCALES:  # the same theta_xc as the predicted curve
        scaled = scaled_gamma(sc.case, s)
        guess = _delay(scaled, dc, est.theta_xc) or None
        res = SIMULATED_RESOLUTION
        sim_local.append(local_delay_margin(scaled, dc, est.theta_xc, dt=sc.dt, tau_guess=guess, resolution=res))
        sim_rest.append(from_rest_delay_margin(replace(sc, loop=scaled.loop), tau_guess=guess, resolution=res))
    fig, ax = figure(1, 2, width=11, height=4)
    ax0 = ax[0, 0]
    ax0.loglog(GAMMA_SCALES, fixed, "-", label="predicted, theta_xc of the 1x design")
    pts = [(s, d) for s, d, _ in iterated if d > 0]
    ax0.loglog([p[0] for p in pts], [p[1] for p in pts], "o", label="predicted, theta_xc re-iterated (fig 2-1)")
    for found, style, label in ((sim_local, "s", "simulated, local (about the asymptote)"),
                                (sim_rest, "^", "simulated, from rest (the scenario as written)")):  # fmt: skip
        pts = [(s, f.margin_s) for s, f in zip(SIMULATED_SCALES, found, strict=True) if 0 < f.margin_s < np.inf]
        ax0.loglog([p[0] for p in pts], [p[1] for p in pts], style, mfc="none", label=label)
    ax0.axhline(before.delay_margin_s, color="k", ls="--", lw=1,
                label=f"nominal LQ before the failure ({before.delay_margin_s:.3f} s)")  # fmt: skip
    ax0.set_xlabel("scale factor on Gamma [-]")
    ax0.set_ylabel("time-delay margin [s]")
    ax0.set_title("nominal LQ under the failure: unstable, no margin", fontsize=8)
    ax0.grid(True, which="both", alpha=0.3)
    ax0.legend(fontsize=7)

    # --- margin vs failure severity ---
    sev_fixed, sev_nom = [], []
    for s in SEVERITIES:
        case = at_severity(float(s)).case
        sev_fixed.append(_delay(case, dc, None))
        sev_nom.append(_nominal_delay(case, dc))
    sev_iter = []
    for s in ITERATED_SEVERITIES:
        case = at_severity(s).case
        sev_iter.append(_delay(case, dc, estimate_theta_xc(case, dc, dt=sc.dt, max_iter=4).theta_xc))
    ax1 = ax[0, 1]
    ax1.plot(SEVERITIES, sev_fixed, "-", label="adaptive, theta_xc = 0")
    ax1.plot(ITERATED_SEVERITIES, sev_iter, "o", label="adaptive, theta_xc iterated (fig 2-1)")
    ax1.plot(SEVERITIES, sev_nom, "k--", label="nominal LQ (0: unstable)")
    ax1.set_xlabel("failure severity [-] (0: none, 1: the 3.4 severe failure)")
    ax1.set_ylabel("predicted time-delay margin [s]")
    ax1.grid(True, alpha=0.3)
    ax1.legend(fontsize=7)
    figs.append(save(fig, out_dir, "margins_tradeoff",
                     f"Time-delay margin at the plant input, delta_c = {dc} rad: predicted and simulated vs Gamma "
                     "scale (severe failure); predicted vs failure severity"))  # fmt: skip
    lo, one, hi = (float(np.interp(np.log10(s), np.log10(GAMMA_SCALES), fixed)) for s in (0.01, 1.0, 100.0))
    rows.append(SummaryRow(
        SECTION3, "time-delay margin [s] vs scale on Gamma (0.01x, 1x, 100x)", "not in the thesis",
        f"theta_xc fixed: {lo:.4f}, {one:.4f}, {hi:.4f} s; theta_xc re-iterated: "
        + ", ".join(f"{s:g}x {d:.4f} s" + ("" if ok else " (not converged)") for s, d, ok in iterated),
        "figure margins_tradeoff.png; faster adaptation, smaller delay margin"))  # fmt: skip

    def ms(f) -> str:
        if f.margin_s == 0.0:
            return "none (the undelayed run fails the test)"
        return "none up to 20 s" if not np.isfinite(f.margin_s) else f"{f.margin_s:.4f} s"

    gaps = [abs(f.margin_s / p - 1) for f, p in zip(sim_local, (_delay(scaled_gamma(sc.case, s), dc, est.theta_xc)
                                                               for s in SIMULATED_SCALES), strict=True)
            if p > 0 and np.isfinite(f.margin_s)]  # fmt: skip
    rows.append(SummaryRow(
        SECTION3, "simulated time-delay margin [s] vs scale on Gamma (0.01x, 1x, 100x): local; from rest",
        "not in the thesis",
        f"local: {', '.join(ms(sim_local[SIMULATED_SCALES.index(s)]) for s in (0.01, 1.0, 100.0))}; from rest: "
        f"{', '.join(ms(sim_rest[SIMULATED_SCALES.index(s)]) for s in (0.01, 1.0, 100.0))}",
        f"{len(SIMULATED_SCALES)} scales, theta_xc of the 1x design, resolution {SIMULATED_RESOLUTION:.0%} of the "
        f"predicted margin; local vs predicted: largest gap {100 * max(gaps, default=np.nan):.2f} %; from rest "
        "at 0.01x-0.03x the undelayed loop's error still grows at the end of the 100 s run"))  # fmt: skip
    nom_loss = next((float(s) for s, d in zip(SEVERITIES, sev_nom, strict=True) if d == 0.0), None)
    rows.append(SummaryRow(
        SECTION3, "time-delay margin [s] vs failure severity (0 = none, 1 = severe)", "not in the thesis",
        f"adaptive (theta_xc = 0): {sev_fixed[0]:.4f} s at 0, {sev_fixed[-1]:.4f} s at 1; nominal: "
        f"{sev_nom[0]:.4f} s at 0, unstable from severity {nom_loss:g}" if nom_loss is not None else
        f"adaptive (theta_xc = 0): {sev_fixed[0]:.4f} s at 0, {sev_fixed[-1]:.4f} s at 1",
        "lambda = 1 + severity (lambda_severe - 1), d_trm = severity x 0.1 rad"))  # fmt: skip

    # --- chapter 5: the transport after failure 1, loop at a time and disk margin ---
    tp = load_scenario(example("transport_failure1"))
    dc5 = [0.0, 0.01, 0.0, 0.0]
    theta_eq5, why5 = converged_gains(tp.case, dc5, dt=tp.dt)  # rank(B Lambda) < m: Theta* leaves inputs free
    m5 = predicted_margins(tp.case, dc5, theta_eq=theta_eq5)
    sat5 = tp.loop.law.saturation
    u5 = m5.operating_input
    used5 = np.where(u5 >= 0.0, u5 / sat5.u_max, u5 / sat5.u_min)  # the fraction of the limit on its side
    nearest5 = tp.loop.plant.input_names[int(np.argmax(used5))]
    checked5 = "; ".join(part for part in (m5.saturation_note, why5) if part) or (
        "every input's limits checked at the command of the converged gains of the fig 2-1 run (Theta* does not fix "
        f"it): at most {used5.max():.0%} of a limit ({nearest5})"
    )
    a5, disk = m5.adaptive, m5.adaptive.disk
    worst = min(a5.crossovers, key=lambda c: c.delay_margin_s)
    nom5 = m5.nominal
    rows.append(SummaryRow(
        SECTION5, "adaptive loop (TSH inert inside the limits): time-delay margin [s], loop at a time and the same "
        "delay at every input; disk "
        "margin at all 10 inputs", "not in the thesis",
        f"{a5.delay_margin_s:.4f} s (channel {worst.channel}, {worst.frequency_rad_s:.3f} rad/s), the same delay "
        f"at every input {a5.delay_margin_all_inputs_s:.4f} s; disk alpha "
        f"{disk['alpha']:.3f}, {disk['gain_margin_db']:.2f} dB, {disk['phase_margin_deg']:.2f} deg at "
        f"{disk['frequency_rad_s']:.3f} rad/s; nominal: "
        + ("unstable" if not nom5.stable else f"{nom5.delay_margin_s:.4f} s, disk alpha {nom5.disk['alpha']:.3f}"),
        "delta_c = 0.01 on E (0.1 saturates the throttles at the operating point), theta_xc = 0; the "
        f"RLAS's 5 zero modes (rank B Lambda = 5 < 10) removed by minreal; {checked5}"))  # fmt: skip
    return rows, figs
