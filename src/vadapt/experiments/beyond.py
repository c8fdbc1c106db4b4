"""Beyond the thesis (its chapter 6 and the questions of chapter 1 and 2.5-2.7), on its aircraft.

One example of each, on the short-period aircraft of section 3.2 (severe failure of 3.4):

- automated Gamma/Q synthesis over an uncertainty box, verified on the worst corner
  (:mod:`vadapt.analysis.design`);
- the admissible set of ``theta_xc`` and the worst RLAS over it, beside the iterated value
  (:mod:`vadapt.analysis.theta_bounds`);
- predicted frequency content of ``delta_ad`` and ``e`` for a command envelope, against an
  actuator bandwidth and structural modes, checked against an FFT of a simulation
  (:mod:`vadapt.analysis.frequency`);
- section 2.7's angle and the convergence rate of the nonlinear terms (:mod:`vadapt.analysis.geometry`);

and the multi-input RLAS (docs/rlas.md) checked as Theorem 2.2 is, on the chapter-5 transport
after failure 1. Every assumption the thesis leaves open is in the rows' notes (docs/beyond.md).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vadapt.analysis.design import (
    UncertaintyBox,
    corner_margins,
    corner_theta_xc,
    synthesise,
    verify_design,
)
from vadapt.analysis.flying_qualities import get_spec, spec_for
from vadapt.analysis.frequency import (
    bode,
    command_response,
    frequency_check,
    settled_gain_error,
    transient_spectrum,
)
from vadapt.analysis.geometry import geometry
from vadapt.analysis.rlas import estimate_theta_xc, las_eigenvalues, mismatch_text, rlas, verify
from vadapt.analysis.theta_bounds import admissible_set, compare_with_iterated, worst_modes
from vadapt.control.commands import Constant, Schedule
from vadapt.experiments.chapter3 import load_example
from vadapt.experiments.summary import SummaryRow
from vadapt.plants.failures import ParameterChange
from vadapt.plants.short_period import ShortPeriodUncertainty, short_period_failure
from vadapt.plants.transport_aircraft import load_transport, thesis_failure
from vadapt.plotting import figure, save
from vadapt.scenario import Scenario
from vadapt.scenario.transport import adaptive_loop
from vadapt.sim.case import FailureCase
from vadapt.sim.simulate import simulate

SECTION = "Beyond the thesis: synthesis, theta_xc bounds, frequency content, 2.7 geometry, multi-input RLAS"
NOT_DONE = "left open (chapter 6)"

# The design example: severe-failure family of (3.1), command levels and spec (docs/beyond.md).
BOX_RANGES = {"lambda_alpha": (-1.0, 0.0), "lambda_delta": (0.5, 1.0)}
BOX_COMMANDS = (0.05, 0.15)
LAMBDA_Q, D_TRM = 0.9, 0.1
TAU_MAX = 2.0
# The frequency example: command envelope, actuator and structure (illustrative values).
LEVELS = (0.05, 0.1, 0.2)
STEP = 0.01
COMMAND_BANDWIDTH = 6.0
ACTUATOR_BANDWIDTH = 20.0
STRUCTURAL = (12.6, 31.4)
# The multi-input check: chapter-5 transport, failure 1, a small constant command (T, E, A, R).
TRANSPORT_COMMAND = (0.0, 0.05, 0.05, 0.02)
TRANSPORT_T1 = (6.5, 7.0, 8.0, 10.0, 14.0, 20.0, 30.0)
TRANSPORT_DT = 0.01


def _fmt(v, digits: int = 4) -> str:
    return "[" + ", ".join(f"{x:.{digits}g}" for x in np.ravel(v)) + "]"


def _modes(modes) -> str:
    return "; ".join(md.describe() for md in modes)


def severe_family(values: dict[str, float]) -> ParameterChange:
    """A failure of the (3.1) family at t = 0 s: ``lambda_alpha``, ``lambda_delta`` from ``values``."""
    unc = ShortPeriodUncertainty(values["lambda_alpha"], LAMBDA_Q, values["lambda_delta"], D_TRM)
    return short_period_failure(0.0, unc)


def mismatch_cells(windows: list[dict]) -> str:
    """Verification windows (``windows`` of :meth:`~vadapt.analysis.rlas.VerificationResult.as_dict`) as
    the summary prints them: each start's relative mismatch in % (3 significant digits), or n/a and
    why where it is undefined (JSON null: ``x = x_m`` to rounding, e.g. before a failure)."""
    return ", ".join(f"{mismatch_text(w['relative_mismatch'], '.3g', percent=True)} at t1 = {w['t1']:g} s"
                     for w in windows)  # fmt: skip


def design_example(sc: Scenario, out_dir: Path) -> tuple[list[SummaryRow], list[Path]]:
    """Synthesis over the box, verified on the worst corner."""
    spec = get_spec("thesis-3.10", tau_max=TAU_MAX)
    box = UncertaintyBox(BOX_RANGES, BOX_COMMANDS, severe_family)
    corners = box.corners()
    theta_before = corner_theta_xc(sc.loop, corners, sc.dt)
    before = corner_margins(sc.loop, spec, corners, theta_before)
    design = synthesise(sc.loop, spec, box, dt=sc.dt, maxiter=25, popsize=6)
    check = verify_design(design, dt=sc.dt, t1=[1.0, 2.0, 5.0, 10.0], window=5.0, fit=(10.0, 15.0))
    d = design.as_dict()
    c = design.corners[design.worst]
    box_txt = (f"lambda_alpha in [-1, 0], lambda_delta in [0.5, 1], lambda_q = {LAMBDA_Q}, d_trm = {D_TRM} rad, "
               f"delta_c in {{{', '.join(f'{v:g}' for v in BOX_COMMANDS)}}} rad: {len(corners)} corners")  # fmt: skip
    rows = [
        SummaryRow(SECTION, f"synthesised diag Gamma_omega (omega = [alpha, q, delta_c, 1]), diag Q ({spec.name} "
                   f"+ tau <= {TAU_MAX:g} s)",
                   "by hand, root locus (2.5)", f"Gamma_omega = {_fmt(d['Gamma_omega_diag'])}, Q = {_fmt(d['Q_diag'])}",
                   f"{box_txt}; differential evolution on log10 gains, theta_xc re-iterated at every corner "
                   f"({len(design.iterations)} passes, self-consistent: {design.self_consistent})"),
        SummaryRow(SECTION, "worst-case spec margin over the box (relative)", NOT_DONE,
                   f"{design.margin:.3f} (shipped gains: {before.min():.3f})",
                   "worst corner " + ", ".join(f"{k} = {v:g}" for k, v in c.values.items())
                   + f", delta_c = {c.r_c[0]:g} rad; binding: "
                   f"{'; '.join(d['binding_constraints'])}; modes there: "
                   + _modes(rlas(c.case(design.loop), c.r_c, theta_xc=design.theta_xc[design.worst]).modes)),
        SummaryRow(SECTION, "verification on the worst corner (2.6): RLAS mismatch vs window start",
                   "a few % after a few s (ERRATA 11)",
                   mismatch_cells(check["windows"]),
                   "window 5 s, constant command, 2-norm over samples"),
        SummaryRow(SECTION, "dominant mode: RLAS vs measured in simulation (worst corner)", NOT_DONE,
                   f"predicted {_mode_text(check['predicted_dominant'])}, "
                   f"measured {_mode_text(check['measured_dominant'])}",
                   "least-squares fit of [e; delta_a] over {:g}-{:g} s; ".format(*check["fit_window_s"])
                   + f"spec margin measured {check['measured_margin']:.3f}"),
    ]  # fmt: skip
    fig, axes = figure(1, 2, width=11, height=4)
    ax = axes[0, 0]
    for loop, theta, mark, label in ((sc.loop, theta_before, "x", "shipped gains"),
                                     (design.loop, design.theta_xc, "o", "synthesised")):  # fmt: skip
        eig = np.concatenate([rlas(k.case(loop), k.r_c, theta_xc=th).eigenvalues
                              for k, th in zip(corners, theta, strict=True)])  # fmt: skip
        ax.plot(eig.real, eig.imag, mark, mfc="none", label=label)
    _spec_region(ax, spec)
    ax.set_xlabel("real [1/s]")
    ax.set_ylabel("imag [rad/s]")
    ax.legend(fontsize=8)
    ax.set_title("RLAS eigenvalues at every corner", fontsize=9)
    th = design.theta_xc[design.worst]
    res = verify(c.case(design.loop), c.r_c, t1=[2.0], window=8.0, dt=sc.dt, theta_xc=th)
    res.plot(ax=axes[0, 1])
    axes[0, 1].set_title("worst corner, t1 = 2 s", fontsize=9)
    return rows, [save(fig, out_dir, "beyond_design", "Synthesised Gamma/Q: corners and worst-corner verification")]


def _mode_text(md: dict) -> str:
    if md["kind"] == "oscillatory":
        return f"zeta {md['zeta']:.3f}, omega_n {md['omega_n']:.3f} rad/s"
    return f"tau {md['tau']:.3f} s"


def _spec_region(ax, spec) -> None:
    w = np.linspace(0, np.pi / 2, 50)
    for r in (spec.omega_min, spec.omega_max):
        ax.plot(-r * np.cos(w), r * np.sin(w), "k:", lw=0.8)
    ang = np.arccos(spec.zeta_min)
    ax.plot([0, -spec.omega_max * np.cos(ang)], [0, spec.omega_max * np.sin(ang)], "k--", lw=0.8, label="spec")
    if np.isfinite(spec.tau_max):
        ax.axvline(-1.0 / spec.tau_max, color="k", ls="-.", lw=0.8)


def theta_set_example(sc: Scenario, out_dir: Path) -> tuple[list[SummaryRow], list[Path]]:
    """Admissible ``theta_xc`` set at the scenario's ``delta_c`` against the fig 2-1 iteration."""
    dc = sc.rlas.delta_c[0]
    spec = spec_for(sc.rlas.spec, sc.loop.plant.state_names)
    aset = admissible_set(sc.case, dc)
    worst = worst_modes(aset, sc.case, spec=spec, samples=1500)
    est = estimate_theta_xc(sc.case, dc, dt=sc.dt)
    cmp = compare_with_iterated(aset, worst, sc.case, theta_xc=est.theta_xc)
    it = cmp["iterated"]
    rows = [
        SummaryRow(SECTION, f"admissible theta_xc set (delta_c = {dc:g} rad): contains the iterated value?",
                   "estimated by iteration only (2.5)",
                   f"yes: radius {cmp['radius']:.3f} (<= 1 inside), residual {cmp['residual']:.1e}" if cmp["inside"]
                   else f"NO: radius {cmp['radius']:.3f}",
                   f"omega_mc^T theta_c = 0 and V(theta_c) <= V(t0) = {aset.level:.4f} (2.10), a {aset.dim}-dim "
                   f"ellipsoid; iterated theta_xc = {_fmt(est.theta_xc)}"),
        SummaryRow(SECTION, "worst RLAS over the set vs the iterated RLAS", NOT_DONE,
                   f"zeta_min {worst['zeta_min']['value']:.3f} (iterated {it['zeta_min']:.3f}); omega_n "
                   f"{worst['omega_n_min']['value']:.3f}-{worst['omega_n_max']['value']:.3f} rad/s (iterated "
                   f"{it['omega_n_min']:.3f} rad/s); slowest rate {worst['sigma_min']['value']:.3f} 1/s (iterated "
                   f"{it['sigma_min']:.3f} 1/s)",
                   f"iterated inside the worst-case bounds: {all(cmp['bounded'].values())}; worst spec margin over "
                   f"the set {worst['margin']['value']:.3f}: the set also holds RLAS-unstable limits, so it bounds "
                   "but cannot verify this design without iteration"),
    ]  # fmt: skip
    Z = aset.sample(1500, 1)
    pts = np.array([aset.theta_xc(z)[0] for z in Z])
    sig = np.array([np.min(-rlas(sc.case, dc, theta_xc=p).eigenvalues.real) for p in pts])
    fig, axes = figure(1, 1, width=6, height=4.5)
    ax = axes[0, 0]
    ax.scatter(pts[sig > 0, 0], pts[sig > 0, 1], s=4, c="tab:blue", label="RLAS stable")
    ax.scatter(pts[sig <= 0, 0], pts[sig <= 0, 1], s=4, c="tab:red", label="RLAS unstable")
    ax.plot(*est.theta_xc[0], "k*", ms=12, label="iterated (fig 2-1)")
    ax.set_xlabel("theta_xc[alpha] [rad/rad]")
    ax.set_ylabel("theta_xc[q] [rad/(rad/s)]")
    ax.legend(fontsize=8)
    return rows, [save(fig, out_dir, "beyond_theta_set", f"Admissible theta_xc set, delta_c = {dc:g} rad")]


