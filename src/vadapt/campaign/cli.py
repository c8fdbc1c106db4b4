"""Command line of campaigns: ``vadapt campaign run|search`` (:data:`campaign_app`) and ``vadapt report``.

Errors print as one line on stderr with exit code 2. ``python -m vadapt.campaign.cli`` runs the
same commands (``campaign run ...``, ``report ...``) on their own.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from vadapt.errors import VadaptError
from vadapt.progress import progress
from vadapt.strict_json import dumps

campaign_app = typer.Typer(add_completion=False, no_args_is_help=True,
                           help="Failure campaigns: run a scenario space, search for the worst case.")  # fmt: skip
console = Console()


def _fail(exc: Exception) -> None:
    typer.echo(f"error: {exc}", err=True)
    raise typer.Exit(2)


@campaign_app.command("run")
def run(
    campaign: Annotated[Path, typer.Argument(help="Campaign file (TOML, docs/campaigns.md).")],
    out: Annotated[Path, typer.Option("--out", help="Results folder (created, or resumed).")],
    scheduler: Annotated[
        str | None, typer.Option("--scheduler", help="Dask scheduler, tcp://HOST:PORT (default: run locally).")
    ] = None,
    workers: Annotated[
        int | None, typer.Option("--workers", min=1, help="Local processes for JSBSim flights (default: all cores).")
    ] = None,
) -> None:
    """Run a campaign into a results folder; rerun the same command to resume after a kill."""
    from vadapt.campaign.execute import run_campaign
    from vadapt.campaign.space import load_campaign
    from vadapt.campaign.store import ResultStore, not_verified

    command = ["vadapt", "campaign", "run", str(campaign), "--out", str(out)]
    try:
        camp = load_campaign(campaign)
        notify = lambda text: typer.echo(f"note: {text}", err=True)  # noqa: E731
        store = ResultStore.create(out, camp, command, notify)
        start = time.perf_counter()
        with progress(f"campaign {camp.name}", total=camp.size, unit="scenarios") as bar:
            summary = run_campaign(camp, store, scheduler=scheduler, notify=notify, progress=bar.update,
                                   workers=workers)  # fmt: skip
        df = store.read()
    except VadaptError as exc:
        _fail(exc)
    seconds = time.perf_counter() - start
    console.print(f"{summary.scenarios} scenarios in {out}: {summary.computed} run in {seconds:.1f} s, "
                  f"{summary.resumed} already done")  # fmt: skip
    table = Table(title="verdict per spec")
    for col in ("spec", "passed", "pass rate", "not verified", "worst robustness"):
        table.add_column(col)
    for spec in camp.specs:
        passed, rob = df[f"pass.{spec.name}"], df[f"robustness.{spec.name}"]
        worst = f"{rob.min():.4g} {camp.units(spec)}" if rob.notna().any() else "n/a (none verified)"
        table.add_row(spec.name, f"{int(passed.sum())} / {len(df)}", f"{100 * passed.mean():.1f} %",
                      str(int(not_verified(df, spec.name).sum())), worst)  # fmt: skip
    console.print(table)
    if "rejected" in df and (df.rejected != "").any():
        console.print(f"not flown: {int((df.rejected != '').sum())} scenarios (each fails every spec): the rejected "
                      "column of the results says why")  # fmt: skip
    if any(not_verified(df, s.name).any() for s in camp.specs):
        console.print("not verified: robustness NaN (not computed; counted as failed): the detail.<spec> column "
                      "of the results says why (vadapt report RESULTS lists them)")  # fmt: skip


@campaign_app.command("search")
def search(
    campaign: Annotated[Path, typer.Argument(help="Campaign file (TOML).")],
    spec: Annotated[str, typer.Option("--spec", help="Name of the spec whose robustness to minimise.")],
    budget: Annotated[
        int, typer.Option("--budget", help="Simulations for the optimiser (as many again for the random baseline).")
    ] = 200,
    out: Annotated[Path, typer.Option("--out", help="Worst scenario found (scenario TOML).")] = Path("worst.toml"),
    seed: Annotated[int, typer.Option("--seed", help="Seed of the optimiser and the random baseline.")] = 0,
    json_out: Annotated[bool, typer.Option("--json", help="Print machine-readable JSON.")] = False,
    workers: Annotated[
        int | None, typer.Option("--workers", min=1, help="Local processes for JSBSim flights (default 1).")
    ] = None,
) -> None:
    """Worst-case search: differential evolution vs uniform random sampling at the same budget."""
    from vadapt.campaign.search import robustness_text, worst_case, write_worst
    from vadapt.campaign.space import load_campaign
    from vadapt.output import output_file

    try:
        output_file(out)
        camp = load_campaign(campaign)
        start = time.perf_counter()
        result = worst_case(camp, spec, budget, seed=seed, workers=workers)
        path = write_worst(camp, result, out)
    except VadaptError as exc:
        _fail(exc)
    seconds = time.perf_counter() - start
    if json_out:
        typer.echo(dumps(result.as_dict() | {"worst_scenario_file": str(path), "seconds": seconds}, indent=2))
        return
    units = camp.units(result.spec)
    table = Table(title=f"worst case of {spec} ({result.spec.describe()}), {seconds:.1f} s")
    for col in ("method", "simulations", "worst verified robustness", "first violation at",
                "not verified (simulations / scenarios)"):  # fmt: skip
        table.add_column(col)
    for o in (result.optimiser, result.random):
        hit = "none found" if o.first_violation is None else f"simulation {o.first_violation}"
        worst = "n/a (none verified)" if math.isnan(o.robustness) else robustness_text(o.robustness, units)
        missing = f"[bold red]{o.not_verified} / {len(o.unverified)}[/bold red]" if o.unverified else "0"
        table.add_row(o.method, str(o.evaluations), worst, hit, missing)
    console.print(table)
    unverified = [u for o in (result.optimiser, result.random) for u in o.unverified]
    if unverified:
        shown = 5
        console.print(f"[bold red]NOT VERIFIED[/bold red]: {len(unverified)} scenarios had no robustness (NaN: the "
                      "spec could not be computed; a campaign run fails them). The search ranks them below every "
                      "violation and steers towards them; none is counted as passing or in the worst "
                      "robustness:")  # fmt: skip
        for u in unverified[:shown]:
            console.print(f"  {escape(u.describe())}", soft_wrap=True)
        if len(unverified) > shown:
            console.print(f"  ... {len(unverified) - shown} more, listed in {path} (and by --json)")
    if all(math.isnan(o.robustness) for o in (result.optimiser, result.random)):
        console.print(f"no simulation of the search was verified: {path} holds the first scenario it evaluated")
        return
    console.print(f"worst verified scenario written to {path} (replay: vadapt simulate {path})")


def report(
    results: Annotated[Path, typer.Argument(help="Results folder of `vadapt campaign run`.")],
    out: Annotated[Path, typer.Option("--out", help="HTML file to write.")] = Path("report.html"),
    worst: Annotated[int, typer.Option("--worst", help="Worst scenarios listed per spec.")] = 3,
) -> None:
    """Write the self-contained HTML verification report of a campaign's results."""
    from vadapt.campaign.report import render_report

    try:
        path = render_report(results, out, worst=worst)
    except VadaptError as exc:
        _fail(exc)
    console.print(f"report written to {path} ({path.stat().st_size / 1e6:.2f} MB)")


def main() -> None:
    """``python -m vadapt.campaign.cli``: the campaign commands and ``report`` on their own."""
    import matplotlib

    from vadapt.progress import enable

    matplotlib.use("Agg")  # the report's figures go to files
    enable()
    app = typer.Typer(add_completion=False, no_args_is_help=True)
    app.add_typer(campaign_app, name="campaign")
    app.command("report")(report)
    try:
        app()
    except VadaptError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
