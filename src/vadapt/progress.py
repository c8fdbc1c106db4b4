"""Progress of long commands: a Rich bar on a terminal, a periodic one-line log otherwise.

The one helper every long-running step reports to (``reproduce``, ``design``, ``campaign run``
and ``search``, the JSBSim loop, the first compile of a kernel). It is silent unless the command
line turned it on (:func:`enable`), so library calls from Python print nothing::

    with progress("reproduce all", total=6, unit="chapters") as bar:
        for chapter in chapters:
            ...
            bar.advance(note=chapter)

Off a terminal (CI logs, pipes) a line ``<task>: 3/6 chapters (50 %), 12 s elapsed, <note>`` goes to
stderr at most every ``$VADAPT_PROGRESS_INTERVAL_S`` seconds (default 10), plus one at the end.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

_ENABLED = False


def enable(on: bool = True) -> None:
    """Turn progress reports on (the CLI does) or off (the default for library use)."""
    global _ENABLED
    _ENABLED = on


def enabled() -> bool:
    """Whether progress reports are on (:func:`enable`)."""
    return _ENABLED


@contextmanager
def silenced() -> Iterator[None]:
    """No reports inside (a campaign's flights: the campaign reports its own progress)."""
    global _ENABLED
    was, _ENABLED = _ENABLED, False
    try:
        yield
    finally:
        _ENABLED = was


def _interval() -> float:
    try:
        return max(0.0, float(os.environ.get("VADAPT_PROGRESS_INTERVAL_S", "10")))
    except ValueError:
        return 10.0


def message(text: str) -> None:
    """One line on stderr (when enabled): an event worth saying once, such as a kernel compile."""
    if _ENABLED:
        print(text, file=sys.stderr, flush=True)


class Progress:
    """A task's progress; :meth:`advance` by steps or :meth:`update` to an absolute count."""

    def __init__(self, description: str, total: int | None, unit: str) -> None:
        self.description, self.total, self.unit = description, total, unit
        self.done = 0
        self.start = time.perf_counter()
        self._last = self.start
        self._bar = None
        self._task = None

    def _open(self) -> None:
        if not _ENABLED or not sys.stderr.isatty():
            return
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn
        from rich.progress import Progress as RichProgress

        columns = [TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                   TextColumn(self.unit), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                   TextColumn("{task.fields[note]}")]  # fmt: skip
        self._bar = RichProgress(*columns, console=Console(stderr=True), transient=False)
        self._bar.start()
        self._task = self._bar.add_task(self.description, total=self.total, note="")

    def update(self, done: int, note: str = "") -> None:
        """Set the count of finished steps."""
        self.done = done
        if self._bar is not None:
            self._bar.update(self._task, completed=done, note=note)
        elif _ENABLED and time.perf_counter() - self._last >= _interval():
            self._line(note)

    def advance(self, steps: int = 1, note: str = "") -> None:
        """``steps`` more steps finished (``note``: what was just done)."""
        self.update(self.done + steps, note)

    def _line(self, note: str = "", final: bool = False) -> None:
        self._last = time.perf_counter()
        if self.total:
            count = f"{self.done}/{self.total} {self.unit} ({100 * self.done / self.total:.0f} %)"
        else:
            count = f"{self.done} {self.unit}"
        tail = f", {note}" if note else ""
        seconds = self._last - self.start
        when = f"done in {seconds:.1f} s" if final else f"{seconds:.0f} s elapsed"
        print(f"{self.description}: {count}, {when}{tail}", file=sys.stderr, flush=True)

    def callback(self, note: str = ""):
        """A callback for an optimiser's iterations (SciPy's ``differential_evolution``): one step each."""

        def step(*args, **kwargs) -> None:
            self.advance(note=note)

        return step

    def close(self, done: bool = True) -> None:
        """Finish the bar, or log the final line (not when the task failed: its error is the line)."""
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
        elif _ENABLED and done:
            self._line(final=True)


def start(description: str, total: int | None = None, unit: str = "steps") -> Progress:
    """An open :class:`Progress` (close it with :meth:`Progress.close`); :func:`progress` closes itself."""
    bar = Progress(description, total, unit)
    bar._open()
    return bar


@contextmanager
def progress(description: str, total: int | None = None, unit: str = "steps") -> Iterator[Progress]:
    """Report the progress of ``description`` over ``total`` steps of ``unit`` (see the module)."""
    bar = start(description, total, unit)
    try:
        yield bar
    except BaseException:
        bar.close(done=False)
        raise
    bar.close()
