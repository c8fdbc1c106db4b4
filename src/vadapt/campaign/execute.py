"""Running a campaign: parameters -> batched simulation -> metrics, robustness and verdicts.

Both executors cut the campaign into the same chunks (``run.chunk`` scenarios each) and run each
chunk with :func:`run_chunk`: one call of the batched simulator per group of scenarios that
share dimensions and time settings (a JSBSim campaign: one flight after the other, :func:`fly`).
The local executor runs the chunks in this process (the compiled simulator spreads each batch
over all cores), a JSBSim campaign's in one worker process per core; the Dask executor submits
them to a ``distributed`` cluster. Every scenario's result depends on its parameters only, so both give
identical rows. Rows are written to the :class:`~vadapt.campaign.store.ResultStore` as chunks
finish, in this process only. Each chunk also brings back the time histories of its
:data:`HISTORIES_PER_SPEC` worst scenarios of each spec (:class:`ChunkResult`); once every chunk
is done, those of the campaign's worst are stored beside the rows (a scenario of a chunk an
earlier run stored is simulated again here), so the report reads them and never simulates.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from vadapt.campaign import CampaignError
from vadapt.campaign.space import Campaign
from vadapt.campaign.specs import Evaluation, Trace, traces
from vadapt.campaign.store import Notify, ResultStore, lowest, worst_rows
from vadapt.errors import RejectedFlightError, VadaptError
from vadapt.progress import silenced
from vadapt.sim.simulate import simulate

Progress = Callable[[int], None]
HISTORIES_PER_SPEC = 3  # worst scenarios per spec whose time histories the results folder keeps
DASK_WAIT_S = 30.0  # longest wait to connect, and for a worker or the scheduler to come back
# result column -> Trace attribute
METRICS = {
    "diverged": "diverged",
    "t_diverged_s": "t_diverged",
    "t_fail_s": "t_fail",
    "error_rms": "error_rms",
    "error_max": "error_max",
    "error_final": "error_final",
    "saturated_fraction": "saturated_fraction",
}


@dataclass(frozen=True)
class Rejected:
    """A scenario that could not be flown (:class:`~vadapt.errors.RejectedFlightError`): its reason."""

    reason: str


def simulate_params(campaign: Campaign, params: Sequence[dict[str, Any]],
                    names: Sequence[str], *, samples: bool = True) -> list[Trace | Rejected]:  # fmt: skip
    """Simulate the scenarios of ``params`` (batched), sampled every ``campaign.sample_dt`` s.

    JSBSim scenarios fly one after the other in this process (:func:`fly`), with ``samples``
    false without samples (metrics only)."""
    if not campaign.batched:
        return [fly(campaign, p, n, samples=samples) for p, n in zip(params, names, strict=True)]
    scenarios = [campaign.scenario(p, name=n) for p, n in zip(params, names, strict=True)]
    groups: dict[tuple, list[int]] = {}
    for i, sc in enumerate(scenarios):
        every = max(1, round(campaign.sample_dt / sc.dt))
        key = (sc.loop.layout, sc.t_final, sc.dt, sc.divergence_bound, every, sc.specialize_gains)
        groups.setdefault(key, []).append(i)
    out: list[Trace | None] = [None] * len(scenarios)
    for (_, t_final, dt, bound, every, specialize), idx in groups.items():
        batch = [scenarios[i] for i in idx]
        try:
            ds = simulate([s.loop for s in batch], [s.command for s in batch], [list(s.failures) for s in batch],
                          t_final=t_final, dt=dt, save="full", save_every=every, divergence_bound=bound,
                          specialize_gains=specialize, input_delay=[s.input_path.delay_s for s in batch],
                          input_gain=[np.broadcast_to(s.input_path.gain, s.loop.layout.m) for s in batch])  # fmt: skip
        except VadaptError as exc:
            shown = ", ".join(names[i] for i in idx[:3]) + (", ..." if len(idx) > 3 else "")
            raise CampaignError(f"{shown}: {exc}") from None
        for i, trace in zip(idx, traces(ds, batch), strict=True):
            out[i] = trace
    return out


def fly(campaign: Campaign, params: dict[str, Any], name: str, *, samples: bool = True) -> Trace | Rejected:
    """One JSBSim scenario flown and sampled every ``campaign.sample_dt`` s, or why it was not: a
    flight condition that does not trim, a flight JSBSim stops (:class:`Rejected`).

    The flight saves the law's signals only (not the aircraft's airspeed, attitude and surface
    positions, which no spec reads), and with ``samples`` false no samples at all: the metrics,
    which the compiled loop sums at every step either way, are the same.
    """
    try:
        sc = campaign.scenario(params, name=name)
        sc = replace(sc, save_every=max(1, round(campaign.sample_dt / sc.dt)))
        with silenced():
            ds = sc.runner(sc, save="full" if samples else "metrics", extras=False)
    except RejectedFlightError as exc:
        return Rejected(_first_line(exc))
    return traces(ds, [sc])[0]


def evaluate(campaign: Campaign, params: Sequence[dict[str, Any]], first: int = 0) -> dict[str, np.ndarray]:
    """Result columns for scenarios ``first, first + 1, ...`` with parameters ``params``.

    Columns: ``scenario``; ``param.<key>`` per dimension; metrics ``diverged``,
    ``t_diverged_s``, ``t_fail_s``, ``error_rms``, ``error_max``, ``error_final`` (state units),
    ``saturated_fraction`` (-); per spec ``robustness.<name>``, ``pass.<name>``, ``detail.<name>``.
    A JSBSim campaign adds ``rejected``: why a scenario was not flown (``""`` when it was); such a
    row has NaN metrics and fails every spec (robustness NaN, the reason in its detail).
    """
    return _evaluate(campaign, params, first)[0]


def _evaluate(campaign: Campaign, params: Sequence[dict[str, Any]],
              first: int) -> tuple[dict[str, np.ndarray], list[Trace | Rejected]]:  # fmt: skip
    """:func:`evaluate`'s columns and the runs they were computed from."""
    index = np.arange(first, first + len(params), dtype=np.int64)
    samples = any(spec.samples for spec in campaign.specs)  # else a JSBSim flight keeps its metrics only
    runs = simulate_params(campaign, params, [f"scenario {i}" for i in index], samples=samples)
    flown = [i for i, t in enumerate(runs) if isinstance(t, Trace)]
    cols: dict[str, np.ndarray] = {"scenario": index}
    for d in campaign.dimensions:
        cols[f"param.{d.key}"] = np.array([p[d.key] for p in params], dtype=d.dtype)
    for col, attr in METRICS.items():
        empty = False if attr == "diverged" else np.nan
        cols[col] = np.array([getattr(t, attr) if isinstance(t, Trace) else empty for t in runs])
    if not campaign.batched:
        cols["rejected"] = np.array([t.reason if isinstance(t, Rejected) else "" for t in runs], dtype=object)
    for spec in campaign.specs:
        evals: list[Evaluation] = [Evaluation(math.nan, t.reason) if isinstance(t, Rejected) else None
                                   for t in runs]  # type: ignore[misc]  # fmt: skip
        for i, e in zip(flown, spec.evaluate_many([runs[i] for i in flown]) if flown else [], strict=True):
            evals[i] = e
        rob = np.array([e.robustness for e in evals], dtype=float)
        cols[f"robustness.{spec.name}"] = rob
        cols[f"pass.{spec.name}"] = rob > 0
        cols[f"detail.{spec.name}"] = np.array([e.detail for e in evals], dtype=object)
    return cols, runs