def frequency_example(sc: Scenario, out_dir: Path) -> tuple[list[SummaryRow], list[Path]]:
    """Frequency content over a command envelope, and one small step checked against an FFT."""
    cases = [command_response(sc.case, lv, theta_c=settled_gain_error(sc.case, lv, dt=sc.dt))
             for lv in LEVELS]  # fmt: skip
    chk = frequency_check(cases, [STEP], actuator_bandwidth=ACTUATOR_BANDWIDTH, structural_modes=STRUCTURAL,
                          command_bandwidth=COMMAND_BANDWIDTH)  # fmt: skip
    peaks = ", ".join("/".join(f"{s['peak_frequency_rad_s']:.2f}" for s in lv["signals"].values()
                               if s["group"] == "delta_ad") for lv in chk["levels"])  # fmt: skip
    frac = max(s["energy_fraction_above_bandwidth"] for lv in chk["levels"] for s in lv["signals"].values()
               if s["group"] in ("delta_ad", "u"))  # fmt: skip
    struct = ", ".join(f"{s['frequency_rad_s']:g} rad/s: {s['max_level_db']:.1f} dB "
                       f"({'excited' if s['excited'] else 'not excited'})" for s in chk["structural"])  # fmt: skip
    sim = step_fft(sc, LEVELS[1], 0.002)
    rows = [
        SummaryRow(SECTION, f"delta_ad transient peak frequency at delta_c = {_fmt(LEVELS, 3)} rad", NOT_DONE,
                   f"{peaks} rad/s; energy above {ACTUATOR_BANDWIDTH:g} rad/s: <= {100 * frac:.2g} % "
                   f"(actuator {'OK' if chk['actuator_ok'] else 'EXCEEDED'})",
                   f"steps of {STEP:g} rad through a {COMMAND_BANDWIDTH:g} rad/s command filter; actuator bandwidth "
                   f"{ACTUATOR_BANDWIDTH:g} rad/s (illustrative)"),
        SummaryRow(SECTION, "structural modes: peak-relative level of e / delta_ad / u", NOT_DONE, struct,
                   f"'excited' above {chk['threshold_db']:g} dB (illustrative mode frequencies)"),
        SummaryRow(SECTION, f"predicted vs FFT peak after a 0.002 rad step at delta_c = {LEVELS[1]:g} rad", NOT_DONE,
                   f"e: {sim['e']['predicted']:.3f} vs {sim['e']['fft']:.3f} rad/s; delta_ad: "
                   f"{sim['delta_ad']['predicted']:.3f} vs {sim['delta_ad']['fft']:.3f} rad/s",
                   f"spectrum mismatch (L2, relative): e {100 * sim['e']['spectrum_error']:.2g} %, delta_ad "
                   f"{100 * sim['delta_ad']['spectrum_error']:.2g} %; first order in step / delta_c"),
    ]  # fmt: skip
    fig, axes = figure(3, 1, width=7, height=2.8)
    omega = np.logspace(-2, 2.5, 600)
    for case in cases:
        mag, phase = bode(case, omega)
        for row in case.rows("delta_ad_") + case.rows("e_")[:1]:
            label = f"{case.outputs[row]}, delta_c = {case.model.r_c[0]:g} rad"
            axes[0, 0].semilogx(omega, mag[row], label=label)
            axes[1, 0].semilogx(omega, phase[row], label=label)
    for ax in axes[:2, 0]:
        ax.axvline(ACTUATOR_BANDWIDTH, color="k", ls="--", lw=1)
        for ws in STRUCTURAL:
            ax.axvline(ws, color="r", ls=":", lw=1)
        ax.set_xlabel("frequency [rad/s]")
    axes[0, 0].set_ylabel("|G| [dB]")
    axes[1, 0].set_ylabel("phase [deg]")
    axes[0, 0].legend(fontsize=6)
    ax = axes[2, 0]
    shown = sim["omega"] <= 8.0
    for g in ("e", "delta_ad"):
        ax.semilogy(sim["omega"][shown], sim[g]["fft_spectrum"][shown], label=f"{g}: FFT of simulation")
        ax.semilogy(sim["omega"][shown], sim[g]["spectrum"][shown], "--", label=f"{g}: predicted")
    ax.set_xlabel("frequency [rad/s]")
    ax.set_ylabel("|Y(jw)| [signal unit x s]\ne: rad, rad/s; delta_ad: rad", fontsize=8)
    ax.legend(fontsize=7)
    return rows, [save(fig, out_dir, "beyond_frequency",
                       "Bode of the RLAS from the command; transient spectrum after a step")]  # fmt: skip


