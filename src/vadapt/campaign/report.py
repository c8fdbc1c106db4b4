"""The HTML verification report of a campaign's results folder: one self-contained file.

Sections, listed in a table of contents with anchors: the overall verdict (every spec, pass or
fail, its worst robustness and worst scenario, linked to that scenario's plot), what was run
(campaign, vadapt version, seeds, command to reproduce), failure maps (the first two dimensions,
and parallel coordinates over all of them, coloured by robustness), metric distributions, and the
worst cases: per spec its worst scenarios and the time history of the worst one (stored by the
run; the report never simulates), whose first panel shows the spec's own signal, bound and active
window; for ``rlas`` specs the modal table and the RLAS eigenvalues against the spec's region.
Figures are matplotlib PNGs embedded as base64 (labels as plain text: no math-text); the page
needs no network. A short script records on ``<body>`` how many figures decoded
(``data-figures``, ``data-figures-loaded``) and how many page errors occurred (``data-errors``),
so a headless browser can check the page.
"""

from __future__ import annotations

import base64
import html
import json
import math
import re
import tempfile
from pathlib import Path

import matplotlib as mpl
import numpy as np
import pandas as pd
from matplotlib.cm import ScalarMappable
from matplotlib.colors import TwoSlopeNorm

import vadapt
from vadapt.campaign import CampaignError
from vadapt.campaign.space import Campaign, Dimension
from vadapt.campaign.specs import Divergence, Envelope, PeakError, Reconverge, RlasModes, SaturationTime, Spec, Stl
from vadapt.campaign.store import ResultStore, not_verified, worst_rows
from vadapt.output import output_file
from vadapt.plotting import figure, save

METRICS = {
    "error_rms": "RMS of ||x - x_m||_2 after the failure [{units}]",
    "error_max": "peak of ||x - x_m||_2 after the failure [{units}]",
    "error_final": "final ||x - x_m||_2 [{units}]",
    "saturated_fraction": "fraction of time saturated [0-1]",
}

