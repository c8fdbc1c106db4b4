"""The ``vadapt`` command line (Typer). Errors print as one line on stderr with exit code 2."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from vadapt import limits
from vadapt.errors import VadaptError, VerdictError
from vadapt.strict_json import dumps

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Design and verify adaptive flight controllers (MRAC, RLAS, TSH).")  # fmt: skip
console = Console()


def _version(value: bool) -> None:
    if value:
        from vadapt import __version__

        typer.echo(f"vadapt {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print vadapt's version and exit.")
    ] = False,
    max_steps: Annotated[
        float, typer.Option("--max-steps", help="Largest number of integration steps of one simulation (t_final / dt).")
    ] = limits.Limits.max_steps,
    max_memory_gb: Annotated[
        float, typer.Option("--max-memory-gb", help="Largest estimated memory of one request (GB).")
    ] = limits.Limits.max_memory_gb,
    max_states: Annotated[
        int, typer.Option("--max-states", help="Largest number of plant states (kernel: n^2, Lyapunov solve: n^3).")
    ] = limits.Limits.max_states,
) -> None:
    """Design and verify adaptive flight controllers (MRAC, RLAS, TSH).

    Requests larger than the limits below are refused before they start, with the estimate.
    """
    from vadapt.progress import enable

    # figures go to files (a notebook importing vadapt keeps its own backend); matplotlib reads
    # MPLBACKEND when a command first imports it: importing it here cost every command 0.2 s
    if "matplotlib" in sys.modules:
        sys.modules["matplotlib"].use("Agg")
    else:
        os.environ["MPLBACKEND"] = "Agg"
    enable()  # progress bars (terminal) or periodic lines (logs) on stderr
    try:
        limits.set_limits(max_steps=max_steps, max_memory_gb=max_memory_gb, max_states=max_states)
    except VadaptError as exc:
        _fail(exc)


def _register_campaign() -> None:
    from vadapt.campaign.cli import campaign_app, report

    app.add_typer(campaign_app, name="campaign")
    app.command("report")(report)


JsonFlag = Annotated[bool, typer.Option("--json", help="Print machine-readable JSON.")]
ThetaXcOption = Annotated[
    str | None,
    typer.Option(
        "--theta-xc", help="Override theta_xc: comma-separated, row-major (m x n), input units per state unit."
    ),
]
DeltaCOption = Annotated[
    str | None,
    typer.Option(
        "--delta-c",
        help="Constant command, one value per channel, comma-separated (the commands' units, rad for delta_c).",
    ),
]


def _fail(exc: Exception) -> None:
    """One line on stderr; exit 1 for a verdict that cannot be given, 2 for bad input."""
    typer.echo(f"error: {exc}", err=True)
    raise typer.Exit(1 if isinstance(exc, VerdictError) else 2)


def _with_lyapunov(case, ds):
    """Add ``V(t)`` of (2.10)/(4.20) to a full trajectory when the ideal gains exist."""
    from vadapt.analysis.lyapunov import lyapunov
    from vadapt.errors import MatchingError

    try:
        V = lyapunov(case, ds)
    except MatchingError:
        return ds  # no ideal gains after the failure: V is undefined
    ds = ds.assign(lyapunov=(("scenario", "time"), V.values[None]))
    ds["lyapunov"].attrs |= {"long_name": V.attrs.get("long_name", "Lyapunov function"),
                             "units": "sum of squares weighted by P and the inverse rates, (2.10)/(4.20)"}  # fmt: skip
    return ds


def _shown(unit: str) -> str:
    """A unit as printed next to a number: "1" (dimensionless) in words, "" as "unit not given"."""
    return {"1": "dimensionless", "": "unit not given", "1/1": "dimensionless"}.get(unit, unit)


def _num(v: float) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


@app.command()
def simulate(
    scenario: Path,
    json_out: JsonFlag = False,
    out: Annotated[Path | None, typer.Option("--out", help="Write the trajectory (netCDF).")] = None,
    baseline: Annotated[bool, typer.Option(help="Simulate the fixed-gain baseline instead.")] = False,
) -> None:
    """Simulate a scenario; print its tracking-error metrics."""
    from vadapt.output import output_file
    from vadapt.scenario import load_scenario
    from vadapt.sim.simulate import save_trajectory

    try:
        if out is not None:
            output_file(out)
        sc = load_scenario(scenario)
        ds = sc.run(baseline=baseline, save="full" if out else "metrics")
        t_from = float(ds.metrics_from[0])
        met = {k: float(ds[k][0]) for k in ("error_rms", "error_max", "error_final")}
        sat = dict(zip(ds.input.values.tolist(), ds.saturated_fraction[0].values.tolist(), strict=True))
        horizon = float(ds.attrs["t_final_s"])
        if out and not baseline and sc.loop.law.gains.adaptive and sc.batched:
            ds = _with_lyapunov(sc.case, ds)  # V of the plant simulated (a JSBSim run has no exact V)
        if out:
            save_trajectory(ds, str(out))
    except VadaptError as exc:
        _fail(exc)
    unit = _shown(ds["error_rms"].attrs["units"])
    result = {
        "scenario": sc.name,
        "controller": "baseline (fixed gains)" if baseline else "adaptive",
        "diverged": bool(ds.diverged[0]),
        "t_diverged": _num(ds.t_diverged[0]),
        "t_final": horizon,
        "metrics_from": t_from,
        **{k: _num(v) for k, v in met.items()},
        "saturated_fraction": {k: _num(v) for k, v in sat.items()},
        "units": {"t_diverged": "s", "t_final": "s", "metrics_from": "s", "error_rms": unit, "error_max": unit,
                  "error_final": unit, "saturated_fraction": "fraction of the time (0-1)"},
    }  # fmt: skip
    if json_out:
        typer.echo(dumps(result, indent=2))
        return
    table = Table(title=f"{sc.name}: {result['controller']}")
    table.add_column("metric")
    table.add_column("value")
    fmt = lambda v, unit: "-" if v is None else f"{v:.4g} {unit}"  # noqa: E731
    table.add_row("diverged", str(result["diverged"]))
    table.add_row("time of divergence", "none (did not diverge)" if result["t_diverged"] is None
                  else f"{result['t_diverged']:.4g} s")  # fmt: skip
    table.add_row("horizon", fmt(result["t_final"], "s"))
    table.add_row("metrics counted from", fmt(result["metrics_from"], "s"))
    table.add_row("RMS of ||x - x_m||_2", fmt(result["error_rms"], f"({unit})"))
    table.add_row("peak of ||x - x_m||_2", fmt(result["error_max"], f"({unit})"))
    table.add_row("final ||x - x_m||_2", fmt(result["error_final"], f"({unit})"))
    for name, frac in result["saturated_fraction"].items():
        table.add_row(f"time saturated, {name}", fmt(None if frac is None else 100 * frac, "%"))
    console.print(table)
    if out:
        console.print(f"trajectory written to {out}")


def _vector(option: str, text: str, size: int) -> np.ndarray:
    """Comma-separated numbers given to ``option``; a one-line error otherwise."""
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise VadaptError(f"{option} {text!r} must be comma-separated numbers") from None
    if values.size != size or not np.all(np.isfinite(values)):
        raise VadaptError(f"{option} needs {size} finite comma-separated numbers, got {text!r}")
    return values


def _operating_point(sc, theta_xc: str | None, delta_c: str | None) -> tuple[np.ndarray, np.ndarray, dict]:
    """The constant command and theta_xc of a scenario's RLAS operating point (options, file, or fig 2-1).

    ``info`` carries ``theta_xc_unusable`` (why) when the fig 2-1 iteration did not converge.
    """
    from vadapt.analysis.rlas import choose_theta_xc

    law = sc.loop.law
    dc = np.array(sc.rlas.delta_c) if delta_c is None else _vector("--delta-c", delta_c, law.l)
    if theta_xc is not None:
        given, source = _vector("--theta-xc", theta_xc, law.m * law.n), "--theta-xc"
    else:
        given, source = sc.rlas.theta_xc, "scenario file"
    th, info = choose_theta_xc(sc.case, dc, dt=sc.dt, given=given, source=source)
    if info.get("converged") is False:
        info["theta_xc_unusable"] = f"theta_xc estimate (fig 2-1) did not converge: {info['reason']}"
    if info.get("saturated_inputs"):
        info["operating_point_saturated"] = (
            f"the constant command delta_c = {dc.tolist()} (command units) saturates "
            f"{', '.join(info['saturated_inputs'])} at the end of the theta_xc run; the RLAS (2.15) assumes "
            "inactive limits: choose a smaller delta_c (--delta-c or [rlas] delta_c)")  # fmt: skip
    return dc, th, info


def _rlas_result(
    sc,
    theta_xc: str | None,
    delta_c: str | None,
    spec: str | None = None,
    n_alpha: float | None = None,
    tau_max: float | None = None,
) -> dict:
    """The RLAS of a loaded (linear) scenario as ``vadapt rlas --json`` prints it."""
    from vadapt.analysis.flying_qualities import select_modes, spec_for
    from vadapt.analysis.modes import ZERO_TOL, near_zero
    from vadapt.analysis.rlas import rlas
    from vadapt.sim.trajectory import gain_unit, per_element_unit

    dc, th, info = _operating_point(sc, theta_xc, delta_c)
    info["model"] = sc.model
    model = rlas(sc.case, dc, theta_xc=th)
    plant = sc.case.final_plant
    spec = spec_for(spec or sc.rlas.spec, plant.state_names, n_alpha=sc.rlas.n_alpha if n_alpha is None else n_alpha,
                    tau_max=sc.rlas.tau_max if tau_max is None else tau_max)  # fmt: skip
    if spec is None:  # no flying-qualities spec applies to these states: the modes, no verdict
        modes, verdict = model.judged_modes, None
    else:
        modes = select_modes(spec, model.matrix, model.n, plant.state_names, structural_zeros=model.structural_zeros)
        verdict = spec.check(modes)
    zeros, structural = near_zero(model.eigenvalues), model.structural_zeros
    info["zero_modes"] = {"structural": structural, "left_out": min(zeros, structural),
                          "beyond_structural": max(zeros - structural, 0), "tolerance": ZERO_TOL}  # fmt: skip
    why = [info[k] for k in ("theta_xc_unusable", "operating_point_saturated") if k in info]
    if why and verdict is not None:  # modes of an unconverged theta_xc or a saturated loop say nothing
        verdict = verdict | {"pass": False, "reason": "; ".join(why)}
    p = sc.loop.plant
    ref = sc.loop.law.reference
    theta_units = [_shown(gain_unit(ui, us)) for ui in p.input_units for us in p.state_units]
    return {
        "scenario": sc.name,
        "delta_c": [float(v) for v in model.r_c],
        "gamma": model.gamma,
        "theta_xc": model.theta_xc.ravel().tolist(),
        "eigenvalues": [[float(e.real), float(e.imag)] for e in model.eigenvalues],
        "modes": [{k: v for k, v in m.as_dict().items() if k != "eigenvalue"} for m in modes],
        "spec": None if verdict is None else {
            "name": verdict["name"], "pass": verdict["pass"], "axis": spec.axis or "every mode",
            "modes": [{"pass": r["pass"], "reason": r["reason"], "role": r.get("role", m.kind)}
                      for r, m in zip(verdict["modes"], modes, strict=True)]}
                | ({"reason": verdict["reason"]} if "reason" in verdict else {}),
        "units": {"delta_c": _shown(per_element_unit(ref.command_names, ref.command_units)), "gamma": "dimensionless",
                  "theta_xc": theta_units, "eigenvalues": "1/s", "zeta": "dimensionless", "omega_n": "rad/s",
                  "tau": "s", "zero_modes": "counts of eigenvalues with |lambda| < tolerance (1/s)",
                  "theta_end": "gains of Theta = [Theta_x, Theta_r, k_f] (m x p, row by row)"},
        **info,
    }  # fmt: skip


def _mode_cells(mode: dict) -> list[str]:
    """``zeta``, ``omega_n``, ``tau`` of a mode with their units ("n/a" where a mode has none)."""
    return [
        "n/a" if mode["zeta"] is None else f"{mode['zeta']:.4g} (dimensionless)",
        "n/a" if mode["omega_n"] is None else f"{mode['omega_n']:.4g} rad/s",
        "n/a" if mode["tau"] is None else f"{mode['tau']:.4g} s",
    ]


SpecOption = Annotated[
    str | None,
    typer.Option(
        "--spec",
        help="Spec: thesis-3.10, mil-f-8785c-A1 ... -C3 or mil-f-8785c-<class>-A1 ..., "
        "mil-f-8785c-lat-<class>-A1 ... (default: the scenario's [rlas] spec).",
    ),
]
NAlphaOption = Annotated[float | None, typer.Option("--n-alpha", help="n/alpha (g/rad) for the MIL-F-8785C specs.")]
TauMaxOption = Annotated[float | None, typer.Option("--tau-max", help="Max first-order time constant (s).")]


@app.command("rlas")
def rlas_cmd(
    scenario: Path,
    json_out: JsonFlag = False,
    theta_xc: ThetaXcOption = None,
    delta_c: DeltaCOption = None,
    spec: SpecOption = None,
    n_alpha: NAlphaOption = None,
    tau_max: TauMaxOption = None,
) -> None:
    """Build the RLAS (2.15) of a scenario: modal table and specification verdicts (MIL-F-8785C with --spec)."""
    from vadapt.scenario import load_scenario

    try:
        res = _rlas_result(load_scenario(scenario), theta_xc, delta_c, spec, n_alpha, tau_max)
    except VadaptError as exc:
        _fail(exc)
    if json_out:
        typer.echo(dumps(res, indent=2))
        return
    units = res["units"]
    console.print(f"[bold]{res['scenario']}[/bold]: RLAS at delta_c = {res['delta_c']} "
                  f"({units['delta_c']}), gamma = {res['gamma']:.4g} (dimensionless)")  # fmt: skip
    theta = ", ".join(f"{v:.4g} {u}" for v, u in zip(res["theta_xc"], units["theta_xc"], strict=True))
    console.print(f"theta_xc = [{theta}] (row-major m x n; {res['theta_xc_source']})")
    if res["model"] != "the plant itself":
        console.print(f"analysed on {res['model']}")
    for key in ("theta_xc_unusable", "operating_point_saturated"):
        if key in res:
            console.print(f"[yellow]warning: {escape(res[key])}[/yellow]")
    spec = res["spec"]
    table = Table(title="RLAS modes, no flying-qualities spec" if spec is None
                  else f"RLAS {spec['axis']} modes, spec {spec['name']}")  # fmt: skip
    for col in ("mode", "zeta", "omega_n", "tau", *(() if spec is None else ("spec", "why"))):
        table.add_column(col)
    checks = [None] * len(res["modes"]) if spec is None else spec["modes"]
    for mode, chk in zip(res["modes"], checks, strict=True):
        cells = [mode["kind"] if chk is None else chk["role"], *_mode_cells(mode)]
        table.add_row(*cells, *(() if chk is None else ("pass" if chk["pass"] else "FAIL", chk["reason"])))
    console.print(table)
    zm = res["zero_modes"]
    if zm["left_out"] or zm["structural"]:
        console.print(f"left out: {zm['left_out']} zero eigenvalue(s) (|lambda| < {zm['tolerance']:g} 1/s) of the "
                      f"{zm['structural']} structural zero mode(s), m - rank(B Lambda): delta_a in the null space "
                      "of B Lambda, which no error drives")  # fmt: skip
    if zm["beyond_structural"]:
        console.print(f"[yellow]warning: {zm['beyond_structural']} zero eigenvalue(s) beyond the structural ones: "
                      "modes that do not decay (rows 'zero'; every spec fails them)[/yellow]")  # fmt: skip
    if spec is None:
        console.print("no flying-qualities spec applies to this loop's states: set [rlas] spec "
                      "(thesis-3.10 and mil-f-8785c-<A|B|C><1|2|3> need alpha and q, "
                      "mil-f-8785c-lat-<class>-<A|B|C><1|2|3> beta, p and r)")  # fmt: skip
    else:
        console.print(f"overall: {'pass' if spec['pass'] else 'FAIL'}"
                      + (f" ({escape(spec['reason'])})" if "reason" in spec else ""))  # fmt: skip


@app.command()
def verify(
    scenario: Path,
    json_out: JsonFlag = False,
    theta_xc: ThetaXcOption = None,
    delta_c: DeltaCOption = None,
) -> None:
    """RLAS verification (section 2.6): RLAS vs simulation per window, constant command."""
    from vadapt.analysis.rlas import AT_ROUNDING, skill_text
    from vadapt.analysis.rlas import verify as run_verify
    from vadapt.scenario import load_scenario

    try:
        sc = load_scenario(scenario)
        res = _rlas_result(sc, theta_xc, delta_c)
        th = np.array(res["theta_xc"]).reshape(sc.loop.law.m, sc.loop.law.n)
        if res.get("converged") is False:
            raise VerdictError(f"{sc.name}: {res['theta_xc_unusable']}; give rlas.theta_xc or --theta-xc to verify")
        ver = run_verify(sc.case, res["delta_c"], t1=sc.rlas.verify_t1, window=sc.rlas.verify_window,
                         dt=sc.dt, theta_xc=th)  # fmt: skip
    except VadaptError as exc:
        _fail(exc)
    out = {"scenario": sc.name, "delta_c": res["delta_c"], "last_failure_s": sc.case.t_last, **ver.as_dict()}
    if "operating_point_saturated" in res:
        out["operating_point_saturated"] = res["operating_point_saturated"]
    if json_out:
        typer.echo(dumps(out, indent=2))
        return
    if "operating_point_saturated" in out:
        console.print(f"[yellow]warning: {escape(out['operating_point_saturated'])}[/yellow]")
    table = Table(title=f"RLAS vs simulation, {ver.window_s:g} s windows")
    table.add_column("window start t1 [s]")
    table.add_column("relative RMS mismatch of e [%]")
    names = [str(s) for s in ver.trajectory.state.values]
    table.add_column(f"skill over x = x_m per state ({', '.join(names)}) [-]")
    for t, mismatch, w in zip(ver.t1, ver.relative_mismatch, ver.windows, strict=True):
        table.add_row(f"{t:g}", f"{100 * mismatch:.2f}" if np.isfinite(mismatch) else "n/a",
                      ", ".join(skill_text(v) for v in w.skill))  # fmt: skip
    console.print(table)
    if any(np.any(w.at_rounding) for w in ver.windows):
        console.print(f"n/a: {AT_ROUNDING}")
    early = [f"{t:g}" for t in ver.t1 if t < sc.case.t_last]
    if early:
        console.print(f"windows starting before the last failure (t = {sc.case.t_last:g} s): {', '.join(early)} s; "
                      "the RLAS is that of the failed plant, so it describes the windows after it")  # fmt: skip


def _withhold(res: dict, keys: Iterable[str]) -> None:
    """Replace the adaptive loop's predicted margins in ``res`` (``keys``, at its top level) by None,
    keeping them under ``unchecked_margins``: not verified, they are not to be read as results (None
    also stands for an unbounded margin, so ``verified`` says which). The nominal loop alone has no
    adaptive gains, so no free inputs: its margins stay."""
    keys = list(keys)
    res["unchecked_margins"] = {k: res[k] for k in keys}
    res |= dict.fromkeys(keys)


@app.command()
def margins(
    scenario: Path,
    json_out: JsonFlag = False,
    theta_xc: ThetaXcOption = None,
    delta_c: DeltaCOption = None,
    simulated: Annotated[
        bool, typer.Option("--simulated/--no-simulated", help="Also simulate the time-delay margins (bisection).")
    ] = True,
    unchecked_limits: Annotated[
        bool,
        typer.Option(
            "--unchecked-limits",
            help="Print the predicted margins also where free inputs' limits could not be checked (not verified).",
        ),
    ] = False,
) -> None:
    """Stability margins at the plant input (gain, phase, time delay, disk), adaptive and nominal, predicted
    from the linearised loop; time-delay margins also simulated (about the asymptote, and from rest). With
    rank(B Lambda) < m the actuator limits are checked at the gains of the fig 2-1 run, run for them where
    theta_xc is given; where that run gives no gains, the free inputs' limits are unchecked and the adaptive
    loop's predicted margins are not verified (withheld: null in JSON, unless --unchecked-limits)."""
    from vadapt.analysis.margins import SIMULATED_NOTE, converged_gains, predicted_margins, simulated_margins
    from vadapt.scenario import load_scenario

    try:
        sc = load_scenario(scenario)
        dc, th, info = _operating_point(sc, theta_xc, delta_c)
        if "theta_xc_unusable" in info:
            raise VerdictError(f"{sc.name}: {info['theta_xc_unusable']}; give rlas.theta_xc or --theta-xc for margins")
        th_end, why = info.get("theta_end"), ""  # the fig 2-1 run's converged gains: the asymptote's commands
        if th_end is None:  # theta_xc given: where free inputs need them, the fig 2-1 run for the gains alone
            th_end, why = converged_gains(sc.case, dc, dt=sc.dt)
        pred = predicted_margins(sc.case, dc, th, theta_eq=None if th_end is None else np.array(th_end))
        res = {"scenario": sc.name, **pred.as_dict(), "theta_xc_source": info["theta_xc_source"], "model": sc.model}
        src = info["theta_xc_source"]
        only = "" if "theta_end" in info else f" (for the saturation check only; theta_xc from {src})"
        res["theta_eq_source"] = None if pred.theta_eq is None else f"end of the fig 2-1 run{only}"
        note = "; ".join(part for part in (why, pred.saturation_note) if part)
        if note:
            res["saturation_check"] = note
        res["verified"] = not pred.saturation_note  # free inputs unchecked: the margins may be of a clipped loop
        if pred.saturation_note:
            res["not_verified"] = f"not verified: {note}"
            if not unchecked_limits:
                _withhold(res, pred.adaptive.as_dict())
        if sc.batched and simulated:
            res["simulated"] = simulated_margins(sc, dc, th, pred)
        else:
            res["simulated"] = None
            res["simulated_note"] = SIMULATED_NOTE if simulated else "not asked for (--no-simulated)"
    except VadaptError as exc:
        _fail(exc)
    if json_out:
        typer.echo(dumps(res, indent=2))
        return
    console.print(f"[bold]{res['scenario']}[/bold]: loop broken at the plant input, linearised at delta_c = "
                  f"{res['delta_c']} (command units), theta_xc = {np.round(res['theta_xc'], 4).tolist()} "
                  f"(gain units, {res['theta_xc_source']}), gamma = {res['gamma']:.4g} (-)")  # fmt: skip
    withheld = "unchecked_margins" in res
    if not res["verified"]:
        console.print(f"[bold red]NOT VERIFIED[/bold red]: {escape(note)}"
                      + ("; the adaptive loop's predicted margins are withheld (--unchecked-limits prints them, "
                         "still not verified)"
                         if withheld else ""))  # fmt: skip
    elif note:
        console.print(f"[yellow]warning: {escape(note)}[/yellow]")
    verdict = " - adaptive loop NOT VERIFIED (free inputs' limits unchecked)" if not res["verified"] else ""
    table = Table(title=f"Predicted margins (loop at a time for several inputs){verdict}")
    for col in ("quantity", "adaptive loop", "nominal loop alone"):
        table.add_column(col)
    f = lambda v, unit: "-" if v is None else f"{v:.4g} {unit}"  # noqa: E731

    def margin(d: dict, key: str, unit: str) -> str:  # None on a stable loop: no crossover, an unbounded margin
        if withheld and d is res:
            return "not verified"
        if d[key] is not None or not d["stable"]:
            return f(d[key], unit)
        return "none" if key.endswith("rad_s") else f"unbounded (no {'phase' if 'gain' in key else 'gain'} crossover)"

    loops = (res, res["nominal"])
    table.add_row("undelayed closed loop", *("not verified" if withheld and d is res else "stable" if d["stable"]
                                             else "UNSTABLE (no margins)" for d in loops))  # fmt: skip
    several = res.get("unchecked_margins", res)["disk_margin"] is not None  # several inputs
    for key, label, unit in (("delay_margin_s", "time-delay margin" + (" (loop at a time)" if several else ""), "s"),
                             *((("delay_margin_all_inputs_s", "time-delay margin, same delay at every input", "s"),)
                               if several else ()),
                             ("phase_margin_deg", "phase margin", "deg"),
                             ("crossover_rad_s", "gain crossover (of that phase margin)", "rad/s"),
                             ("gain_margin_db", "gain margin nearest 0 dB", "dB"),
                             ("phase_crossover_rad_s", "phase crossover", "rad/s")):  # fmt: skip
        table.add_row(label, *(margin(d, key, unit) for d in loops))
    for d_key, label, unit in (("alpha", "disk margin alpha (all inputs at once)", "-"),
                               ("gain_margin_db", "disk-based gain margin", "dB"),
                               ("phase_margin_deg", "disk-based phase margin", "deg")):  # fmt: skip
        if several or res["nominal"]["disk_margin"] is not None:
            table.add_row(label, *("not verified" if withheld and d is res
                                   else f((d["disk_margin"] or {}).get(d_key), unit) for d in loops))  # fmt: skip
    console.print(table)
    if res["model"] != "the plant itself":
        console.print(f"analysed on {res['model']}")
    sim = res["simulated"]
    if sim is None:
        console.print(f"simulated margins: not computed ({res['simulated_note']})")
        return
    f_s = lambda v: "none found (every delay searched passed)" if v is None else f"{v:.4g} s"  # noqa: E731
    gap = ("" if sim["local_vs_predicted"] is None else
           f" ({100 * sim['local_vs_predicted']:+.2f} % vs predicted"
           + (", a prediction not verified)" if not res["verified"] else ")"))  # fmt: skip
    console.print(f"simulated time-delay margin about the asymptote (local): {f_s(sim['delay_margin_local_s'])}{gap}, "
                  f"resolution {sim['local']['dt_s']:.3g} s")  # fmt: skip
    console.print(f"simulated time-delay margin from rest (the scenario as written): "
                  f"{f_s(sim['delay_margin_from_rest_s'])}, resolution {sim['from_rest']['dt_s']:.3g} s "
                  "(docs/margins.md: why they differ)")  # fmt: skip