def chunk_count(campaign: Campaign) -> int:
    """Number of chunks of ``campaign``."""
    return math.ceil(campaign.size / campaign.chunk)


# a scenario's time histories as histories.parquet holds them: its time (s) and signals, or None: not flown
History = tuple[np.ndarray, dict[str, np.ndarray]] | None


@dataclass(frozen=True)
class Worst:
    """The :data:`HISTORIES_PER_SPEC` worst scenarios of each spec among some scenarios: each
    one's robustness (one per spec) and time histories, by scenario (none for a JSBSim flight
    that kept its metrics only: :func:`histories_table` flies it again, sampled)."""

    robustness: dict[int, tuple[float, ...]]
    histories: dict[int, History]

    def merged(self, other: Worst, campaign: Campaign) -> Worst:
        """The worst of both (the worst of the scenarios of both are among them)."""
        robustness = self.robustness | other.robustness
        keep = _worst(campaign, robustness)
        histories = self.histories | other.histories
        return Worst({s: robustness[s] for s in keep}, {s: histories[s] for s in keep if s in histories})


@dataclass(frozen=True)
class ChunkResult:
    """A chunk's result rows and its :class:`Worst` (the campaign's worst scenarios are among
    those of its chunks: their histories need no second simulation)."""

    rows: pa.Table
    worst: Worst