_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: left; font-size: 0.9em; }
th { background: #f0f0f0; }
.pass { color: #17692b; font-weight: bold; } .fail { color: #b00020; font-weight: bold; }
.overall { font-size: 1.3em; }
img { max-width: 100%; display: block; margin: 0.5em 0 1.5em; }
pre { background: #f7f7f7; padding: 0.8em; overflow-x: auto; font-size: 0.85em; }
code { background: #f3f3f3; padding: 0 0.2em; }
nav ol { line-height: 1.6; }
"""

_SCRIPT = """
window.addEventListener("error", function () {
  document.body.dataset.errors = String(Number(document.body.dataset.errors || 0) + 1);
}, true);
window.addEventListener("load", function () {
  var imgs = Array.prototype.slice.call(document.images);
  document.body.dataset.figures = String(imgs.length);
  document.body.dataset.figuresLoaded = String(imgs.filter(function (i) {
    return i.complete && i.naturalWidth > 0; }).length);
});
"""


def _slug(name: str) -> str:
    """An HTML id made of a spec name (letters, digits, '-', '_': spec names are already)."""
    return re.sub(r"[^A-Za-z0-9_-]", "-", name)


def _png(fig, title: str, anchor: str) -> str:
    """The figure as an ``<img id=anchor>`` with a base64 PNG (closes the figure)."""
    with tempfile.TemporaryDirectory() as tmp:
        data = save(fig, Path(tmp), "figure", title).read_bytes()
    return (f'<img id="{anchor}" alt="{html.escape(title)}" '
            f'src="data:image/png;base64,{base64.b64encode(data).decode()}">')  # fmt: skip


def _table(header: list[str], rows: list[list], raw: bool = False, table_id: str = "") -> str:
    cell = (lambda v: str(v)) if raw else (lambda v: html.escape(str(v)))
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in row) + "</tr>" for row in rows)
    ident = f' id="{table_id}"' if table_id else ""
    return f"<table{ident}><tr>{head}</tr>{body}</table>"


def _unit(unit: str) -> str:
    """A unit as shown: dimensionless ("1", or "-" which reads as a minus sign next to a number) in
    words, and "" as "unit not given"."""
    return {"1": "dimensionless", "-": "dimensionless", "": "unit not given"}.get(unit, unit)


def _num(v: float | None, unit: str = "") -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v:.4g} {unit}".strip()


def _value(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def _verdict(ok: bool) -> str:
    return '<span class="pass">pass</span>' if ok else '<span class="fail">FAIL</span>'


def _link(scenario: int, spec: str | None = None) -> str:
    """A scenario number, linked to the plot of the worst case of ``spec`` when it has one."""
    return f'<a href="#worst-{_slug(spec)}">{scenario}</a>' if spec else str(scenario)


def _axis(dim: Dimension, column: pd.Series) -> tuple[np.ndarray, list | None]:
    """Plot coordinates of a dimension: its values, or category indices (with their labels)."""
    if dim.kind in ("values", "seeds"):
        labels = list(dim.values)
        index = np.array([labels.index(v) for v in column], dtype=float)
        jitter = np.random.default_rng(0).uniform(-0.15, 0.15, index.size)
        return index + jitter, [str(v) for v in labels]
    return column.to_numpy(dtype=float), None


def _norm(rob: np.ndarray) -> TwoSlopeNorm:
    """Colour scale centred on robustness 0 (red: violated, green: met), robust to outliers."""
    finite = rob[np.isfinite(rob)]
    span = max(float(np.abs(finite).max(initial=0.0)), 1e-12)
    lo, hi = np.quantile(finite, [0.02, 0.98]) if finite.size else (-span, span)
    return TwoSlopeNorm(0.0, min(lo, -1e-12), max(hi, 1e-12))


def _failure_maps(campaign: Campaign, df: pd.DataFrame) -> str:
    dims = campaign.dimensions[:2]
    specs = campaign.specs
    fig, axes = figure(math.ceil(len(specs) / 2), 2, width=10.0, height=3.6)
    x, xlabels = _axis(dims[0], df[f"param.{dims[0].key}"])
    for ax, spec in zip(axes.flat, specs, strict=False):
        rob = df[f"robustness.{spec.name}"].to_numpy(dtype=float)
        units = _unit(campaign.units(spec))
        if len(dims) > 1:
            y, ylabels = _axis(dims[1], df[f"param.{dims[1].key}"])
            ax.set_ylabel(dims[1].key)
            if ylabels:
                ax.set_yticks(range(len(ylabels)), ylabels)
        else:
            y = rob
            ax.set_ylabel(f"robustness [{units}]")
        norm = _norm(rob)
        fail = ~df[f"pass.{spec.name}"].to_numpy()
        art = ax.scatter(x[~fail], y[~fail], c=rob[~fail], cmap="RdYlGn", norm=norm, s=22, marker="o")
        ax.scatter(x[fail], y[fail], c=rob[fail], cmap="RdYlGn", norm=norm, s=30, marker="X",
                   edgecolors="k", linewidths=0.4)  # fmt: skip
        fig.colorbar(art, ax=ax, label="robustness")
        ax.set_xlabel(dims[0].key)
        if xlabels:
            ax.set_xticks(range(len(xlabels)), xlabels)
        ax.set_title(f"{spec.name}: {int(fail.sum())} of {fail.size} fail (X)\nrobustness in {units}", fontsize=9)
    for ax in axes.flat[len(specs) :]:
        ax.set_visible(False)
    return _png(fig, "Failure maps: robustness over the first two dimensions (red: violated)", "map-2d")


def _parallel(campaign: Campaign, df: pd.DataFrame) -> str:
    """Parallel coordinates over every dimension, one panel per spec: each scenario is a line from
    axis to axis (each axis scaled to its dimension's range), coloured by robustness; the failing
    ones drawn last and thicker."""
    from matplotlib import colormaps

    dims = campaign.dimensions
    cols = []
    for d in dims:
        v, labels = _axis(d, df[f"param.{d.key}"])
        if labels:
            v = np.round(v)
        lo, hi = (0.0, max(len(labels) - 1, 1)) if labels else (float(np.nanmin(v)), float(np.nanmax(v)))
        cols.append(((v - lo) / (hi - lo if hi > lo else 1.0), labels, lo, hi))
    Y = np.array([c[0] for c in cols]).T  # scenarios x dimensions, in [0, 1]
    specs = campaign.specs
    fig, axes = figure(len(specs), 1, width=10.0, height=2.6)
    xs = np.arange(len(dims))
    cmap = colormaps["RdYlGn"]
    for ax, spec in zip(axes.flat, specs, strict=True):
        rob = df[f"robustness.{spec.name}"].to_numpy(dtype=float)
        fail = ~df[f"pass.{spec.name}"].to_numpy()
        norm = _norm(rob)
        for k in [*np.flatnonzero(~fail), *np.flatnonzero(fail)]:
            colour = "0.5" if not np.isfinite(rob[k]) else cmap(norm(rob[k]))
            ax.plot(xs, Y[k], color=colour, lw=1.6 if fail[k] else 0.7, alpha=0.9 if fail[k] else 0.5)
        for j, (_, labels, lo, hi) in enumerate(cols):
            ax.axvline(j, color="0.2", lw=0.8)
            ticks = [(0.0, labels[0]), (1.0, labels[-1])] if labels else [(0.0, f"{lo:.3g}"), (1.0, f"{hi:.3g}")]
            for yv, text in ticks:
                ax.text(j, yv, f" {text}", fontsize=7, va="center", ha="left")
        ax.set_xticks(xs, [d.key for d in dims], fontsize=8)
        ax.set_yticks([])
        ax.set_xlim(-0.1, len(dims) - 0.6)
        ax.set_ylim(-0.08, 1.08)
        fig.colorbar(ScalarMappable(norm, cmap), ax=ax, label="robustness")
        ax.set_title(f"{spec.name}: {int(fail.sum())} of {fail.size} fail (thick lines); robustness in "
                     f"{_unit(campaign.units(spec))}", fontsize=9)  # fmt: skip
    return _png(fig, f"Parallel coordinates over all {len(dims)} dimensions (each axis from its smallest to "
                     "its largest value; red: violated)", "map-parallel")  # fmt: skip


def _distributions(campaign: Campaign, df: pd.DataFrame) -> str:
    e_units = campaign.signal_units["e_norm"]
    columns = [(c, label.format(units=e_units)) for c, label in METRICS.items()]
    columns += [(f"robustness.{s.name}", f"robustness of {s.name} [{_unit(campaign.units(s))}]")
                for s in campaign.specs]  # fmt: skip
    fig, axes = figure(math.ceil(len(columns) / 3), 3, width=11.0, height=2.8)
    for ax, (col, label) in zip(axes.flat, columns, strict=False):
        values = df[col].to_numpy(dtype=float)
        values = values[np.isfinite(values)]
        ax.hist(values, bins=min(30, max(5, values.size // 3)), color="#4c72b0")
        if col.startswith("robustness."):
            ax.axvline(0.0, color="#b00020", lw=1)
        ax.set_xlabel(label, fontsize=8)
        ax.set_ylabel("scenarios (count)", fontsize=8)
    for ax in axes.flat[len(columns) :]:
        ax.set_visible(False)
    return _png(fig, "Distributions over the campaign (red line: robustness 0)", "distributions")


def _window(ax, lo: float, hi: float, label: str) -> None:
    ax.axvspan(lo, hi, color="#f4d35e", alpha=0.25, lw=0, label=label)


def _spec_panel(ax, spec: Spec, campaign: Campaign, row: pd.Series, history: pd.DataFrame) -> None:
    """The spec's own signal, its bound and the window where it applies."""
    t = history["time_s"].to_numpy()
    t_fail, t_end = float(row["t_fail_s"]), float(t[-1])
    units = campaign.signal_units
    if isinstance(spec, Envelope):
        _window(ax, t_fail + spec.delay, min(t_fail + spec.until, t_end), "where the bound applies")
        ax.plot(t, np.abs(history[spec.signal]), label=f"|{spec.signal}|")
        ax.axhline(spec.bound, color="#b00020", ls="--", lw=1, label=f"bound {spec.bound:g}")
        ax.set_ylabel(f"|{spec.signal}| [{_unit(units.get(spec.signal, ''))}]", fontsize=8)
    elif isinstance(spec, PeakError):
        _window(ax, t_fail, t_end, "after the failure")
        ax.plot(t, history["e_norm"], label="||x - x_m||_2 (samples; the peak is over every step)")
        ax.axhline(spec.bound, color="#b00020", ls="--", lw=1, label=f"bound {spec.bound:g}")
        ax.set_ylabel(f"||x - x_m||_2 [{_unit(units['e_norm'])}]", fontsize=8)
    elif isinstance(spec, Reconverge):
        _window(ax, t_fail, min(t_fail + spec.within, t_end), f"back within {spec.within:g} s")
        ax.plot(t, np.abs(history[spec.signal]), label=f"|{spec.signal}|")
        ax.axhline(spec.tolerance, color="#b00020", ls="--", lw=1, label=f"tolerance {spec.tolerance:g}")
        ax.set_ylabel(f"|{spec.signal}| [{_unit(units.get(spec.signal, ''))}]", fontsize=8)
    elif isinstance(spec, SaturationTime):
        _window(ax, t_fail, t_end, "after the failure")
        for u in [c[2:] for c in history.columns if c.startswith("u_")]:
            ax.plot(t, history[f"uc_{u}"] - history[f"u_{u}"], label=f"u_c - u of {u} (nonzero: saturated)")
        ax.set_ylabel(f"u_c - u [{_unit(campaign.first_scenario.loop.plant.input_units[0])}]",
                      fontsize=8)  # fmt: skip
    elif isinstance(spec, Divergence):
        x = history[[c for c in history.columns if c.startswith("x_")]].to_numpy()
        bound = campaign.scenario(campaign.parameters[int(row.scenario)]).divergence_bound
        ax.semilogy(t, np.linalg.norm(x, axis=1), label="||x||_2")
        ax.axhline(bound, color="#b00020", ls="--", lw=1, label=f"divergence bound {bound:g}")
        ax.set_ylabel(f"||x||_2 [{_unit(units['e_norm'])}]", fontsize=8)
    elif isinstance(spec, Stl):
        start = t_fail if spec.origin == "failure" else 0.0
        for lo, hi in _stl_windows(spec.formula):
            _window(ax, start + lo, min(start + hi, t_end), f"formula's window [{lo:g}, {hi:g}] s")
        for name in spec.used_signals():
            ax.plot(t, history[name], label=name)
        for value in _stl_bounds(spec.formula):
            ax.axhline(value, color="#b00020", ls="--", lw=1, label=f"bound {value:g}")
            if "abs(" in spec.formula:
                ax.axhline(-value, color="#b00020", ls="--", lw=1)
        ax.set_ylabel(f"signals [{_unit(campaign.units(spec))}]", fontsize=8)
    ax.axvline(t_fail, color="0.4", lw=0.8)
    ax.legend(fontsize=7, loc="upper right")


def _stl_windows(formula: str) -> list[tuple[float, float]]:
    """The ``[a:b]`` time intervals of an STL formula (s)."""
    return [(float(a), float(b)) for a, b in re.findall(r"\[\s*([-+0-9.eE]+)\s*:\s*([-+0-9.eE]+)\s*\]", formula)]


def _stl_bounds(formula: str) -> list[float]:
    """The constants an STL formula compares its signals with (``< 0.05``, ``>= -1``)."""
    return sorted({float(v) for v in re.findall(r"[<>]=?\s*([-+]?[0-9.]+(?:[eE][-+]?[0-9]+)?)", formula)})


def _rlas_plane(spec: RlasModes, campaign: Campaign, rows: pd.DataFrame) -> str:
    """RLAS eigenvalues of the worst scenarios in the s-plane with the spec's region: lines of
    constant zeta, arcs of constant omega_n, the tau limit."""
    from vadapt.analysis.flying_qualities import get_spec

    fig, axes = figure(1, 1, width=7.0, height=4.2)
    ax = axes[0, 0]
    reach = 1.0
    limits = None
    for _, row in rows.iterrows():
        info = json.loads(row[f"detail.{spec.name}"])
        sc = campaign.scenario(campaign.parameters[int(row.scenario)])
        limits = get_spec(info["spec"], n_alpha=sc.rlas.n_alpha, tau_max=sc.rlas.tau_max)
        lam = []
        for md in info["modes"]:
            if md["kind"] == "oscillatory":
                z, w = md["zeta"], md["omega_n"]
                lam.append(complex(-z * w, w * math.sqrt(max(0.0, 1 - z * z))))
            elif md["kind"] == "zero":  # a zero eigenvalue beyond the structural ones (it fails the spec)
                lam.append(0j)
            else:
                lam.append(complex(-1.0 / md["tau"], 0.0))
        lam = np.array(lam)
        reach = max(reach, float(np.abs(lam).max(initial=1.0)))
        ax.plot(lam.real, lam.imag, "x", ms=8, mew=2, label=f"scenario {int(row.scenario)}")
        ax.plot(lam.real, -lam.imag, "x", ms=8, mew=2, color=ax.lines[-1].get_color())
    if limits is not None and hasattr(limits, "zeta_min"):  # a short-period spec's region (a lateral one: points only)
        reach = 1.2 * max(reach, limits.omega_min)
        for z in (limits.zeta_min, limits.zeta_max):
            if 0 < z < 1:
                w = np.array([0.0, reach])
                ax.plot(-z * w, w * math.sqrt(1 - z * z), "--", color="#b00020", lw=1)
                ax.plot(-z * w, -w * math.sqrt(1 - z * z), "--", color="#b00020", lw=1)
                ax.text(-z * reach, reach * math.sqrt(1 - z * z), f" zeta = {z:g}", fontsize=7, color="#b00020")
        phi = np.linspace(math.pi / 2, 3 * math.pi / 2, 100)
        for w in (limits.omega_min, limits.omega_max):
            if 0 < w < 2 * reach:
                ax.plot(w * np.cos(phi), w * np.sin(phi), ":", color="#b00020", lw=1)
                ax.text(-w * 0.71, -w * 0.71, f"omega_n = {w:.3g} rad/s ", fontsize=7, color="#b00020",
                        ha="right", va="top")  # fmt: skip
        if np.isfinite(limits.tau_max):
            ax.axvline(-1.0 / limits.tau_max, color="#7b2cbf", ls="-.", lw=1, label=f"tau = {limits.tau_max:g} s")
        ax.set_title(f"spec {limits.name}: oscillatory modes belong between the dashed zeta lines and the "
                     "dotted omega_n arcs", fontsize=8)  # fmt: skip
    ax.axvline(0.0, color="0.3", lw=0.8)
    ax.set_xlim(-reach, 0.1 * reach)
    ax.set_ylim(-reach, reach)
    ax.set_aspect("equal", adjustable="box")  # arcs of constant omega_n are circles
    ax.set_xlabel("real part [1/s]")
    ax.set_ylabel("imaginary part [rad/s]")
    ax.legend(fontsize=7, loc="lower left")
    return _png(fig, f"RLAS eigenvalues of the worst scenarios for {spec.name}", f"worst-{_slug(spec.name)}")


def _history(spec: Spec, campaign: Campaign, row: pd.Series, history: pd.DataFrame) -> str:
    """Figure of one stored time history (``history``: its rows of ``histories.parquet``): the
    spec's own signal with its bound and window first, then states and inputs."""
    columns = list(history.columns)
    states = [c[2:] for c in columns if c.startswith("x_")][:3]
    inputs = [c[2:] for c in columns if c.startswith("u_")]
    units = campaign.signal_units
    t_fail = float(row["t_fail_s"])
    fig, axes = figure(len(states) + 2, 1, width=9.0, height=2.0)
    t = history["time_s"].to_numpy()
    _spec_panel(axes[0, 0], spec, campaign, row, history)
    for k, s in enumerate(states):
        ax = axes[k + 1, 0]
        ax.plot(t, history[f"x_{s}"], label=f"{s} (plant)")
        ax.plot(t, history[f"xm_{s}"], "--", label=f"{s} (reference model)")
        ax.set_ylabel(f"{s} [{_unit(units.get(f'x_{s}', ''))}]", fontsize=8)
    ax = axes[-1, 0]
    for u in inputs:
        ax.plot(t, history[f"u_{u}"], label=f"u {u} (applied)")
        ax.plot(t, history[f"uc_{u}"], ":", label=f"u_c {u} (commanded)")
    in_units = sorted({units.get(f"u_{u}", "") for u in inputs})
    ax.set_ylabel(f"inputs [{_unit(', '.join(in_units))}]", fontsize=8)
    ax.set_xlabel("time [s]")
    for ax in axes.flat[1:]:
        ax.axvline(t_fail, color="0.4", lw=0.8)
        ax.legend(fontsize=7, loc="upper right")
    rob = row[f"robustness.{spec.name}"]
    title = (
        f"Scenario {int(row.scenario)}, worst for {spec.name}: robustness {_num(rob, _unit(campaign.units(spec)))}"
        f" (grey line: failure at {t_fail:g} s; shaded: the spec's window)"
    )
    return _png(fig, title, f"worst-{_slug(spec.name)}")  # fmt: skip


def _rlas_table(spec: RlasModes, rows: pd.DataFrame, campaign: Campaign) -> str:
    out = []
    ref = campaign.first_scenario.loop.law.reference
    from vadapt.sim.trajectory import per_element_unit

    cmd_units = _unit(per_element_unit(ref.command_names, ref.command_units))
    for _, row in rows.iterrows():
        info = json.loads(row[f"detail.{spec.name}"])
        command = ", ".join(f"{v:g}" for v in np.atleast_1d(info["delta_c"])) + f" ({cmd_units})"
        for md in info["modes"]:
            out.append([_link(int(row.scenario)), info["spec"], command, md["kind"],
                        _num(md["zeta"]), _num(md["omega_n"]), _num(md["tau"]),
                        _num(md["margin"]), _verdict(md["margin"] is None or md["margin"] > 0)])  # fmt: skip
    header = ["scenario", "spec", "delta_c", "mode", "zeta (dimensionless)", "omega_n [rad/s]", "tau [s]",
              "margin (relative, dimensionless)", "verdict"]  # fmt: skip
    return _table(header, out, raw=True)


#: The columns of the overall verdict's table.
VERDICT_COLUMNS = ["spec", "requirement", "verdict", "passed", "pass rate", "not verified", "worst robustness",
                   "worst scenario"]  # fmt: skip
#: The not-verified scenarios a report lists per spec (the results keep every one).
NOT_VERIFIED_SHOWN = 20


def _not_verified(spec: Spec, df: pd.DataFrame) -> str:
    """The scenarios of flown runs where ``spec`` has no robustness (NaN: not computed, counted as
    failed), each with why (the detail; an ``rlas`` spec's ``not_verified`` reason); "" if none."""
    gone = df[not_verified(df, spec.name)]
    if gone.empty:
        return ""

    def why(detail: str) -> str:
        try:
            info = json.loads(detail)
        except ValueError:
            return detail
        return info.get("not_verified", detail) if isinstance(info, dict) else detail

    rows = [[str(int(r.scenario)), html.escape(why(r[f"detail.{spec.name}"]))]
            for _, r in gone.head(NOT_VERIFIED_SHOWN).iterrows()]  # fmt: skip
    more = f" (the first {NOT_VERIFIED_SHOWN} shown; the results hold all)" if len(gone) > NOT_VERIFIED_SHOWN else ""
    head = f"<p>{len(gone)} scenarios not verified (no robustness: not computed, counted as failed){more}:</p>"
    return head + _table(["scenario", "why"], rows, raw=True)


def _worst_cases(campaign: Campaign, df: pd.DataFrame, histories: pd.DataFrame | None, worst: int) -> str:
    parts = []
    for spec in campaign.specs:
        rows = df.loc[worst_rows(df, spec.name, worst)]
        units = _unit(campaign.units(spec))
        parts.append(f'<h3 id="spec-{_slug(spec.name)}">{html.escape(spec.name)}: '
                     f"{html.escape(spec.describe())}</h3>")  # fmt: skip
        header = ["scenario", *(d.key for d in campaign.dimensions), f"robustness [{units}]", "detail"]
        plotted = isinstance(spec, RlasModes)  # the s-plane shows every row; a time history only the first
        table_rows = [[_link(int(r.scenario), spec.name if (i == 0 or plotted) else None),
                       *(html.escape(_value(r[f"param.{d.key}"])) for d in campaign.dimensions),
                       html.escape(_num(r[f"robustness.{spec.name}"])),
                       "modal table below" if plotted else html.escape(r[f"detail.{spec.name}"])]
                      for i, (_, r) in enumerate(rows.iterrows())]  # fmt: skip
        parts.append(_table(header, table_rows, raw=True))
        parts.append(_not_verified(spec, df))
        if isinstance(spec, RlasModes):
            flown = rows[rows.rejected == ""] if "rejected" in rows else rows  # a rejected row has no modes
            parts.append(_rlas_table(spec, flown, campaign))
            parts.append(_rlas_plane(spec, campaign, flown))
            continue
        first = rows.iloc[0]
        history = None if histories is None else histories[histories.scenario == first.scenario]
        if history is None or history.empty:
            parts.append(f'<p id="worst-{_slug(spec.name)}">No stored time history of scenario '
                         f"{int(first.scenario)}: the run stores them when every scenario is done (rerun "
                         "<code>vadapt campaign run</code> on the folder).</p>")  # fmt: skip
        else:
            parts.append(_history(spec, campaign, first, history))
    return "\n".join(parts)


def render_report(results: str | Path, out: str | Path, *, worst: int = 3) -> Path:
    """Write the HTML report of the results folder ``results`` to ``out``."""
    if worst < 1:
        raise CampaignError(f"--worst {worst} must be >= 1 (scenarios listed per spec)")
    out = output_file(out)
    store = ResultStore(results)
    manifest = store.manifest
    campaign = store.campaign()
    df = store.read()
    if df.empty:
        raise CampaignError(f"{store.root} has no finished scenarios yet; run the campaign first")
    n = len(df)
    state = "complete" if n == campaign.size else f"incomplete: {n} of {campaign.size} scenarios finished"
    about = [
        ["campaign", campaign.name], ["description", campaign.description or "(none)"],
        ["scenarios", f"{n} of {campaign.size} ({state})"],
        ["random seed", f"{campaign.seed} (numpy default_rng; {campaign.samples} draws per grid cell)"],
        ["chunk", f"{campaign.chunk} scenarios"], ["signal sampling", f"{campaign.sample_dt:g} s"],
        ["vadapt version", f"{manifest['vadapt_version']} (run), {vadapt.__version__} (report)"],
        ["run started (UTC)", manifest["created_utc"]], ["fingerprint", manifest["fingerprint"][:16]],
    ]  # fmt: skip
    reproduce = (f"{manifest['command']}\n# or, from the files this results folder keeps:\n"
                 f"vadapt campaign run {store.root / 'campaign.toml'} --out NEW_RESULTS\n"
                 f"vadapt report NEW_RESULTS --out report.html")  # fmt: skip
    verdicts = []
    for spec in campaign.specs:
        passed = df[f"pass.{spec.name}"].to_numpy()
        rob, unverified = df[f"robustness.{spec.name}"], int(not_verified(df, spec.name).sum())
        k = rob.fillna(np.inf).idxmin()
        verdicts.append([f'<a href="#spec-{_slug(spec.name)}">{html.escape(spec.name)}</a>',
                         html.escape(spec.describe()), _verdict(bool(passed.all())),
                         f"{int(passed.sum())} / {n}", f"{100 * passed.mean():.1f} %", str(unverified),
                         html.escape(_num(rob[k], _unit(campaign.units(spec)))),
                         _link(int(df.scenario[k]), spec.name)])  # fmt: skip
    all_pass = all(bool(df[f"pass.{s.name}"].all()) for s in campaign.specs)
    failing = [s.name for s in campaign.specs if not df[f"pass.{s.name}"].all()]
    overall = ("every specification holds in every scenario" if all_pass else f"{len(failing)} of "
               f"{len(campaign.specs)} specifications fail somewhere: {', '.join(failing)}")  # fmt: skip
    space = [[d.key, d.describe()] for d in campaign.dimensions]
    rejected = df[df.rejected != ""] if "rejected" in df else df.iloc[:0]
    not_flown = "" if rejected.empty else (
        f"<h3>Not flown</h3><p>{len(rejected)} scenarios could not be flown (each fails every spec):</p>"
        + _table(["scenario", *(d.key for d in campaign.dimensions), "reason"],
                 [[int(r.scenario), *(_value(r[f"param.{d.key}"]) for d in campaign.dimensions), r.rejected]
                  for _, r in rejected.iterrows()]))  # fmt: skip
    files = "".join(
        f"<details><summary>{name}</summary><pre>{html.escape((store.root / name).read_text())}</pre></details>"
        for name in ("campaign.toml", "scenario.toml")
    )
    per_spec = "".join(f'<li><a href="#spec-{_slug(sp.name)}">{html.escape(sp.name)}</a></li>' for sp in campaign.specs)
    toc = "".join(f'<li><a href="#{a}">{t}</a>{sub}</li>' for a, t, sub in (
        ("verdict", "Overall verdict", ""), ("run", "What was run", ""), ("maps", "Failure maps", ""),
        ("distributions", "Distributions", ""), ("worst", "Worst cases", f"<ol>{per_spec}</ol>"),
    ))  # fmt: skip
    with mpl.rc_context({"text.parse_math": False}):  # labels are plain text: a '$' in a value is a '$'
        maps = _failure_maps(campaign, df)
        parallel = _parallel(campaign, df) if len(campaign.dimensions) > 2 else ""
        distributions = _distributions(campaign, df)
        worst_cases = _worst_cases(campaign, df, store.read_histories(), worst)
    body = f"""
<h1>Verification report: {html.escape(campaign.name)}</h1>
<h2 id="verdict">Overall verdict</h2>
<p class="overall">{_verdict(all_pass)}: {html.escape(overall)} ({n} scenarios{
        "" if n == campaign.size else f", {campaign.size - n} not run yet"
    }).</p>
<p>Robustness &gt; 0 passes, &lt;= 0 fails; its size is the margin in the units shown. The worst
scenario links to its plot.</p>
{
        _table(
            VERDICT_COLUMNS,
            verdicts,
            raw=True,
            table_id="verdict-table",
        )
    }
<nav id="toc"><h2>Contents</h2><ol>{toc}</ol></nav>
<h2 id="run">What was run</h2>
{_table(["item", "value"], about)}
<p>Reproduce (the same campaign gives the same rows, locally or on a Dask cluster):</p>
<pre>{html.escape(reproduce)}</pre>
<h3>Space</h3>
{_table(["scenario key", "values"], space)}
{not_flown}
{files}
<h2 id="maps">Failure maps</h2>
{maps}
{parallel}
<h2 id="distributions">Distributions</h2>
{distributions}
<h2 id="worst">Worst cases</h2>
<p>The {worst} lowest-robustness scenarios per spec; the time history of the worst one as the run
stored it (sampled every {campaign.sample_dt:g} s), its first panel the spec's own signal with
its bound and the window where the spec applies (shaded).</p>
{worst_cases}
"""
    page = (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>{html.escape(campaign.name)}: verification report</title><style>{_CSS}</style>"
            f"<script>{_SCRIPT}</script></head>\n<body>{body}</body></html>\n")  # fmt: skip
    out.write_text(page)
    return out
