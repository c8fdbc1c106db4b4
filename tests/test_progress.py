"""Progress reports: a periodic one-line log off a terminal, silent in library use."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from vadapt import progress
from vadapt.experiments.chapter3 import example_path


def test_lines_off_a_terminal_and_silence_when_not_enabled(capsys, monkeypatch):
    monkeypatch.setenv("VADAPT_PROGRESS_INTERVAL_S", "0")
    try:
        progress.enable(False)
        with progress.progress("quiet", total=2) as bar:
            bar.advance()
        assert capsys.readouterr().err == ""
        progress.enable()
        with progress.progress("task", total=4, unit="items") as bar:
            bar.advance(note="first")
            bar.advance(2)
        err = capsys.readouterr().err.splitlines()
        assert err[0].startswith("task: 1/4 items (25 %), ") and err[0].endswith("elapsed, first")
        assert err[1].startswith("task: 3/4 items (75 %)")
        assert err[-1].startswith("task: 3/4 items (75 %), done in ")
    finally:
        progress.enable(False)


def test_periodic_lines_are_rate_limited(capsys, monkeypatch):
    monkeypatch.setenv("VADAPT_PROGRESS_INTERVAL_S", "3600")
    try:
        progress.enable()
        with progress.progress("rare", total=100) as bar:
            for _ in range(100):
                bar.advance()
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 1 and err[0].startswith("rare: 100/100 steps (100 %), done in ")
    finally:
        progress.enable(False)


def test_cli_reports_the_first_compile_and_the_design_generations(tmp_path):
    exe = Path(sys.executable).with_name("vadapt")
    env = os.environ | {"VADAPT_KERNEL_CACHE": str(tmp_path / "kernels"), "VADAPT_PROGRESS_INTERVAL_S": "0"}
    scenario = str(Path(example_path()).with_name("mrac_astrom_wittenmark.toml"))
    first = subprocess.run([str(exe), "simulate", scenario], capture_output=True, text=True, env=env)
    assert first.returncode == 0, first.stderr
    assert "compiling the" in first.stderr and str(tmp_path / "kernels") in first.stderr
    # the line names what is compiled: a campaign's chunk kernel and its one-lane kernel differ
    assert "(1 state, 1 input, 1 command, no saturation; 1 lane)" in first.stderr
    again = subprocess.run([str(exe), "simulate", scenario], capture_output=True, text=True, env=env)
    assert "compiling" not in again.stderr  # cached
    env["VADAPT_KERNEL_CACHE"] = os.environ.get("VADAPT_KERNEL_CACHE", str(tmp_path / "kernels"))
    design = subprocess.run([str(exe), "design", str(example_path()), "--maxiter", "2", "--json"],
                            capture_output=True, text=True, env=env)  # fmt: skip
    lines = [ln for ln in design.stderr.splitlines() if ln.startswith("design: differential evolution: ")]
    assert lines and "generations" in lines[0] and ", done in " in lines[-1]


def test_a_failed_task_leaves_its_error_as_the_only_line(capsys, monkeypatch):
    monkeypatch.setenv("VADAPT_PROGRESS_INTERVAL_S", "3600")
    try:
        progress.enable()
        try:
            with progress.progress("doomed", total=3) as bar:
                bar.advance()
                raise RuntimeError("boom")
        except RuntimeError:
            pass
        assert capsys.readouterr().err == ""
    finally:
        progress.enable(False)
