"""JSBSim rows of ``vadapt bench``: bare JSBSim stepping against vadapt's closed loop, and campaigns.

The flight is ``b747_severe`` (JSBSim's B747 trimmed at Mach 0.3, 1000 m; 40 s at 120 Hz, 4,800
steps; the severe failure at 7 s and two doublets). Rows, medians of interleaved rounds:

- ``jsbsim-bare``: the trimmed aircraft stepped by ``FGFDMExec.run()`` alone, 4,800 times, from
  the restored trimmed state (no property read or write);
- ``jsbsim-loop``: :func:`~vadapt.sim.jsbsim_loop.run_jsbsim` of the flight, metrics only (as
  campaigns fly it) and with every sample saved; ``ratio_to_bare`` is its time over the bare one's;
- ``jsbsim-campaign``: :func:`~vadapt.campaign.execute.run_campaign` end to end (flights, specs,
  Parquet, worst histories) of :data:`DOCUMENT` (the failure's time and severities drawn), on one
  process and on one process per core: flights per second.
"""

from __future__ import annotations

import copy
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

from vadapt.scenario import example, load_scenario

STEPS = 4800  # 40 s at 120 Hz
DOCUMENT = {
    "name": "B747 severity campaign (benchmark)",
    "scenario": "b747_severe.toml",
    "seed": 2026,
    "samples": 1000,
    "space": {
        "failures.0.time": {"uniform": [2.0, 20.0]},
        "failures.0.lambda_alpha": {"uniform": [-0.4, 1.0]},
        "failures.0.lambda_delta": {"uniform": [0.4, 1.0]},
    },
    "specs": {"peak": {"kind": "peak_error", "bound": 0.05}, "divergence": {"kind": "divergence"}},
    "run": {"chunk": 4, "sample_dt": 0.05},
}


def _stats(seconds: list[float]) -> dict[str, float]:
    return {"median": float(np.median(seconds)), "min": float(np.min(seconds)), "max": float(np.max(seconds))}


def flight_rows(rounds: int) -> list[dict]:
    """``jsbsim-bare`` and ``jsbsim-loop`` (metrics only, full trajectory), ``rounds`` interleaved rounds."""
    from vadapt.scenario.jsbsim import shared
    from vadapt.sim.jsbsim_loop import run_jsbsim

    sc = load_scenario(example("b747_severe"))
    fl = sc.runner
    plant = shared(fl.aircraft, fl.mach, fl.altitude_m)

    def bare() -> float:
        plant.restore_trim()
        step = plant.fdm.run
        t0 = time.perf_counter()
        for _ in range(STEPS):
            step()
        return time.perf_counter() - t0

    def loop(save: str) -> float:
        plant.restore_trim()
        t0 = time.perf_counter()
        run_jsbsim(plant, sc.loop, sc.command, sc.t_final, fl.failure, save=save, show_progress=False)  # type: ignore[arg-type]
        return time.perf_counter() - t0

    loop("full")  # compile or load the flight step outside the timing
    times: dict[str, list[float]] = {"bare": [], "metrics": [], "full": []}
    for _ in range(rounds):
        times["bare"].append(bare())
        times["metrics"].append(loop("metrics"))
        times["full"].append(loop("full"))
    bare_s = float(np.median(times["bare"]))
    flight = f"b747_severe: B747 at Mach 0.3, 1000 m, {STEPS} steps of 1/120 s (40 s)"
    rows = [{"method": "jsbsim-bare", "batch": 1, "threads": 1, "seconds_per_scenario": _stats(times["bare"]),
             "settings": f"{flight}; FGFDMExec.run() only"}]  # fmt: skip
    for save, what in (("metrics", "metrics only"), ("full", "every sample saved, Dataset built")):
        rows.append({"method": f"jsbsim-loop ({what})", "batch": 1, "threads": 1,
                     "seconds_per_scenario": _stats(times[save]),
                     "ratio_to_bare": float(np.median(times[save])) / bare_s,
                     "settings": f"{flight}; vadapt's closed loop, one compiled call per step"})  # fmt: skip
    return rows


def campaign(flights: int):
    """The benchmark campaign with ``flights`` scenarios."""
    from vadapt.campaign.space import parse_campaign

    base = tomllib.loads(Path(example("b747_severe")).read_text())
    return parse_campaign(copy.deepcopy(DOCUMENT) | {"samples": flights}, base)


def campaign_seconds(flights: int, workers: int) -> float:
    """Wall time of ``run_campaign`` of :func:`campaign` (``flights``) with ``workers`` processes."""
    from vadapt.campaign.execute import run_campaign
    from vadapt.campaign.store import ResultStore

    camp = campaign(flights)
    with tempfile.TemporaryDirectory() as tmp:
        store = ResultStore.create(Path(tmp) / "results", camp, ["vadapt", "bench"])
        t0 = time.perf_counter()
        run_campaign(camp, store, workers=workers)
        return time.perf_counter() - t0


def campaign_rows(*, quick: bool) -> list[dict]:
    """``jsbsim-campaign`` on one process and on one process per core (``quick``: fewer flights)."""
    from vadapt.campaign.execute import local_workers

    cores = local_workers()
    one, every = (16, 48) if quick else (100, 1000)
    rows = []
    campaign_seconds(2, 1)  # untimed: a kernel compiled the first time is not counted (workers load it cached)
    for workers, flights in ((1, one), (cores, every)):
        seconds = campaign_seconds(flights, workers)
        rows.append({"method": "jsbsim-campaign", "batch": flights, "threads": workers,
                     "seconds_per_scenario": _stats([seconds / flights]), "wall_s": seconds,
                     "flights_per_second": flights / seconds,
                     "settings": f"{flights} flights of 40 s (failure time and severities drawn), specs peak + "
                     f"divergence, chunk 4, {workers} worker process(es), end to end"})  # fmt: skip
    return rows


def rows(*, quick: bool) -> list[dict]:
    """Every JSBSim row (:func:`flight_rows`, :func:`campaign_rows`)."""
    return flight_rows(3 if quick else 7) + campaign_rows(quick=quick)


def lines(results: list[dict]) -> list[str]:
    """The JSBSim rows as lines for the terminal."""
    out = []
    for r in results:
        s = r["seconds_per_scenario"]["median"]
        if r["method"] == "jsbsim-campaign":
            out.append(f"JSBSim campaign, {r['batch']} flights on {r['threads']} process(es): {r['wall_s']:.1f} s, "
                       f"{r['flights_per_second']:.1f} flights/s ({s * 1e3:.1f} ms per flight)")  # fmt: skip
        elif r["method"].startswith("jsbsim"):
            ratio = f", {r['ratio_to_bare']:.2f}x the bare flight" if "ratio_to_bare" in r else ""
            out.append(f"{r['method']}: {s * 1e3:.1f} ms per 40-s flight{ratio} ({r['settings']})")
    return out