@app.command()
def reproduce(
    target: Annotated[str, typer.Argument(help="'all', a chapter or a figure (fig3-4).")] = "all",
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("out"),
    jobs: Annotated[
        int | None,
        typer.Option("--jobs", min=1, help="Chapters run at once, each in its own process [default: the CPU cores]."),
    ] = None,
) -> None:
    """Reproduce the thesis's figures; write PNGs and summary.md."""
    from vadapt.reproduce import cores
    from vadapt.reproduce import reproduce as run

    try:
        rows, figs = run(target, out, jobs=jobs or cores())
    except VadaptError as exc:
        _fail(exc)
    console.print(f"wrote {len(figs)} figures and {len(rows)} summary rows; {out / 'summary.md'} "
                  f"holds every chapter reproduced into {out}")  # fmt: skip


@app.command()
def bounds(
    scenario: Path,
    json_out: JsonFlag = False,
    k_max: Annotated[
        float | None, typer.Option("--k-max", help="Gain-error bound (default: from V(t0) of the scenario).")
    ] = None,
    r_max: Annotated[
        float | None, typer.Option("--r-max", help="Command-norm bound (default: the largest command).")
    ] = None,
) -> None:
    """Boundedness regions of Theorems 4.1 (scalar) / 4.2 (multi-input, elliptical) for a scenario."""
    from vadapt.analysis.bounds import region_at_start
    from vadapt.scenario import load_scenario

    try:
        sc = load_scenario(scenario)
        r_big = float(np.linalg.norm(sc.command.to_schedule(sc.t_final, sc.loop.law.l).largest()))
        region, V0, holds = region_at_start(sc.loop, r_max=r_big if r_max is None else r_max, k_max=k_max)
        res = region.as_dict() | {"V0": V0, "holds_for_initial_conditions": holds}
    except VadaptError as exc:
        _fail(exc)
    if json_out:  # strict JSON: inf and NaN as null
        typer.echo(dumps(res, indent=2))
        return
    from vadapt.analysis.bounds import UNITS
    from vadapt.sim.trajectory import per_element_unit

    plant, law = sc.loop.plant, sc.loop.law
    names = {"state units": _shown(per_element_unit(plant.state_names, plant.state_units)),
             "input units": _shown(per_element_unit(plant.input_names, plant.input_units)),
             "command units": _shown(per_element_unit(law.reference.command_names,
                                                      law.reference.command_units))}  # fmt: skip
    names["gain units"] = ("dimensionless" if {names["state units"], names["input units"]} == {"dimensionless"}
                           else "input unit per state unit")  # fmt: skip

    dimensionless = set(names.values()) == {"dimensionless"}

    def real(unit: str) -> str:
        if dimensionless and unit.startswith(("state", "input", "command", "gain units")):
            return "1/s" if unit.endswith(" s)") else "dimensionless"  # b_p: state per input per s
        for generic, actual in names.items():
            unit = unit.replace(generic, actual)
        return unit

    units = {k: real(v) for k, v in UNITS.items()} | {"V0": "(dimensionless, (4.20))"}
    table = Table(title=f"Theorem {res['theorem']} for {sc.name}")
    table.add_column("quantity")
    table.add_column("value")
    for key, value in res.items():
        unit = units.get(key, "")
        table.add_row(key, f"{value:.4g} {unit}" if isinstance(value, float) else str(value))
    console.print(table)