def run_chunk(campaign: Campaign, chunk: int) -> ChunkResult:
    """The result of chunk number ``chunk`` (scenarios ``chunk * run.chunk`` on).

    BLAS runs on one thread meanwhile: the LAPACK calls of a chunk are small (a 2 x 2 Riccati
    equation took 3.8 ms with OpenBLAS's threads competing with the kernel's, 0.7 ms on one).
    """
    first = chunk * campaign.chunk
    params = campaign.parameters[first : first + campaign.chunk]
    with _blas().limit(limits=1, user_api="blas"):
        cols, runs = _evaluate(campaign, params, first)
    rob = [cols[f"robustness.{s.name}"].tolist() for s in campaign.specs]
    robustness = {first + i: tuple(r[i] for r in rob) for i in range(len(params))}
    keep = _worst(campaign, robustness)
    sampled = [s for s in keep if not (isinstance(runs[s - first], Trace) and runs[s - first].time.size == 0)]
    worst = Worst({s: robustness[s] for s in keep}, {s: _history(runs[s - first]) for s in sampled})
    return ChunkResult(pa.table(cols), worst)


@functools.cache
def _blas():
    """threadpoolctl's controller of this process's BLAS libraries (NumPy's and SciPy's, loaded
    first), found once: the search costs 3 ms, as much as the rest of the work on 15 scenarios."""
    import scipy.linalg  # noqa: F401 - loads SciPy's BLAS, which the nominal designs call
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def _history(run: Trace | Rejected) -> History:
    """The time histories of ``run`` (copies: the chunk's arrays are not kept alive)."""
    if not isinstance(run, Trace):
        return None
    return run.time.copy(), {k: np.array(v) for k, v in run.signals.items()}


def _worst(campaign: Campaign, robustness: dict[int, tuple[float, ...]],
           per_spec: int = HISTORIES_PER_SPEC) -> list[int]:  # fmt: skip
    """The ``per_spec`` worst scenarios of each spec by their ``robustness`` (one per spec), as
    :func:`~vadapt.campaign.store.worst_rows` picks them from the stored rows, each once, sorted."""
    order = sorted(robustness)
    table = np.array([robustness[s] for s in order], dtype=float).reshape(len(order), len(campaign.specs))
    return sorted({order[i] for j in range(table.shape[1]) for i in lowest(table[:, j], per_spec).tolist()})


@dataclass(frozen=True)
class RunSummary:
    """What a run did: scenarios in all, found already done, computed now."""

    scenarios: int
    resumed: int
    computed: int


def run_campaign(campaign: Campaign, store: ResultStore, *, scheduler: str | None = None,
                 progress: Progress | None = None, notify: Notify | None = None,
                 workers: int | None = None) -> RunSummary:  # fmt: skip
    """Run every chunk not yet in ``store``: locally, or on the Dask scheduler at ``scheduler``.

    Locally, a JSBSim campaign flies its chunks in ``workers`` processes (default
    :func:`local_workers`, all the cores this process may use; JSBSim is not thread-safe, so
    one process per core, each keeping one trimmed aircraft per flight condition; started by
    multiprocessing's ``spawn``, so a script calling this must guard it with ``if __name__ ==
    "__main__":``); a linear campaign runs in this process, the batched simulator spreading each
    batch over the cores.

    Holds the store's lock throughout; first checks the chunks already there (a damaged one is
    deleted and recomputed, ``notify`` says so). ``progress(n)`` is called with the number of
    scenarios finished so far (resumed included). A Dask fault (no scheduler, every worker lost)
    ends the run with a :class:`CampaignError` after at most :data:`DASK_WAIT_S` s without
    progress; the chunks finished before it are stored, and a rerun computes the rest.
    """
    address = None if scheduler is None else scheduler_address(scheduler)
    with store.locked(notify):
        store.remove_temporaries()
        store.verify(campaign, notify)
        todo = sorted(set(range(chunk_count(campaign))) - store.done())
        resumed = campaign.size - sum(_rows(campaign, c) for c in todo)
        done = resumed
        progress = progress or (lambda n: None)
        progress(done)
        chunks = _local(campaign, todo, workers or local_workers()) if address is None else \
            _dask(campaign, todo, address)  # fmt: skip
        worst = Worst({}, {})  # among the chunks computed now
        try:
            for chunk, result in chunks:
                store.write(chunk, result.rows)
                worst = worst.merged(result.worst, campaign)
                done += result.rows.num_rows
                progress(done)
            if not store.histories_path.is_file():
                # every chunk computed now: the campaign's worst are among worst's; else read the stored rows
                picks = worst_scenarios(campaign, store.read()) if resumed else _worst(campaign, worst.robustness)
                store.write_histories(histories_table(campaign, picks, worst.histories))
        finally:
            store.flush()  # the last files and the manifest to disk, also when the run stops on an error
    return RunSummary(campaign.size, resumed, done - resumed)


