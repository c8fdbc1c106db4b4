"""``vadapt reproduce``: run the thesis reproductions and write figures plus ``summary.md``.

Each chapter's rows are kept in ``OUT/summary/<chapter>.json``; ``OUT/summary.md`` is rebuilt
from every chapter file present, in the order of :data:`CHAPTERS`. Reproducing one chapter or
figure therefore replaces that chapter's rows and keeps the others of an earlier ``make demo``.

Chapters are independent, so ``jobs > 1`` runs them in that many worker processes at once (a
first run is mostly numba compiling each loop structure's kernel, one core per compile). Each
chapter's file is written as soon as it finishes, so a chapter that fails, or an interrupted run,
keeps the chapters that finished; a chapter that fails does not stop the others.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path

from vadapt.errors import ScenarioError
from vadapt.experiments.summary import SummaryRow, write_summary
from vadapt.output import output_folder
from vadapt.progress import progress

CHAPTERS = {
    "chapter3": "vadapt.experiments.chapter3",
    "chapter3_nonlinear": "vadapt.experiments.chapter3_nonlinear",
    "chapter4": "vadapt.experiments.chapter4",
    "chapter5": "vadapt.experiments.chapter5",
    "chapter5_jsbsim": "vadapt.experiments.chapter5_jsbsim",
    "chapter6": "vadapt.experiments.rate_limits",
    "beyond": "vadapt.experiments.beyond",
    "margins": "vadapt.experiments.margins",
    "modifications": "vadapt.experiments.modifications",
}


def chapters_for(target: str) -> list[str]:
    """Chapters to run for ``all``, a chapter name, or a figure name such as ``fig3-4``."""
    if target == "all":
        return list(CHAPTERS)
    if target in CHAPTERS:
        return [target]
    if target.startswith("fig"):
        chapter, _, number = target[3:].partition("-")
        if chapter == "3" and number.split("_")[0].isdigit() and int(number.split("_")[0]) >= 8:
            return ["chapter3_nonlinear"]  # figs 3-8 to 3-17: the JSBSim aircraft
        if chapter == "5" and number.startswith("jsbsim"):
            return ["chapter5_jsbsim"]  # fig5-jsbsim-N: chapter 5's controller on the JSBSim aircraft
        if f"chapter{chapter}" in CHAPTERS:
            return [f"chapter{chapter}"]
    raise ScenarioError(
        f"nothing to reproduce for {target!r}; use 'all', one of {sorted(CHAPTERS)} or a figure name like 'fig3-4'"
    )


def _save_chapter(path: Path, rows: list[SummaryRow], figs: list[Path]) -> None:
    """One chapter's rows and figure names, as JSON."""
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"rows": [dataclasses.asdict(r) for r in rows], "figures": [Path(f).name for f in figs]}
    path.write_text(json.dumps(data, indent=1))


def _load_chapter(path: Path) -> tuple[list[SummaryRow], list[Path]]:
    """Rows and figures saved by :func:`_save_chapter`; a clear error for a damaged file."""
    try:
        data = json.loads(path.read_text())
        rows = [SummaryRow(**r) for r in data["rows"]]
        figs = [path.parent.parent / f for f in data["figures"]]
    except (ValueError, KeyError, TypeError) as exc:
        raise ScenarioError(f"{path} is damaged ({exc}); delete it and reproduce that chapter again") from None
    return rows, figs


def cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _run_chapter(module_name: str, out_dir: Path) -> tuple[list[SummaryRow], list[Path]]:
    """One chapter's ``reproduce(out_dir)`` (in a worker process when ``jobs > 1``)."""
    return importlib.import_module(module_name).reproduce(out_dir)


def _worker_setup(threads: int, report: bool) -> None:
    """A worker's numba threads (its share of the cores) and whether it reports compiles."""
    import numba

    from vadapt.progress import enable

    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    enable(report)


def reproduce(target: str, out_dir: Path, *, jobs: int = 1) -> tuple[list[SummaryRow], list[Path]]:
    """Run the chapters for ``target``; write their figures and rebuild ``out_dir/summary.md``.

    Parameters
    ----------
    target : str
        ``"all"``, a chapter name or a figure name (:func:`chapters_for`).
    out_dir : Path
        Output folder.
    jobs : int, default 1
        Chapters run at once, each in its own worker process with ``cores() // jobs`` numba
        threads (at most one per chapter); 1 runs them in this process, one after the other.

    Returns
    -------
    rows, figures
        The rows and figures of the chapters run now, in chapter order; ``summary.md`` also keeps
        the rows of the chapters run earlier into the same ``out_dir``
        (``out_dir/summary/<chapter>.json``).

    Raises
    ------
    ScenarioError
        On an unknown ``target`` or ``jobs < 1``. An error of a chapter is raised after the other
        chapters finished and were saved, with ``summary.md`` rebuilt from what finished: the
        failed chapter has no rows (those of an earlier run are removed when it starts again).
    """
    if jobs < 1:
        raise ScenarioError(f"jobs = {jobs}: give at least 1 chapter at a time")
    output_folder(out_dir).mkdir(parents=True, exist_ok=True)
    chapters = chapters_for(target)
    jobs = min(jobs, len(chapters))
    done: dict[str, tuple[list[SummaryRow], list[Path]]] = {}
    failed: BaseException | None = None
    with progress(f"reproduce {target}", total=len(chapters), unit="chapters") as bar:

        def finished(chapter: str, result: tuple[list[SummaryRow], list[Path]]) -> None:
            done[chapter] = result
            _save_chapter(out_dir / "summary" / f"{chapter}.json", *result)
            bar.advance(note=f"{chapter}: {len(result[1])} figures")

        for chapter in chapters:  # rows of an earlier run are not this run's: a chapter that fails has none
            (out_dir / "summary" / f"{chapter}.json").unlink(missing_ok=True)
        if jobs == 1:
            for chapter in chapters:
                bar.update(bar.done, note=f"running {chapter}")
                try:
                    finished(chapter, _run_chapter(CHAPTERS[chapter], out_dir))
                except Exception as exc:  # the others run and are kept; the first error is raised
                    failed = failed or exc
        else:
            from vadapt.progress import enabled

            bar.update(0, note=f"running {len(chapters)} chapters, {jobs} at a time")
            setup = (max(1, cores() // jobs), enabled())
            with ProcessPoolExecutor(jobs, mp_context=get_context("spawn"), initializer=_worker_setup,
                                     initargs=setup) as pool:  # fmt: skip
                futures = {pool.submit(_run_chapter, CHAPTERS[c], out_dir): c for c in chapters}
                for future in as_completed(futures):
                    try:
                        finished(futures[future], future.result())
                    except Exception as exc:  # the others finish and are kept; the first error is raised
                        failed = failed or exc
    rows = [r for c in chapters if c in done for r in done[c][0]]
    figs = [f for c in chapters if c in done for f in done[c][1]]
    all_rows: list[SummaryRow] = []
    all_figs: list[Path] = []
    for chapter in CHAPTERS:
        path = out_dir / "summary" / f"{chapter}.json"
        if path.exists():
            r, f = _load_chapter(path)
            all_rows += r
            all_figs += f
    write_summary(all_rows, out_dir / "summary.md", all_figs)
    if failed is not None:
        raise failed
    return rows, figs