@app.command()
def trim(
    aircraft: Annotated[str, typer.Argument(help="JSBSim aircraft name.")] = "B747",
    mach: Annotated[float, typer.Option("--mach", help="Mach number.")] = 0.3,
    altitude_m: Annotated[float, typer.Option("--altitude-m", help="Altitude (m).")] = 1000.0,
    json_out: JsonFlag = False,
) -> None:
    """Trim a JSBSim aircraft; print trim values, short-period derivatives and modes."""
    from vadapt.analysis.aircraft import trim_json

    try:
        res = trim_json(aircraft, mach, altitude_m)
    except VadaptError as exc:
        _fail(exc)
    if json_out:
        typer.echo(dumps(res, indent=2, default=float))
        return
    table = Table(title=f"{aircraft} trimmed at Mach {mach:g}, {altitude_m:g} m")
    table.add_column("quantity")
    table.add_column("value")
    table.add_row("airspeed", f"{res['airspeed_mps']:.2f} m/s")
    table.add_row("angle of attack alpha", f"{res['alpha_rad']:.4f} rad ({np.degrees(res['alpha_rad']):.2f} deg)")
    table.add_row("pitch attitude theta", f"{res['theta_rad']:.4f} rad")
    table.add_row("elevator", f"{res['elevator_rad']:.4f} rad")
    table.add_row("throttle", f"{res['throttle']:.3f} (fraction of full, 0-1)")
    for key, value in res["short_period"].items():  # (3.1): alpha_dot = -L_alpha alpha - L_q q
        table.add_row(f"short period {key}", f"{value:.4f} {res['units']['short_period'][key]}")
    console.print(table)
    modes = Table(title="modes of the linearisation at trim")
    for col in ("model", "mode", "zeta", "omega_n", "tau"):
        modes.add_column(col)
    named = {"longitudinal": "4-state longitudinal", "short_period_approximation": "2-state short period"}
    for key, label in named.items():
        for md in res["modes"][key]:
            modes.add_row(label, md["kind"], *_mode_cells(md))
    console.print(modes)