def scheduler_address(address: str) -> str:
    """``address`` as a Dask scheduler address (``tcp://HOST:PORT``; ``HOST:PORT`` means tcp)."""
    text = address if "://" in address else f"tcp://{address}"
    scheme, _, rest = text.partition("://")
    host, _, port = rest.rpartition(":")
    if scheme not in ("tcp", "tls") or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise CampaignError(f"--scheduler {address!r} is not a Dask scheduler address; give tcp://HOST:PORT")
    return text


def worst_histories(campaign: Campaign, df: pd.DataFrame, per_spec: int = HISTORIES_PER_SPEC,
                    known: dict[int, History] | None = None) -> pa.Table:  # fmt: skip
    """Time histories of the ``per_spec`` worst scenarios of every spec in the rows ``df``
    (:func:`histories_table`)."""
    return histories_table(campaign, worst_scenarios(campaign, df, per_spec), known or {})


def worst_scenarios(campaign: Campaign, df: pd.DataFrame, per_spec: int = HISTORIES_PER_SPEC) -> list[int]:
    """The ``per_spec`` worst scenarios of every spec in the rows ``df``, each once, sorted."""
    return sorted({int(df.scenario[i]) for spec in campaign.specs for i in worst_rows(df, spec.name, per_spec)})


def histories_table(campaign: Campaign, picks: Sequence[int], known: dict[int, History]) -> pa.Table:
    """Time histories of the scenarios ``picks`` (sorted, each once).

    Those not in ``known`` (the histories of the chunks a run computed: :class:`Worst`) are
    simulated again from their parameters, as :func:`evaluate` did, and sampled every
    ``run.sample_dt`` s: a scenario's results depend on its parameters only, so both give the same
    numbers. Long format: ``scenario``, ``time_s`` (s) and one column per signal of
    :func:`~vadapt.campaign.specs.signal_names` (held at the divergence bound after a divergence),
    rows ordered by scenario then time; a scenario not flown (JSBSim) has none.
    """
    again = [s for s in picks if s not in known]
    runs = simulate_params(campaign, [campaign.parameters[s] for s in again], [f"scenario {s}" for s in again])
    histories = known | {s: _history(t) for s, t in zip(again, runs, strict=True)}
    flown = [(s, h) for s in picks if (h := histories[s]) is not None]
    names = list(flown[0][1][1]) if flown else campaign.signals
    columns = {"scenario": [np.full(h[0].size, s, dtype=np.int64) for s, h in flown]}
    columns |= {"time_s": [h[0] for _, h in flown]} | {k: [h[1][k] for _, h in flown] for k in names}
    empty = {"scenario": np.zeros(0, dtype=np.int64)}  # every pick rejected: the columns, no rows
    return pa.table({k: np.concatenate(v) if v else empty.get(k, np.zeros(0)) for k, v in columns.items()})


def _rows(campaign: Campaign, chunk: int) -> int:
    return min(campaign.chunk, campaign.size - chunk * campaign.chunk)


