"""``vadapt reproduce``: run the thesis reproductions and write figures plus ``summary.md``."""

from __future__ import annotations

import importlib
from pathlib import Path

from vadapt.errors import ScenarioError
from vadapt.experiments.summary import SummaryRow, write_summary

CHAPTERS = {
    "chapter3": "vadapt.experiments.chapter3",
    "chapter3_nonlinear": "vadapt.experiments.chapter3_nonlinear",
    "chapter4": "vadapt.experiments.chapter4",
    "chapter5": "vadapt.experiments.chapter5",
    "chapter6": "vadapt.experiments.rate_limits",
    "beyond": "vadapt.experiments.beyond",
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
        if f"chapter{chapter}" in CHAPTERS:
            return [f"chapter{chapter}"]
    raise ScenarioError(
        f"nothing to reproduce for {target!r}; use 'all', one of {sorted(CHAPTERS)} or a figure "
        "name like 'fig3-4'"
    )


def reproduce(target: str, out_dir: Path) -> tuple[list[SummaryRow], list[Path]]:
    """Run the chapters for ``target``; write their figures and ``out_dir/summary.md``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    rows: list[SummaryRow] = []
    figs: list[Path] = []
    for chapter in chapters_for(target):
        module = importlib.import_module(CHAPTERS[chapter])
        r, f = module.reproduce(out_dir)
        rows += r
        figs += f
    write_summary(rows, out_dir / "summary.md", figs)
    return rows, figs