def step_fft(sc: Scenario, level: float, step: float, *, t_step: float = 120.0, t_after: float = 60.0) -> dict:
    """Hold ``level`` for ``t_step`` s, step by ``step`` rad; FFT of the transient of ``e`` and ``delta_ad``.

    Returns per signal the predicted and the FFT peak frequency (rad/s), both spectra on the FFT's
    grid (output units x s) and their relative L2 difference.
    """
    theta_c = settled_gain_error(sc.case, level, dt=sc.dt, t_settle=t_step)
    resp = command_response(sc.case, level, theta_c=theta_c)
    ds = simulate(sc.loop, Schedule([0.0, t_step], [level, level + step]), list(sc.failures),
                  t_final=t_step + t_after, dt=sc.dt)  # fmt: skip
    k = ds.time.values >= t_step - 1e-9
    x = ds.x.isel(scenario=0).values[k]
    omega_reg = np.hstack([x, ds.r.isel(scenario=0).values[k], np.ones((x.shape[0], 1))])
    signals = {
        "e": (ds.x - ds.x_m).isel(scenario=0).values[k],
        "delta_ad": np.einsum("tip,tp->ti", ds.theta.isel(scenario=0).values[k], omega_reg),
    }
    size = 2**15
    omega = 2 * np.pi * np.fft.rfftfreq(size, sc.dt)[1:]
    out: dict = {"omega": omega}
    for g, y in signals.items():
        fft = np.sqrt((np.abs(np.fft.rfft(y - y[-1], n=size, axis=0) * sc.dt) ** 2).sum(axis=1))[1:]
        pred = np.sqrt((transient_spectrum(resp, [step], omega)[resp.rows(g + "_")] ** 2).sum(axis=0))
        out[g] = {"predicted": float(omega[np.argmax(pred)]), "fft": float(omega[np.argmax(fft)]),
                  "spectrum": pred, "fft_spectrum": fft,
                  "spectrum_error": float(np.linalg.norm(pred - fft) / np.linalg.norm(fft))}  # fmt: skip
    return out


