"""``vadapt reproduce``: one chapter's run keeps the other chapters' rows of ``summary.md``."""

from __future__ import annotations

import importlib
import sys
import types

import pytest

from vadapt import reproduce as rep
from vadapt.errors import ScenarioError
from vadapt.experiments.summary import SummaryRow


def _chapter(name: str, n: int, tag: str) -> types.ModuleType:
    """A stand-in chapter module whose ``reproduce`` returns ``n`` rows marked ``tag``, one figure."""
    module = types.ModuleType(name)

    def reproduce(out_dir):
        fig = out_dir / f"{name}.png"
        fig.write_bytes(b"")
        return [SummaryRow(name, f"q{k}", "1", f"{tag}{k}") for k in range(n)], [fig]

    module.reproduce = reproduce
    return module


def test_reproducing_one_chapter_keeps_the_other_chapters_rows(tmp_path, monkeypatch):
    chapters = {"chapter3": "fake_ch3", "chapter4": "fake_ch4"}
    monkeypatch.setattr(rep, "CHAPTERS", chapters)
    monkeypatch.setitem(sys.modules, "fake_ch3", _chapter("fake_ch3", 3, "old"))
    monkeypatch.setitem(sys.modules, "fake_ch4", _chapter("fake_ch4", 2, "old"))
    rep.reproduce("all", tmp_path)
    table_rows = lambda text: [ln for ln in text.splitlines() if ln.startswith("| q") and ln[3].isdigit()]  # noqa: E731
    assert len(table_rows((tmp_path / "summary.md").read_text())) == 5
    monkeypatch.setitem(sys.modules, "fake_ch3", _chapter("fake_ch3", 4, "new"))
    rows, figs = rep.reproduce("fig3-4", tmp_path)  # chapter 3 only
    assert len(rows) == 4 and [f.name for f in figs] == ["fake_ch3.png"]
    text = (tmp_path / "summary.md").read_text()
    body = table_rows(text)
    assert len(body) == 4 + 2  # chapter 3 replaced (4 new rows), chapter 4's 2 rows kept
    assert sum("new" in ln for ln in body) == 4 and sum("old" in ln for ln in body) == 2
    assert text.index("## fake_ch3") < text.index("## fake_ch4")  # chapter order, not run order
    assert "[fake_ch4.png](fake_ch4.png)" in text and "[fake_ch3.png](fake_ch3.png)" in text


_FAKE = """
from pathlib import Path

from vadapt.errors import ScenarioError
from vadapt.experiments.summary import SummaryRow


def reproduce(out_dir):
    if {fail}:
        raise ScenarioError("{name} refused")
    fig = Path(out_dir) / "{name}.png"
    fig.write_bytes(b"")
    return [SummaryRow("{name}", f"q{{k}}", "1", f"{name}-{{k}}") for k in range({n})], [fig]
"""


def _chapter_files(folder, specs: dict[str, tuple[int, bool]]) -> dict[str, str]:
    """Chapter modules as files (a worker process imports them by name): name -> (rows, fails)."""
    for name, (n, fail) in specs.items():
        (folder / f"{name}.py").write_text(_FAKE.format(name=name, n=n, fail=fail))
        sys.modules.pop(name, None)  # a rewritten module is imported again
    importlib.invalidate_caches()
    return {f"chapter{k}": name for k, name in enumerate(specs)}


def test_chapters_in_worker_processes_give_the_same_summary(tmp_path, monkeypatch):
    """jobs = 2 runs the chapters in two spawned processes: the same rows, figures and summary.md,
    in chapter order, as one after the other in this process."""
    src = tmp_path / "modules"
    src.mkdir()
    monkeypatch.syspath_prepend(str(src))
    monkeypatch.setattr(rep, "CHAPTERS", _chapter_files(src, {"par_a": (3, False), "par_b": (1, False),
                                                             "par_c": (2, False)}))  # fmt: skip
    one, two = tmp_path / "one", tmp_path / "two"
    rows1, figs1 = rep.reproduce("all", one)
    rows2, figs2 = rep.reproduce("all", two, jobs=2)
    assert rows2 == rows1 and [f.name for f in figs2] == [f.name for f in figs1] == ["par_a.png", "par_b.png",
                                                                                      "par_c.png"]  # fmt: skip
    assert (two / "summary.md").read_text() == (one / "summary.md").read_text()
    assert len(rows1) == 6


def test_a_failing_chapter_keeps_the_others(tmp_path, monkeypatch):
    """A chapter's error is raised after the other chapters finished; their rows are saved and in
    summary.md (in a worker process and in this one, where the chapters before it are kept)."""
    src = tmp_path / "modules"
    src.mkdir()
    monkeypatch.syspath_prepend(str(src))
    monkeypatch.setattr(rep, "CHAPTERS", _chapter_files(src, {"bad_a": (2, False), "bad_b": (1, True),
                                                             "bad_c": (2, False)}))  # fmt: skip
    with pytest.raises(ScenarioError, match="bad_b refused"):
        rep.reproduce("all", tmp_path / "par", jobs=3)
    text = (tmp_path / "par" / "summary.md").read_text()
    assert "bad_a-1" in text and "bad_c-1" in text and "bad_b-" not in text
    assert sorted(p.name for p in (tmp_path / "par" / "summary").iterdir()) == ["chapter0.json", "chapter2.json"]
    with pytest.raises(ScenarioError, match="bad_b refused"):
        rep.reproduce("all", tmp_path / "seq")
    assert sorted(p.name for p in (tmp_path / "seq" / "summary").iterdir()) == ["chapter0.json", "chapter2.json"]
    monkeypatch.setattr(rep, "CHAPTERS", _chapter_files(src, {"bad_a": (2, False), "bad_b": (1, False),
                                                             "bad_c": (2, False)}))  # fmt: skip
    rep.reproduce("all", tmp_path / "seq")  # chapter 1 passes now: its rows are in the summary
    assert "bad_b-0" in (tmp_path / "seq" / "summary.md").read_text()
    monkeypatch.setattr(rep, "CHAPTERS", _chapter_files(src, {"bad_a": (2, False), "bad_b": (1, True),
                                                             "bad_c": (2, False)}))  # fmt: skip
    with pytest.raises(ScenarioError, match="bad_b refused"):
        rep.reproduce("fig1-1", tmp_path / "seq")  # chapter 1 alone fails again: no stale rows of it
    text = (tmp_path / "seq" / "summary.md").read_text()
    assert "bad_b-0" not in text and "bad_a-1" in text and "bad_c-1" in text
    with pytest.raises(ScenarioError, match="jobs = 0"):
        rep.reproduce("all", tmp_path / "seq", jobs=0)