@app.command()
def design(
    scenario: Path,
    spec: Annotated[str, typer.Option("--spec", help="Spec name: thesis-3.10 or mil-f-8785c-A1 ...")] = "thesis-3.10",
    tau_max: Annotated[float | None, typer.Option("--tau-max", help="Max first-order time constant (s).")] = None,
    n_alpha: Annotated[float | None, typer.Option("--n-alpha", help="n/alpha (g/rad) for MIL specs.")] = None,
    delta_c: Annotated[
        list[float] | None,
        typer.Option("--delta-c", help="Command level (single-command scenarios; repeat for several)."),
    ] = None,
    ranges: Annotated[
        list[str] | None,
        typer.Option("--range", help="NAME=LO:HI uncertainty range, e.g. lambda_scale=0.5:1 or A[1,0]=-3.3:0; repeat."),
    ] = None,
    seed: Annotated[int, typer.Option(help="Optimiser seed.")] = 0,
    maxiter: Annotated[int, typer.Option(help="Optimiser generations.")] = 30,
    json_out: JsonFlag = False,
) -> None:
    """Synthesise Gamma and Q so every RLAS in the uncertainty box meets the spec (largest margin)."""
    from vadapt.analysis.design import design_json
    from vadapt.analysis.flying_qualities import get_spec
    from vadapt.scenario import load_scenario

    try:
        sc = load_scenario(scenario)
        box = {}
        for item in ranges or []:
            name, _, span = item.partition("=")
            lo, _, hi = span.partition(":")
            try:
                box[name.strip()] = (float(lo), float(hi))
            except ValueError:
                raise VadaptError(f"--range {item!r} must look like NAME=LO:HI with numbers") from None
        commands = [np.array(sc.rlas.delta_c)] if not delta_c else [[v] for v in delta_c]
        res = design_json(sc.case, get_spec(spec, n_alpha=n_alpha, tau_max=tau_max),
                          commands=commands, verify_t1=sc.rlas.verify_t1, verify_window=sc.rlas.verify_window,
                          dt=sc.dt, name=sc.name, ranges=box or None, seed=seed, maxiter=maxiter)  # fmt: skip
    except VadaptError as exc:
        _fail(exc)
    if json_out:
        typer.echo(dumps(res, indent=2, default=float))
    else:
        _print_design(res)
    if not res["verdict"]["pass"]:
        typer.echo(f"FAIL: {res['verdict']['reason']}", err=True)
        raise typer.Exit(1)