def geometry_example(sc: Scenario, out_dir: Path) -> tuple[list[SummaryRow], list[Path]]:
    """Section 2.7 along the constant-command simulation of the scenario's ``delta_c``."""
    dc = sc.rlas.delta_c[0]
    ds = simulate(sc.loop, Constant(dc), list(sc.failures), t_final=80.0, dt=sc.dt, save_every=4)
    geo = geometry(sc.case, ds, r_c=dc)
    rows = [
        SummaryRow(SECTION, f"2.7: angle between theta_tilde_a and omega_e (delta_c = {dc:g} rad)",
                   "must never be 90 deg for exponential convergence (fig 2-2)",
                   f"comes within {geo['min_distance_from_90_deg']:.2g} deg of 90 deg; within 5 deg "
                   f"{100 * geo['fraction_within_5_deg_of_90']:.2g} % of the time",
                   "the condition is not met: e turns in the (alpha, q) plane and crosses the normal of "
                   "theta_a,x every half period"),
        SummaryRow(SECTION, "2.7: decay rate of the nonlinear terms f, g vs the RLAS's slowest mode",
                   "faster than the linear dynamics (2.7, chapter 3)",
                   f"f {geo['rate_f_per_s']:.3f} 1/s, g {geo['rate_g_per_s']:.3f} 1/s vs "
                   f"{geo['rlas_slowest_rate_per_s']:.3f} 1/s (x{geo['rate_ratio_f']:.2f}, x{geo['rate_ratio_g']:.2f})",
                   f"norm(f) <= {geo['trust']:g} norm(linear part of e_dot) from t = {geo['t_trust_s']:.2f} s on "
                   "(RLAS trusted from then); envelope fit of the tail maximum"),
    ]  # fmt: skip
    t = geo["time"]
    fig, axes = figure(2, 1, width=7, height=3.0)
    axes[0, 0].plot(t, geo["angle_deg"][:, 0])
    axes[0, 0].axhline(90.0, color="k", ls=":")
    axes[0, 0].set_ylabel("angle [deg]")
    axes[0, 0].set_xlim(0, 20)
    ax = axes[1, 0]
    ax.semilogy(t, geo["f"], label="||f|| = ||B Lambda Theta_a omega_e|| [rad/s, rad/s^2]")
    ax.semilogy(t, geo["g"], label="||g|| (Theta equation) [Theta's units/s: rad/rad, rad/(rad/s), rad/rad, rad]")
    ax.semilogy(t, geo["linear"], label="||linear part of e_dot|| [rad/s, rad/s^2]")
    sig = geo["rlas_slowest_rate_per_s"]
    ax.semilogy(t, geo["f"].max() * np.exp(-2 * sig * t), "k:", label="exp(-2 sigma_slowest t)")
    ax.set_ylim(1e-14, None)
    for a in axes[:, 0]:
        a.set_xlabel("time [s]")
    ax.legend(fontsize=7)
    return rows, [save(fig, out_dir, "beyond_geometry", f"Section 2.7 geometry, delta_c = {dc:g} rad")]


