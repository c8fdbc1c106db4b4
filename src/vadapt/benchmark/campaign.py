"""Campaign throughput: the shipped short-period campaign at 1,200 scenarios, kernel vs end to end.

The campaign is ``examples/campaign_short_period.toml`` (its base scenario, space and seed) with
``samples = 200`` (3 x 2 x 200 = 1,200 scenarios of 40 s), the specs ``envelope`` and
``divergence`` and ``run.chunk = 256``. Three figures, in scenarios per second:

- ``kernel``: the batched simulator alone on the campaign's chunks (its step-size check, compiled
  kernel and Dataset), the scenarios built beforehand;
- ``local``: ``run_campaign`` end to end into a results folder (scenarios, simulation, specs,
  Parquet, the worst scenarios' histories), in this process;
- ``dask``: the same on a 2-worker ``distributed.LocalCluster`` (1 thread each).

Each starts without the step-size checks of earlier rounds (:func:`fresh`), as a new run does; the
loops the space does not change are built once per process, as in a run.
"""

from __future__ import annotations

import copy
import tempfile
import time
from pathlib import Path

from vadapt.campaign.execute import chunk_count, run_campaign, simulate_params
from vadapt.campaign.space import Campaign, parse_campaign
from vadapt.campaign.store import ResultStore
from vadapt.experiments.chapter3 import example_path

DOCUMENT = {
    "name": "short-period failure campaign (benchmark)",
    "scenario": "short_period_severe.toml",
    "seed": 2024,
    "samples": 200,
    "set": {"simulation.t_final": 40.0, "failures.0.time": 5.0},
    "space": {
        "failures.0.lambda_alpha": {"uniform": [-1.5, 0.0]},
        "failures.0.lambda_delta": {"grid": [0.4, 0.7, 1.0]},
        "failures.0.d_trm": {"uniform": [-0.1, 0.1]},
        "command.amplitude": {"uniform": [0.05, 0.15]},
        "command.seed": {"seeds": 2},
    },
    "specs": {
        "envelope": {"kind": "envelope", "signal": "e_norm", "bound": 0.05, "delay": 5.0},
        "divergence": {"kind": "divergence"},
    },
    "run": {"chunk": 256, "sample_dt": 0.05},
}


def campaign(samples: int = 200) -> Campaign:
    """The benchmark's campaign (``samples`` draws per grid cell: 6 ``samples`` scenarios)."""
    import tomllib

    base = tomllib.loads(Path(example_path()).read_text())
    return parse_campaign(copy.deepcopy(DOCUMENT) | {"samples": samples}, base)


def fresh() -> None:
    """Forget the step-size checks passed in this process, as a new ``vadapt campaign run`` starts."""
    from vadapt.sim import simulate

    simulate._PASSED.clear()


def kernel_seconds(camp: Campaign) -> float:
    """Wall time of the batched simulator (:func:`~vadapt.sim.simulate.simulate`: step-size check,
    compiled kernel, Dataset) on every chunk, the scenarios built beforehand."""
    from vadapt.sim.simulate import simulate

    fresh()
    total = 0.0
    for c in range(chunk_count(camp)):
        params = camp.parameters[c * camp.chunk : (c + 1) * camp.chunk]
        sc = [camp.scenario(p) for p in params]
        every = max(1, round(camp.sample_dt / sc[0].dt))
        t0 = time.perf_counter()
        simulate([s.loop for s in sc], [s.command for s in sc], [list(s.failures) for s in sc],
                 t_final=sc[0].t_final, dt=sc[0].dt, save="full", save_every=every,
                 divergence_bound=sc[0].divergence_bound)  # fmt: skip
        total += time.perf_counter() - t0
    return total


def end_to_end_seconds(camp: Campaign, scheduler: str | None = None) -> float:
    """Wall time of ``run_campaign`` into a fresh results folder (locally, or on ``scheduler``)."""
    with tempfile.TemporaryDirectory() as tmp:
        store = ResultStore.create(Path(tmp) / "results", camp, ["vadapt", "bench"])
        fresh()
        t0 = time.perf_counter()
        run_campaign(camp, store, scheduler=scheduler)
        return time.perf_counter() - t0


def warm_up(camp: Campaign) -> None:
    """Compile (or load) the kernels outside the timing."""
    simulate_params(camp, camp.parameters[:2], ["warm-up 0", "warm-up 1"])