def _print_design(res: dict) -> None:
    """``vadapt design`` without ``--json``: gains, passes, worst corner, verification, verdict."""
    from vadapt.analysis.rlas import UNDEFINED_MISMATCH

    d, v = res["design"], res["verification"]
    f = lambda x: "-" if x is None else f"{x:.4g}"  # noqa: E731
    console.print(f"[bold]{res['scenario']}[/bold]: design for spec {d['spec']}")
    gains = Table(title="Synthesised gains (diagonals)")
    gains.add_column("matrix")
    gains.add_column("diagonal")
    diag = lambda xs: ", ".join(f"{x:.4g}" for x in xs)  # noqa: E731
    gains.add_row("Gamma_omega [adaptation rates, as in [adaptive] Gamma]", diag(d["Gamma_omega_diag"]))
    gains.add_row("Q [Lyapunov weight, -]", diag(d["Q_diag"]))
    console.print(gains)
    passes = Table(title="Passes (fig 2-1 over the box): worst-case spec margin, relative (-)")
    for col in ("pass", "margin optimised [-]", "margin, theta_xc re-estimated [-]", "evaluations", "kept"):
        passes.add_column(col)
    for it in d["iterations"]:
        passes.add_row(str(it["pass"]), f"{it['margin_optimised']:+.4f}", f"{it['margin']:+.4f}",
                       str(it["evaluations"]), "<- best" if it["pass"] == d["chosen_pass"] else "")  # fmt: skip
    console.print(passes)
    w = d["worst_corner"]
    modes = Table(title=f"RLAS modes at the worst corner ({w['failure']}, r_c = {w['r_c']} command units)")
    for col in ("kind", "zeta [-]", "omega_n [rad/s]", "tau [s]"):
        modes.add_column(col)
    for md in d["worst_modes"]:
        modes.add_row(md["kind"], f(md["zeta"]), f(md["omega_n"]), f(md["tau"]))
    console.print(modes)
    console.print(f"worst-case margin {d['margin']:+.4f} (-); binding: {'; '.join(d['binding_constraints'])}")
    ver = Table(title=f"Verification (2.6) at the worst corner, {v['window_s']:g} s windows")
    ver.add_column("window start t1 [s]")
    ver.add_column("relative RMS mismatch of e [%]")
    for row in v["windows"]:
        mismatch = row["relative_mismatch"]
        ver.add_row(f"{row['t1']:g}", UNDEFINED_MISMATCH if mismatch is None else f"{100 * mismatch:.2f}")
    console.print(ver)
    dom = Table(title=f"Dominant mode, RLAS vs simulation (fit over {v['fit_window_s']} s)")
    for col in ("", "zeta [-]", "omega_n [rad/s]", "tau [s]", "spec margin [-]"):
        dom.add_column(col)
    for label, key, margin in (("RLAS", "predicted_dominant", "predicted_margin"),
                               ("simulation", "measured_dominant", "measured_margin")):  # fmt: skip
        md = v[key] or {"zeta": None, "omega_n": None, "tau": None}
        dom.add_row(label, f(md["zeta"]), f(md["omega_n"]), f(md["tau"]),
                    "not measured" if v[margin] is None else "no limit applies" if v[margin] == np.inf
                    else f"{v[margin]:+.4f}")  # fmt: skip
    console.print(dom)
    verdict = res["verdict"]
    console.print(f"[bold]{'PASS' if verdict['pass'] else 'FAIL'}[/bold]: {verdict['reason']}")


@app.command()
def bench(
    quick: Annotated[bool, typer.Option("--quick", help="Smaller sweeps (a few minutes).")] = False,
    json_out: JsonFlag = False,
    out: Annotated[Path, typer.Option("--out", help="Folder for bench.json and the plot.")] = Path("docs"),
) -> None:
    """Benchmark the simulator against python-control, SciPy and a plain numba RK4 at equal accuracy;
    campaign throughput."""
    from vadapt.benchmark import main as bench_main

    bench_main([*(["--quick"] if quick else []), *(["--json"] if json_out else []), "--out", str(out)])


_register_campaign()


def main() -> None:
    """Entry point that never shows a traceback for a vadapt error."""
    try:
        app()
    except VadaptError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(2)