def multi_input_example(out_dir: Path) -> tuple[list[SummaryRow], list[Path]]:
    """The multi-input RLAS on the transport after failure 1, as Theorem 2.2 is checked."""
    model = load_transport("corrected")
    loop = adaptive_loop(model, tsh=True)
    case = FailureCase(loop, (thesis_failure(model, 1),))
    est = estimate_theta_xc(case, TRANSPORT_COMMAND, dt=TRANSPORT_DT, max_iter=4)
    res = verify(case, TRANSPORT_COMMAND, t1=TRANSPORT_T1, window=5.0, dt=TRANSPORT_DT, theta_xc=est.theta_xc)
    zero = verify(case, TRANSPORT_COMMAND, t1=TRANSPORT_T1, window=5.0, dt=TRANSPORT_DT,
                  theta_xc=np.zeros_like(est.theta_xc), trajectory=res.trajectory)  # fmt: skip
    plant = case.final_plant
    las = las_eigenvalues(loop, TRANSPORT_COMMAND, plant=plant, theta_xc=est.theta_xc)
    eig = res.rlas.eigenvalues
    nz_las = np.sort_complex(las[np.abs(las) > 1e-9])
    nz_rlas = np.sort_complex(eig[np.abs(eig) > 1e-9])
    agree = float(np.abs(nz_las - nz_rlas).max()) if nz_las.size == nz_rlas.size else np.inf
    mis = res.relative_mismatch.tolist()
    mis0 = zero.relative_mismatch.tolist()
    sat = float(res.trajectory.saturated_fraction.max())
    rows = [
        SummaryRow(SECTION, "multi-input RLAS (transport, failure 1): mismatch vs window start", "single input only",
                   ", ".join(f"{mismatch_text(m, '.2g', percent=True)} at {t:g} s"
                             for m, t in zip(mis, TRANSPORT_T1, strict=True)),
                   f"r = {_fmt(TRANSPORT_COMMAND, 3)} (T, E, A, R; rad), failure at {case.t_fail:g} s, window 5 s, "
                   f"'corrected' data (ERRATA 15-16), TSH on, saturated fraction {sat:.2g}; theta_xc = 0 gives "
                   + ", ".join(mismatch_text(m, ".2g", percent=True) for m in mis0)),
        SummaryRow(SECTION, "multi-input RLAS vs LAS eigenvalues", "n + 1 stable = LAS's nonzero (2.15)",
                   f"{nz_rlas.size} nonzero of {eig.size} (RLAS) = {nz_las.size} nonzero of {las.size} (LAS), "
                   f"max difference {agree:.1e} 1/s",
                   f"rank(B Lambda) = {np.linalg.matrix_rank(plant.B * plant.Lambda)} < m = {plant.m}: the RLAS "
                   "also has m - rank zero roots; slowest nonzero: " + res.rlas.modes[0].describe()),
    ]  # fmt: skip
    fig, axes = figure(1, 1, width=6, height=3.5)
    ax = axes[0, 0]
    ax.semilogy(TRANSPORT_T1, 100 * np.array(mis), "o-", label="RLAS, iterated theta_xc")
    ax.semilogy(TRANSPORT_T1, 100 * np.array(mis0), "s--", label="RLAS, theta_xc = 0")
    ax.set_xlabel("window start t1 [s] (failure at 6 s)")
    ax.set_ylabel("relative mismatch [%]")
    ax.legend(fontsize=8)
    return rows, [save(fig, out_dir, "beyond_multi_input", "Multi-input RLAS vs simulation, transport failure 1")]


def reproduce(out_dir: Path) -> tuple[list[SummaryRow], list[Path]]:
    """Run every example; write the PNG figures to ``out_dir``; return summary rows and figure paths."""
    sc = load_example()
    rows: list[SummaryRow] = []
    figs: list[Path] = []
    for part in (design_example, theta_set_example, frequency_example, geometry_example):
        r, f = part(sc, out_dir)
        rows += r
        figs += f
    r, f = multi_input_example(out_dir)
    return rows + r, figs + f
