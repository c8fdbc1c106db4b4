"""``vadapt reproduce``: run the thesis reproductions and write figures plus ``summary.md``.

Each chapter's rows are kept in ``OUT/summary/<chapter>.json``; ``OUT/summary.md`` is rebuilt
from every chapter file present, in the order of :data:`CHAPTERS`. Reproducing one chapter or
figure therefore replaces that chapter's rows and keeps the others of an earlier ``make demo``.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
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


def reproduce(target: str, out_dir: Path) -> tuple[list[SummaryRow], list[Path]]:
    """Run the chapters for ``target``; write their figures and rebuild ``out_dir/summary.md``.

    Returns the rows and figures of the chapters run now; ``summary.md`` also keeps the rows of
    the chapters run earlier into the same ``out_dir`` (``out_dir/summary/<chapter>.json``).
    """
    output_folder(out_dir).mkdir(parents=True, exist_ok=True)
    rows: list[SummaryRow] = []
    figs: list[Path] = []
    chapters = chapters_for(target)
    with progress(f"reproduce {target}", total=len(chapters), unit="chapters") as bar:
        for chapter in chapters:
            bar.update(bar.done, note=f"running {chapter}")
            module = importlib.import_module(CHAPTERS[chapter])
            r, f = module.reproduce(out_dir)
            _save_chapter(out_dir / "summary" / f"{chapter}.json", r, f)
            rows += r
            figs += f
            bar.advance(note=f"{chapter}: {len(f)} figures")
    all_rows: list[SummaryRow] = []
    all_figs: list[Path] = []
    for chapter in CHAPTERS:
        path = out_dir / "summary" / f"{chapter}.json"
        if path.exists():
            r, f = _load_chapter(path)
            all_rows += r
            all_figs += f
    write_summary(all_rows, out_dir / "summary.md", all_figs)
    return rows, figs
