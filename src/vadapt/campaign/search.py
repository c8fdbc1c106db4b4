"""Worst-case search (falsification, as in S-TaLiRo / PSY-TaLiRo) over a campaign's space.

The search minimises one spec's robustness with SciPy's ``differential_evolution`` over the box
of the campaign's dimensions (``uniform``: its range; ``normal``: its clip range or mean +- 3
std; numeric ``grid``: the interval it spans; ``values``, ``seeds`` and integer grids: the index
of a value, an integer variable). Each generation is one batched simulation (a JSBSim campaign's:
its flights spread over worker processes, as a JSBSim campaign run spreads its chunks). The same
number of simulations, drawn uniformly at random from the same box, is the baseline it is compared
with. Dimensions with a single value stay fixed.

A scenario whose robustness could not be computed (NaN: *not verified*, a failing verdict in a
campaign run) ranks below every number in the optimiser's objective, as the worst violation
would: the search steers towards what it cannot verify instead of away from it. The outcome keeps
those scenarios apart (how many simulations, which scenarios, why) and reports the worst
*verified* robustness beside them; a not-verified scenario is never a pass nor the worst number.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Iterator
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w
from scipy.optimize import differential_evolution

from vadapt import progress
from vadapt.campaign import CampaignError
from vadapt.campaign.execute import evaluate, flight_processes
from vadapt.campaign.space import Campaign, Dimension, horizon_keys, late_failure, params_text
from vadapt.campaign.specs import Spec

_CAP = 1e6  # robustness values are clipped to +-_CAP for the optimiser; NaN (not verified) is below them all
_NOT_VERIFIED = -2 * _CAP


@dataclass(frozen=True)
class Unverified:
    """A scenario of the search without a robustness: its parameters, why (the spec's detail) and
    how many of the method's simulations evaluated it."""

    params: dict[str, Any]
    reason: str
    simulations: int = 1

    def describe(self) -> str:
        """``key = value, ...: reason``, one line."""
        times = f" ({self.simulations} simulations)" if self.simulations > 1 else ""
        return f"{params_text(self.params)}: {self.reason}{times}"


@dataclass(frozen=True)
class Outcome:
    """One method's result: its worst verified scenario (``robustness`` NaN and ``params`` the first
    scenario evaluated where none was verified), the worst verified robustness after each simulation,
    and the scenarios it could not verify (:class:`Unverified`, in the order first evaluated)."""

    method: str
    params: dict[str, Any]
    robustness: float
    history: np.ndarray
    unverified: tuple[Unverified, ...] = ()

    @property
    def not_verified(self) -> int:
        """Simulations without a robustness (NaN: not computed; a campaign run fails them)."""
        return sum(u.simulations for u in self.unverified)

    @property
    def evaluations(self) -> int:
        """Simulations used."""
        return int(self.history.size)

    @property
    def first_violation(self) -> int | None:
        """Number of simulations until the first violation (robustness <= 0), or None."""
        hit = np.flatnonzero(self.history <= 0)
        return int(hit[0]) + 1 if hit.size else None


@dataclass(frozen=True)
class SearchResult:
    """Optimiser vs uniform random sampling at the same simulation budget."""

    spec: Spec
    seed: int
    optimiser: Outcome
    random: Outcome
    units: str = ""

    def as_dict(self) -> dict:
        """JSON-ready summary."""

        def one(o: Outcome) -> dict:
            return {"method": o.method, "evaluations": o.evaluations, "worst_robustness": o.robustness,
                    "first_violation_at": o.first_violation, "worst_params": o.params,
                    "not_verified": o.not_verified,
                    "not_verified_scenarios": [{"params": u.params, "reason": u.reason, "simulations": u.simulations}
                                               for u in o.unverified]}  # fmt: skip

        return {"spec": self.spec.name, "kind": self.spec.kind, "robustness_units": self.units,
                "seed": self.seed, "optimiser": one(self.optimiser), "random": one(self.random)}  # fmt: skip


@dataclass(frozen=True)
class Workers:
    """Worker processes flying a search's JSBSim flights: the executor and how many processes it has."""

    executor: Executor
    workers: int


class _Objective:
    """Robustness of a batch of search points; keeps every evaluation in order.

    With ``pool`` (JSBSim flights in worker processes, :func:`flights`) each batch is split into
    one part per worker and the parts are flown at once; the values come back in the points'
    order, and each depends on its point only, so they are those of the serial search.
    """

    def __init__(self, campaign: Campaign, dims: list[Dimension], fixed: dict[str, Any],
                 bar: progress.Progress | None = None, pool: Workers | None = None) -> None:  # fmt: skip
        self.campaign, self.dims, self.fixed, self.bar, self.pool = campaign, dims, fixed, bar, pool
        self.params: list[dict[str, Any]] = []
        self.values: list[float] = []
        self.details: list[str] = []

    def decode(self, x: np.ndarray) -> dict[str, Any]:
        point = self.fixed | {d.key: d.decode(v) for d, v in zip(self.dims, x, strict=True)}
        return {d.key: point[d.key] for d in self.campaign.dimensions}

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """``X`` is (n_dims, n_points), as ``differential_evolution(vectorized=True)`` passes it."""
        params = [self.decode(x) for x in np.atleast_2d(X.T)]
        size = self.campaign.chunk
        if self.pool is not None:  # about two parts per worker, so that a slow flight holds up less
            size = min(size, max(1, math.ceil(len(params) / (2 * self.pool.workers))))
        parts = [params[start : start + size] for start in range(0, len(params), size)]
        if self.pool is None:
            results = (evaluate(self.campaign, part) for part in parts)
        else:
            futures = [self.pool.executor.submit(evaluate, self.campaign, part) for part in parts]
            results = (f.result() for f in futures)
        name = self.campaign.specs[0].name
        rob: list[float] = []
        for part, cols in zip(parts, results, strict=True):
            rob.extend(cols[f"robustness.{name}"])
            self.details.extend(cols[f"detail.{name}"])
            if self.bar is not None:
                unverified = sum(math.isnan(v) for v in self.values + rob)
                self.bar.advance(len(part), note=f"worst verified so far {min(self.values + rob, key=_worst_key):.4g}"
                                 + (f", {unverified} not verified" if unverified else ""))  # fmt: skip
        self.params += params
        self.values += rob
        return np.nan_to_num(np.clip(rob, -_CAP, _CAP), nan=_NOT_VERIFIED)

    def outcome(self, method: str) -> Outcome:
        """The worst verified scenario (lowest robustness) and, apart, the scenarios not verified (NaN)."""
        values = np.asarray(self.values, dtype=float)
        energy = np.nan_to_num(values, nan=np.inf)
        k = int(np.argmin(energy))
        unverified: dict[str, Unverified] = {}
        for i in np.flatnonzero(np.isnan(values)).tolist():
            key = repr(sorted(self.params[i].items()))  # a point the optimiser evaluated again: counted, listed once
            seen = unverified.get(key)
            unverified[key] = Unverified(self.params[i], str(self.details[i]), seen.simulations + 1 if seen else 1)
        return Outcome(method, self.params[k], float(self.values[k]), np.minimum.accumulate(energy),
                       tuple(unverified.values()))  # fmt: skip


def _problem(campaign: Campaign, spec: str) -> tuple[Campaign, list[Dimension], dict[str, Any]]:
    """The campaign reduced to ``spec``, the dimensions to search and the fixed values of the others."""
    chosen = [s for s in campaign.specs if s.name == spec]
    if not chosen:
        raise CampaignError(f"--spec {spec!r} is not a spec of the campaign; its specs: "
                            f"{', '.join(s.name for s in campaign.specs)}")  # fmt: skip
    dims = [d for d in campaign.dimensions if d.bounds()[0] < d.bounds()[1]]
    if not dims:
        raise CampaignError("the campaign's space has no dimension with more than one value to search")
    fixed = {d.key: d.decode(d.bounds()[0]) for d in campaign.dimensions}
    _check_box_horizons(campaign, dims, fixed)
    return dataclasses.replace(campaign, specs=tuple(chosen)), dims, fixed


def _check_box_horizons(campaign: Campaign, dims: list[Dimension], fixed: dict[str, Any]) -> None:
    """The search box's latest failures before its shortest horizon. The box holds points that are no
    scenario of the campaign (whose file check judged its own scenarios), and a point with a failure
    after its horizon stopped the search where the optimiser reached it."""
    keys = horizon_keys(campaign)

    def extreme(d: Dimension) -> Any:  # the shortest horizon, the latest failure time
        pick = min if d.key == "simulation.t_final" else max
        return pick(d.values) if d.choice else d.decode(d.bounds()[0 if pick is min else 1])

    corner = {d.key: extreme(d) for d in dims if d.key in keys}
    point = {k: corner.get(k, fixed[k]) for k in keys}
    why = late_failure(campaign.scenario_data(point)) if keys else ""
    if why:
        raise CampaignError(f"the search box holds scenarios whose failure is not before the horizon "
                            f"({params_text(point)}: {why}): narrow the space's failure times or raise its "
                            "t_final, so that every point of the box is a valid scenario")  # fmt: skip


def optimise(campaign: Campaign, spec: str, budget: int, *, seed: int = 0,
             bar: progress.Progress | None = None, pool: Workers | None = None) -> Outcome:  # fmt: skip
    """Minimise ``spec``'s robustness by differential evolution in at most ``budget`` simulations
    (``bar``: a progress report advanced per simulation; ``pool``: worker processes for JSBSim
    flights, :func:`flights`)."""
    one, dims, fixed = _problem(campaign, spec)
    popsize = max(1, budget // (10 * len(dims)))
    population = max(5, popsize * len(dims))
    if budget < 2 * population:
        raise CampaignError(f"--budget {budget} is too small: give at least {2 * population} simulations")
    objective = _Objective(one, dims, fixed, bar, pool)
    # atol < 0: every generation of the budget runs; a population all not verified (ranked equal) has
    # zero spread, which SciPy's test (std <= atol + tol |mean|) took for convergence
    differential_evolution(
        objective, [d.bounds() for d in dims], popsize=popsize, maxiter=budget // population - 1, seed=seed,
        polish=False, tol=0.0, atol=-1.0, integrality=[d.choice for d in dims], vectorized=True,
        updating="deferred",
    )  # fmt: skip
    return objective.outcome("differential evolution")


def random_search(campaign: Campaign, spec: str, budget: int, *, seed: int = 0,
                  bar: progress.Progress | None = None, pool: Workers | None = None) -> Outcome:  # fmt: skip
    """``budget`` scenarios drawn uniformly from the search box; the one of lowest robustness
    (``pool`` as for :func:`optimise`)."""
    one, dims, fixed = _problem(campaign, spec)
    rng = np.random.default_rng(seed)
    lo, hi = np.array([d.bounds() for d in dims]).T
    X = lo + (hi - lo) * rng.random((budget, len(dims)))
    for j, d in enumerate(dims):
        if d.choice:
            X[:, j] = rng.integers(0, len(d.values), budget)
    objective = _Objective(one, dims, fixed, bar, pool)
    objective(X.T)
    return objective.outcome("uniform random")


@contextlib.contextmanager
def flights(campaign: Campaign, workers: int | None = None) -> Iterator[Workers | None]:
    """Worker processes for a search's JSBSim flights, as a JSBSim campaign flies them
    (:func:`~vadapt.campaign.execute.flight_processes`), or None: a linear campaign (its batched
    simulator spreads each batch over the cores) or one worker (the default), in this process.
    Worth it for large generations only: with 6 points a generation, 120 40-s flights took 5.7 s on
    2 processes against 3.9-4.4 s in this one (the processes' start and a round trip per generation)."""
    workers = workers or 1
    if campaign.batched or workers <= 1:
        yield None
        return
    with flight_processes(workers, "the search stopped: run it again") as pool:
        yield Workers(pool, workers)


def worst_case(campaign: Campaign, spec: str, budget: int, *, seed: int = 0,
               workers: int | None = None) -> SearchResult:  # fmt: skip
    """:func:`optimise`, then :func:`random_search` with as many simulations as it used.

    A JSBSim campaign flies each batch in ``workers`` processes (default 1: in this process;
    :func:`flights`), started once for the whole search; the result is the serial one.
    Under multiprocessing's ``spawn`` a script calling this must guard the call with ``if __name__
    == "__main__":``.
    """
    with (progress.progress(f"campaign search {spec}", total=2 * budget, unit="simulations (at most)") as bar,
          flights(campaign, workers) as pool):  # fmt: skip
        opt = optimise(campaign, spec, budget, seed=seed, bar=bar, pool=pool)
        rnd = random_search(campaign, spec, opt.evaluations, seed=seed, bar=bar, pool=pool)
    chosen = next(s for s in campaign.specs if s.name == spec)
    return SearchResult(chosen, seed, opt, rnd, campaign.units(chosen))


def _comment(text: str) -> str:
    """``text`` on one comment line (no line breaks)."""
    return " ".join(text.split())


def _worst_key(robustness: float) -> float:
    """Sort key of a robustness, lowest first: NaN (not verified) after every number (``min`` of
    ``(nan, -1)`` compared ``-1 < nan``, false, and kept the NaN)."""
    return math.inf if math.isnan(robustness) else robustness


def robustness_text(value: float, units: str, fmt: str = ".4g") -> str:
    """A verified robustness with its units: +inf is "unbounded" (a margin spec with no gain
    crossover), -inf a violation without a finite measure (an STL window with no sample); NaN is
    not verified and has no text here."""
    if math.isinf(value):
        return "+inf (unbounded)" if value > 0 else "-inf (violated)"
    return f"{value:{fmt}} {units}"


def write_worst(campaign: Campaign, result: SearchResult, path: str | Path) -> Path:
    """Write the worst verified scenario found as a scenario TOML file that ``vadapt simulate``
    replays; its header and description say how many simulations were not verified, and its header
    lists those scenarios with why (where none was verified, the file holds the first scenario
    evaluated, and says so)."""
    worst = min((result.optimiser, result.random), key=lambda o: _worst_key(o.robustness))
    data = campaign.scenario_data(worst.params)
    shown = params_text(worst.params)
    unverified = [(o.method, u) for o in (result.optimiser, result.random) for u in o.unverified]
    missing = sum(u.simulations for _, u in unverified)
    total = result.optimiser.evaluations + result.random.evaluations
    data["name"] = f"{campaign.name}: worst case of spec {result.spec.name}"
    found = (f"robustness {robustness_text(worst.robustness, result.units, '.6g')}"
             if not math.isnan(worst.robustness) else
             "NOT VERIFIED: no simulation of the search had a robustness; the first scenario evaluated")  # fmt: skip
    data["description"] = (f"found by {worst.method} (seed {result.seed}, {worst.evaluations} simulations): "
                           f"{found}; {shown}"
                           + (f"; {missing} of {total} simulations not verified (listed in this file's header)"
                              if missing else ""))  # fmt: skip
    header = (f"# Worst case of spec '{result.spec.name}' ({result.spec.describe()}) found by vadapt campaign "
              f"search.\n# Replay: vadapt simulate {Path(path).name}\n")  # fmt: skip
    if missing:
        header += (f"# NOT VERIFIED: {missing} of {total} simulations ({len(unverified)} scenarios) had no robustness "
                   "(the spec could not be computed; a campaign run fails them); this file is the worst verified "
                   "scenario, not worse than them:\n")  # fmt: skip
        header += "".join(f"#   {method}: {_comment(u.describe())}\n" for method, u in unverified)
    path = Path(path)
    path.write_text(header + tomli_w.dumps(data))
    return path