def local_workers() -> int:
    """The cores this process may run on (its CPU affinity): local JSBSim worker processes."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _local(campaign: Campaign, todo: Sequence[int], workers: int):
    if campaign.batched or workers <= 1 or len(todo) <= 1:
        for chunk in todo:
            yield chunk, run_chunk(campaign, chunk)
        return
    yield from _processes(campaign, todo, min(workers, len(todo)))


def _processes(campaign: Campaign, todo: Sequence[int], workers: int):
    """Chunks computed in ``workers`` new processes, as they finish (each result written here)."""
    from concurrent.futures import FIRST_COMPLETED, wait

    with flight_processes(workers, "the chunks finished before it are stored: rerun to finish the rest") as pool:
        futures = {pool.submit(run_chunk, campaign, c): c for c in todo}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in sorted(done, key=futures.get):
                yield futures[future], future.result()


@contextlib.contextmanager
def flight_processes(workers: int, after: str):
    """``workers`` new processes for JSBSim flights (a ``ProcessPoolExecutor``), shut down on leaving.

    Started by multiprocessing's ``spawn`` (no inherited threads or JSBSim objects); each exits
    once this process is gone. A worker that dies, or cannot start, ends the ``with`` block in one
    :class:`CampaignError`, ``after`` saying what is kept and how to go on.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(workers, mp_context=context, initializer=_watch_parent, initargs=(os.getpid(),))
    try:
        yield pool
    except BrokenProcessPool:
        raise CampaignError("a worker process of the JSBSim campaign died (killed, out of memory, or it could not "
                            "start: a script that calls run_campaign or worst_case must do so under `if __name__ == "
                            f"'__main__':`, as multiprocessing's spawn requires); {after}, or use --workers 1"
                            ) from None  # fmt: skip
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _watch_parent(parent: int) -> None:
    """In a worker process: exit once the campaign's process is gone (killed), as its results would be."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _dask(campaign: Campaign, todo: Sequence[int], scheduler: str):
    """Chunks computed on the Dask cluster at ``scheduler``, as they finish; faults end in one line."""
    # distributed logs every lost connection with a traceback; the fault is reported here, in one line
    import distributed  # noqa: F401 - configures its loggers, whose levels are saved here

    names = [n for n in logging.root.manager.loggerDict if n == "distributed" or n.startswith("distributed.")]
    levels = {n: logging.getLogger(n).level for n in names}
    for name in names:
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)
    try:
        yield from _dask_run(campaign, todo, scheduler)
    finally:
        for name, level in levels.items():
            logging.getLogger(name).setLevel(level)


def _dask_run(campaign: Campaign, todo: Sequence[int], scheduler: str):
    from distributed import Client, wait

    # Client() can hang on a port answered by something other than a scheduler: bound it
    client = _bounded(lambda: Client(scheduler, timeout=f"{DASK_WAIT_S:g}s"),
                      DASK_WAIT_S + 5, f"--scheduler {scheduler}: cannot connect")  # fmt: skip
    if client is None:
        raise CampaignError(f"--scheduler {scheduler}: no Dask scheduler answered within {DASK_WAIT_S:g} s "
                            "(is it a Dask scheduler's address?)")  # fmt: skip
    stored, stop = 0, "rerun the same command to finish the rest"
    try:
        remote = _bounded(lambda: client.scatter(campaign, broadcast=True), DASK_WAIT_S, "Dask scatter failed")
        if remote is None:
            raise CampaignError(f"Dask run stopped: no worker took the campaign within {DASK_WAIT_S:g} s; {stop}")
        futures = {
            client.submit(run_chunk, remote, c, key=f"vadapt-{campaign.fingerprint[:16]}-chunk-{c}"): c for c in todo
        }
        pending, stalled = set(futures), 0.0
        while pending:
            try:
                done, pending = wait(pending, timeout=5.0, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = set()
            for future in done:
                yield futures[future], future.result()
                stored += 1
            if done:
                stalled = 0.0
                continue
            stalled += 5.0
            workers = _workers(client)
            if workers is None or (workers == 0 and stalled >= DASK_WAIT_S):
                why = "the scheduler does not answer" if workers is None else "no worker is left"
                raise CampaignError(f"Dask run stopped: {why} after {stalled:g} s without progress; "
                                    f"{stored} chunk(s) stored, {stop}")  # fmt: skip
    except VadaptError:
        raise
    except Exception as exc:  # workers or scheduler lost: the store stays consistent
        raise CampaignError(f"Dask run stopped ({type(exc).__name__}: {_first_line(exc)}); {stored} chunk(s) "
                            f"stored, {stop}") from None  # fmt: skip
    finally:
        with contextlib.suppress(CampaignError):
            _bounded(lambda: client.close(timeout=5), 10, "closing the Dask client")


def _bounded(call: Callable[[], Any], seconds: float, what: str) -> Any:
    """``call()`` in a daemon thread (left behind if it hangs): its result, or None after ``seconds``.

    An exception of ``call`` becomes a one-line :class:`CampaignError` starting with ``what``.
    """
    result: list = []

    def target() -> None:
        try:
            result.append(("ok", call()))
        except Exception as exc:  # whatever distributed raises: one line
            result.append(("error", exc))

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(seconds)
    if not result:
        return None
    kind, value = result[0]
    if kind == "error":
        raise CampaignError(f"{what} ({_first_line(value)})")
    return value


def _workers(client) -> int | None:
    """Number of workers the scheduler knows, or None if it does not answer within :data:`DASK_WAIT_S`."""
    info = _bounded(lambda: client.scheduler_info(n_workers=-1), DASK_WAIT_S, "the Dask scheduler does not answer")
    return None if info is None else len(info["workers"])


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
