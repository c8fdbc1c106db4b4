"""Robustness modifications of the law against parameter drift (not in the thesis; docs/modifications.md).

The short period of 3.2 under the severe failure of 3.4, regulated (no pilot command), with an
unmatched vertical gust (``short_period_gust_drift.toml``): the thesis's law drifts, and sigma,
e-modification, projection and a dead zone of (M.12)'s width keep the gains bounded.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from vadapt.control.law import adaptive_law
from vadapt.experiments.summary import SummaryRow
from vadapt.models.gains import modification
from vadapt.plotting import figure, save
from vadapt.scenario import example, load_scenario
from vadapt.sim.closed_loop import closed_loop
from vadapt.sim.simulate import simulate

SECTION = "Beyond the thesis: robustness modifications against parameter drift (3.4 severe case + unmatched gust)"
#: The laws compared: label, modification.
LAWS = (("thesis (none)", modification()), ("sigma = 0.001", modification("sigma", sigma=0.001)),
        ("e, mu = 1 (1/rad)", modification("e", mu=1.0)),
        ("projection, theta_max = 1.5", modification("projection", theta_max=1.5)),
        ("dead zone, e0 = 0.41", modification("dead_zone", e0=0.41)))  # fmt: skip
TIMES = (300.0, 3000.0)


def reproduce(out_dir: Path) -> tuple[list[SummaryRow], list[Path]]:
    """The drift rows and figure; returns summary rows and figure paths."""
    sc = load_scenario(example("short_period_gust_drift"))
    base = sc.loop.law
    fig, ax = figure(1, 1, width=8, height=4)
    ax = ax[0, 0]
    rows = []
    for label, mod in LAWS:
        law = adaptive_law(base.reference, replace(base.gains, modification=mod), base.nominal, base.saturation)
        ds = simulate(closed_loop(sc.loop.plant, law), sc.command, sc.failures, t_final=sc.t_final, dt=sc.dt,
                      save_every=sc.save_every)  # fmt: skip
        t = ds.time.values
        norm = np.linalg.norm(ds.theta[0].values.reshape(t.size, -1), axis=1)
        ax.plot(t, norm, label=label)
        at = [float(norm[np.searchsorted(t, s)]) for s in TIMES]
        rows.append(SummaryRow(
            SECTION, f"{label}: ||Theta|| [gain units] at {TIMES[0]:g} s / {TIMES[1]:g} s; "
            "RMS ||x - x_m|| [rad, rad/s]",
            "drifts without bound (Ioannou & Sun, ch. 8)" if mod.kind == "none" else "bounded (docs/modifications.md)",
            f"{at[0]:.3f} / {at[1]:.3f} (max {norm.max():.3f}); RMS {float(ds.error_rms[0]):.4f}",
            f"gust 0.2 rad/s on alpha_dot (E = [1; 0], not matched), period 2 s, seed {sc.command.seed}; "
            f"no pilot command; dt = {sc.dt * 1e3:g} ms"))  # fmt: skip
    ax.set_xlabel("time [s]")
    ax.set_ylabel("||Theta|| [gain units]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    figs = [save(fig, out_dir, "modifications_drift",
                 "Parameter drift under an unmatched gust: the thesis's law and the four modifications")]  # fmt: skip
    return rows, figs
