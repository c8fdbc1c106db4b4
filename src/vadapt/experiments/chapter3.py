"""Thesis sections 3.2-3.4: the linear short-period example, reproduced (figs 3-2 to 3-7).

The scenario is data (``vadapt/examples/short_period_severe.toml``); this module only runs it,
draws the figures and lists printed-vs-computed values. Assumptions the thesis leaves open are
stated in each summary row's notes (ERRATA 7, 8, 10, 11).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

from vadapt.analysis.flying_qualities import spec_for
from vadapt.analysis.lyapunov import lyapunov
from vadapt.analysis.rlas import (
    estimate_theta_xc,
    mismatch_text,
    predict_window,
    rlas,
    root_locus_gamma,
    root_locus_theta,
    verify,
)
from vadapt.control.nominal import lq_pi
from vadapt.experiments.summary import SummaryRow
from vadapt.plants.short_period import (
    ShortPeriodDerivatives,
    ShortPeriodUncertainty,
    short_period_matrices,
    theta_star,
)
from vadapt.plotting import figure, save
from vadapt.scenario import Scenario, load_scenario
from vadapt.sim.simulate import simulate

SECTION = "Chapter 3: short-period example (3.2-3.4)"


def example_path() -> Path:
    """Path of the shipped chapter-3 scenario file."""
    return Path(str(resources.files("vadapt") / "examples" / "short_period_severe.toml"))


def load_example() -> Scenario:
    """The chapter-3 scenario."""
    return load_scenario(example_path())


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:.4f}" for x in np.ravel(v)) + "]"


def fit_delta_c(sc: Scenario, omega_target: float, levels: np.ndarray) -> tuple[float, object]:
    """Command level whose RLAS (iterated theta_xc) has the oscillatory omega_n nearest the target."""
    best = (np.inf, None, None)
    for dc in levels:
        est = estimate_theta_xc(sc.case, float(dc), dt=sc.dt, max_iter=3)
        osc = [m for m in rlas(sc.case, float(dc), theta_xc=est.theta_xc).modes
               if m.kind == "oscillatory"]  # fmt: skip
        if osc and abs(osc[0].omega_n - omega_target) < best[0]:
            best = (abs(osc[0].omega_n - omega_target), float(dc), est)
    return best[1], best[2]


def response_figure(t: np.ndarray, adaptive: np.ndarray, reference: np.ndarray, nominal: np.ndarray, label: str):
    """Figs 3-2/3-3: one state of the adaptive loop, the reference model and the nominal loop
    (clipped at 1 where it diverges); the legend sits below the axes, clear of the data."""
    fig, ax = figure()
    ax = ax[0, 0]
    ax.plot(t, adaptive, label="adaptive")
    ax.plot(t, reference, "--", label="reference model")
    ax.plot(t, np.where(np.abs(nominal) < 1.0, nominal, np.nan), ":", label="nominal (clipped at 1)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(label)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.22), ncol=3, fontsize=8)
    return fig


def rlas_caveat(mismatch: float, limit: float = 0.5) -> str:
    """What a figure of the RLAS over a window says when the RLAS does not describe that window:
    Theorem 2.2 is asymptotic, so right after a command change or a failure the gains are still
    far from their limit (``mismatch``: ``||e_sim - e_rlas|| / ||e_sim||``, above ``limit``; NaN where
    ``x = x_m`` to rounding, :data:`~vadapt.analysis.rlas.AT_ROUNDING`)."""
    if not np.isfinite(mismatch):
        return "x = x_m to rounding here: no error for the RLAS to predict"
    if mismatch <= limit:
        return ""
    return f"the RLAS does not yet hold here (mismatch {mismatch:.0%} of ||e||; Theorem 2.2 is asymptotic)"


def _locus(
    fig,
    ax,
    loc: np.ndarray,
    gain: np.ndarray,
    gain_label: str,
    marker: str,
    label: str | None = None,
    colorbar: bool = True,
) -> None:
    """Root-locus branches ``loc`` (gain values x roots) coloured by ``gain``, with an arrow along
    each branch pointing the way the gain increases; one legend entry for all branches."""
    from scipy.optimize import linear_sum_assignment

    loc = np.array(loc)
    for i in range(1, loc.shape[0]):  # follow each root from one gain to the next (eigvals has no order)
        _, order = linear_sum_assignment(np.abs(loc[i - 1][:, None] - loc[i][None, :]))
        loc[i] = loc[i][order]
    for k in range(loc.shape[1]):
        art = ax.scatter(loc[:, k].real, loc[:, k].imag, c=gain, cmap="viridis", s=6, marker=marker,
                         label=label if k == 0 else None)  # fmt: skip
        i = loc.shape[0] // 2
        if abs(loc[i + 1, k] - loc[i, k]) > 0:
            ax.annotate("", xy=(loc[i + 1, k].real, loc[i + 1, k].imag), xytext=(loc[i - 1, k].real,
                        loc[i - 1, k].imag), arrowprops={"arrowstyle": "-|>", "color": "k", "lw": 1.5,
                                                         "mutation_scale": 16})  # fmt: skip
    if colorbar:
        fig.colorbar(art, ax=ax, label=f"{gain_label} (arrows: increasing)")
    ax.set_xlabel("real part [1/s]")
    ax.set_ylabel("imaginary part [rad/s]")
    ax.grid(True, alpha=0.3)


def reproduce(out_dir: Path) -> tuple[list[SummaryRow], list[Path]]:
    """Run the chapter-3 example; write figures to ``out_dir``; return summary rows and figures."""
    sc = load_example()
    rows: list[SummaryRow] = []
    figs: list[Path] = []
    der = ShortPeriodDerivatives()
    law = sc.loop.law
    k_x = law.nominal.K_x[0]
    k_delta = float(law.nominal.K_r[0, 0])
    rows.append(SummaryRow(SECTION, "LQ gain k_x (3.4)-(3.5), Q_J = diag(2,1), R_J = 1",
                           "[-0.2816, -0.7434]", _fmt(k_x),
                           "delta = k_x^T x with M_delta < 0: same magnitudes, opposite sign "
                           "convention (ERRATA 7)"))  # fmt: skip
    rows.append(SummaryRow(SECTION, "feed-forward k_delta = 1/g_alpha", "not printed",
                           f"{k_delta:.4f}", "alpha following, section 3.2"))  # fmt: skip
    A_sp, b_sp = short_period_matrices(der, ShortPeriodUncertainty())
    _, _, k_pi = lq_pi(A_sp, b_sp, [1.0, 1.0, 10.0], 1.0)
    rows.append(SummaryRow(SECTION, "LQ-PI gain k_x (3.11)-(3.12), Q = diag(1,1,10), R = 1",
                           "[1.2996, 0.5305, 3.1623]", _fmt(k_pi),
                           "on the 3.2 short-period data; the thesis used its own aircraft's "
                           "linearisation (ERRATA 10); integral gain magnitude agrees"))  # fmt: skip

    fail = sc.failures[0]
    unc = ShortPeriodUncertainty(-1.0, 0.9, 0.7, 0.1)
    th_closed = theta_star(der, unc, k_x, k_delta)
    th_match = sc.case.theta_star[0]
    rows.append(SummaryRow(SECTION, "ideal gains theta* (3.8) [theta_alpha, theta_q, theta_delta, "
                           "theta_trm]", "formula only", _fmt(th_closed),
                           f"matching-condition solve agrees to {np.abs(th_closed - th_match).max():.1e}"))  # fmt: skip

    # --- RLAS design table (ERRATA 11) ---
    dc = sc.rlas.delta_c[0]
    est = estimate_theta_xc(sc.case, dc, dt=sc.dt)
    model = rlas(sc.case, dc, theta_xc=est.theta_xc)
    spec = spec_for(sc.rlas.spec, sc.loop.plant.state_names)
    verdict = spec.check(model.modes)
    desc = "; ".join(m.describe() for m in model.modes)
    rows.append(SummaryRow(SECTION, "RLAS modes (2.15) of the design", "zeta 0.518, omega_n 4.95 "
                           "rad/s, tau 3.57 s", desc,
                           f"delta_c = {dc} rad (assumed: the square wave's amplitude), theta_xc "
                           f"iterated = {_fmt(est.theta_xc)} ({len(est.history)} simulations)"))  # fmt: skip
    dc_fit, est_fit = fit_delta_c(sc, 4.95, np.linspace(0.05, 0.6, 23))
    fit_model = rlas(sc.case, dc_fit, theta_xc=est_fit.theta_xc)
    rows.append(SummaryRow(SECTION, "RLAS modes at the command level fitted to omega_n = 4.95 rad/s",
                           "zeta 0.518, omega_n 4.95 rad/s, tau 3.57 s",
                           "; ".join(m.describe() for m in fit_model.modes),
                           f"delta_c = {dc_fit:.3f} rad found by grid search 0.05-0.6 rad; the "
                           "thesis prints neither delta_c nor theta_xc (ERRATA 11)"))  # fmt: skip
    rows.append(SummaryRow(SECTION, f"spec verdict ({spec.name})", "meets (3.10)",
                           "pass" if verdict["pass"] else "FAIL",
                           "; ".join(r["reason"] for r in verdict["modes"])))  # fmt: skip

    # --- Theorem 2.2 check: RLAS vs simulation, constant command ---
    t1 = list(sc.rlas.verify_t1)
    ver = verify(sc.case, dc, t1=t1, window=sc.rlas.verify_window, dt=sc.dt,
                 theta_xc=est.theta_xc)  # fmt: skip
    ver0 = verify(sc.case, dc, t1=t1, window=sc.rlas.verify_window, dt=sc.dt,
                  theta_xc=np.zeros_like(est.theta_xc), trajectory=ver.trajectory)  # fmt: skip
    mis = dict(zip(ver.t1.tolist(), ver.relative_mismatch.tolist(), strict=True))
    mis0 = dict(zip(ver0.t1.tolist(), ver0.relative_mismatch.tolist(), strict=True))
    rows.append(SummaryRow(SECTION, "Theorem 2.2: RLAS vs simulation, relative RMS mismatch of e "
                           f"over {sc.rlas.verify_window:g} s windows",
                           "RLAS tracks the adaptive system after the transient",
                           ", ".join(f"t1={k:g} s: {mismatch_text(v)}" for k, v in mis.items()),
                           "with theta_xc = 0 instead: "
                           + ", ".join(f"t1={k:g} s: {mismatch_text(v)}" for k, v in mis0.items())))  # fmt: skip
    fig, ax = figure()
    ax = ax[0, 0]
    ax.semilogy(list(mis), list(mis.values()), "o-", label="iterated theta_xc")
    ax.semilogy(list(mis0), list(mis0.values()), "s--", label="theta_xc = 0")
    ax.set_xlabel("window start t1 [s]")
    ax.set_ylabel("relative RMS mismatch of e [-]")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    figs.append(save(fig, out_dir, "theorem2-2_mismatch",
                     f"RLAS vs simulation, constant delta_c = {dc} rad, severe failure"))  # fmt: skip

    # --- figs 3-2 to 3-7: square-wave response ---
    ds = simulate(sc.loop, sc.command, list(sc.failures), t_final=sc.t_final, dt=sc.dt)
    ds_nom = simulate(sc.baseline, sc.command, list(sc.failures), t_final=sc.t_final, dt=sc.dt)
    V = lyapunov(sc.case, ds).values
    rows.append(SummaryRow(SECTION, "Lyapunov function (2.10) along the square-wave run",
                           "non-increasing (Theorem 2.1)",
                           f"max increase per step {np.diff(V).max():.2e}, V(0) = {V[0]:.4f}, "
                           f"V(end) = {V[-1]:.4f}", "RK4, dt = 5 ms"))  # fmt: skip
    div = bool(ds_nom.diverged[0])
    rows.append(SummaryRow(SECTION, "nominal LQ loop under the severe failure", "unstable",
                           f"diverged at t = {float(ds_nom.t_diverged[0]):.1f} s" if div
                           else "did not diverge", "divergence: ||x|| > 1e3 rad"))  # fmt: skip
    rows.append(SummaryRow(SECTION, "adaptive loop: RMS of ||x - x_m|| over 0-100 s",
                           "tracks the model asymptotically",
                           f"{float(ds.error_rms[0]):.4f}; final {float(ds.error_final[0]):.2e} "
                           f"({ds.error_rms.attrs['units']})",
                           f"square wave: amplitude {sc.command.amplitude} rad, period "
                           f"{sc.command.period} s, seed {sc.command.seed}"))  # fmt: skip
    t = ds.time.values
    names = {"alpha": ("3-2", "alpha [rad]"), "q": ("3-3", "q [rad/s]")}
    for state, (num, label) in names.items():
        fig = response_figure(t, ds.x.sel(state=state)[0].values, ds.x_m.sel(state=state)[0].values,
                              ds_nom.x.sel(state=state)[0].values, label)  # fmt: skip
        figs.append(save(fig, out_dir, f"fig{num}", f"Fig {num}: {state}, severe failure, "
                         "square-wave command"))  # fmt: skip
    zooms = (((0.0, 5.0), ("3-4", "3-5")), ((80.0, 85.0), ("3-6", "3-7")))
    for (ta, tb), nums in zooms:
        level = float(ds.r[0].sel(time=ta, method="nearest")[0])
        est_l = estimate_theta_xc(sc.case, level, dt=sc.dt, max_iter=3)
        mdl = rlas(sc.case, level, theta_xc=est_l.theta_xc)
        pred = predict_window(mdl, ds, sc.case.theta_star, ta, tb - ta)
        zoom = ds.isel(scenario=0).sel(time=pred.time)
        for j, (state, (_, label)) in enumerate(names.items()):
            fig, ax = figure()
            ax = ax[0, 0]
            ax.plot(pred.time, zoom.x.sel(state=state), label="adaptive")
            ax.plot(pred.time, zoom.x_m.sel(state=state).values + pred.e_rlas[:, j], "-.",
                    label="RLAS + reference")  # fmt: skip
            ax.plot(pred.time, zoom.x_m.sel(state=state), "--", label="reference model")
            ax.set_xlabel("time [s]")
            ax.set_ylabel(label)
            ax.legend(fontsize=8)
            caveat = rlas_caveat(pred.relative_mismatch)
            figs.append(save(fig, out_dir, f"fig{nums[j]}",
                             f"Fig {nums[j]}: {state}, {ta:g}-{tb:g} s, RLAS at delta_c = "
                             f"{level:.3f} rad" + (f"; {caveat}" if caveat else "")))  # fmt: skip

    # --- root loci: colour = gain, arrows = direction of increasing gain ---
    fig, axes = figure(1, 2, width=11, height=4.4)
    scales = np.logspace(-2, 1.5, 200)
    loc = root_locus_gamma(sc.case, dc, est.theta_xc, scales)
    _locus(fig, axes[0, 0], loc, np.log10(scales), "log10(gamma / design gamma)", "o")
    axes[0, 0].plot(model.eigenvalues.real, model.eigenvalues.imag, "kx", ms=9, mew=2, label="design")
    axes[0, 0].set_title(f"vs gamma (x0.01-x32 of {model.gamma:.3g})", fontsize=9)
    axes[0, 0].legend(fontsize=8, loc="lower left")
    for j, marker in zip(range(est.theta_xc.shape[1]), ("o", "s"), strict=False):
        c = est.theta_xc[0, j]
        vals = np.linspace(c - 3.0, c + 3.0, 120)
        loc = root_locus_theta(sc.case, dc, est.theta_xc, (0, j), vals)
        _locus(
            fig,
            axes[0, 1],
            loc,
            vals - c,
            "theta_xc entry - its estimate",
            marker,
            label=f"theta_xc[{j}] ({sc.loop.plant.state_names[j]}) from -3 to +3",
            colorbar=j == 0,
        )
    axes[0, 1].plot(model.eigenvalues.real, model.eigenvalues.imag, "kx", ms=9, mew=2, label="design")
    axes[0, 1].set_title("vs theta_xc, one entry at a time", fontsize=9)
    axes[0, 1].legend(fontsize=8, loc="lower left")
    figs.append(save(fig, out_dir, "rlas_root_locus",
                     f"RLAS root locus, delta_c = {dc} rad, severe failure"))  # fmt: skip
    del fail
    return rows, figs
