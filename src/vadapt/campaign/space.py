"""Campaign files: a base scenario plus the space of scenarios to cover (docs/campaigns.md).

Every scenario of a campaign is the base scenario's TOML document with some keys replaced,
then validated by :func:`vadapt.scenario.parse_scenario`. Keys are paths into that document
(``"failures.0.lambda_alpha"``, ``"command.seed"``, ``"failures.0.actuator"``), so a campaign
works for every plant model and failure kind the scenario format has. A dimension is one of:

- ``grid = [...]`` numbers, ``values = [...]`` strings, booleans or numbers (categorical),
  ``seeds = N`` (0 .. N-1) or ``seeds = [...]``: crossed with each other (full factorial);
- ``uniform = [low, high]``, ``normal = [mean, std]`` (optional ``clip = [low, high]``):
  drawn ``samples`` times per grid cell with ``numpy.random.default_rng(seed)``.

Scenario ``i`` is cell ``i // samples`` of the factorial (first dimension slowest) with draw
``i`` of the random dimensions: the same campaign file always gives the same scenarios.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from vadapt.campaign import CampaignError, Table
from vadapt.campaign.specs import Spec, parse_specs, signal_names, signal_units
from vadapt.errors import RejectedFlightError, VadaptError
from vadapt.limits import Limits, check, current
from vadapt.scenario import Scenario, parse_scenario
from vadapt.scenario.base import Memo, document_horizon
from vadapt.toml_table import check_depth, read_toml

CROSSED = ("grid", "values", "seeds")
JSBSIM_CHUNK = 4  # default flights per chunk of a JSBSim campaign (each ~0.1 s: progress, balance)
RANDOM = ("uniform", "normal")
# memory per scenario while a campaign runs and is read back (parameter dict, result row, details)
BYTES_PER_SCENARIO, BYTES_PER_DIMENSION, BYTES_PER_SPEC = 300, 150, 200


@dataclass(frozen=True)
class Dimension:
    """One axis of the space: the scenario key it sets and how its values are chosen."""

    key: str
    kind: str
    values: tuple = ()
    low: float = math.nan
    high: float = math.nan
    clip: tuple[float, float] | None = None

    @property
    def random(self) -> bool:
        """True for ``uniform`` and ``normal`` (drawn, not crossed)."""
        return self.kind in RANDOM

    @property
    def dtype(self) -> str:
        """NumPy dtype of this dimension's column in the results."""
        if self.random:
            return "float64"
        first = self.values[0]
        return {bool: "bool", int: "int64", float: "float64", str: "object"}[type(first)]

    def draw(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """``size`` draws (``uniform``: ``low``, ``high``; ``normal``: mean ``low``, std ``high``)."""
        if self.kind == "uniform":
            return rng.uniform(self.low, self.high, size)
        x = rng.normal(self.low, self.high, size)
        return x if self.clip is None else np.clip(x, *self.clip)

    @property
    def choice(self) -> bool:
        """True if a search picks one of ``values`` (categories, seeds, integer grids)."""
        return not self.random and not (self.kind == "grid" and self.dtype == "float64")

    def bounds(self) -> tuple[float, float]:
        """Box of this dimension for a search: a value range, or indices of ``values``."""
        if self.kind == "uniform":
            return self.low, self.high
        if self.kind == "normal":
            return self.clip or (self.low - 3 * self.high, self.low + 3 * self.high)
        if self.choice:
            return 0.0, float(len(self.values) - 1)
        return float(min(self.values)), float(max(self.values))

    def decode(self, x: float) -> Any:
        """The scenario value at search coordinate ``x``."""
        return self.values[round(x)] if self.choice else float(x)

    def describe(self) -> str:
        """One line, with the values or the distribution."""
        if self.kind == "uniform":
            return f"uniform on [{self.low:g}, {self.high:g}]"
        if self.kind == "normal":
            clip = "" if self.clip is None else f", clipped to [{self.clip[0]:g}, {self.clip[1]:g}]"
            return f"normal, mean {self.low:g}, std {self.high:g}{clip}"
        return f"{self.kind}: {', '.join(map(str, self.values))}"


def params_text(params: dict[str, Any]) -> str:
    """A scenario's parameters on one line: ``key = value, ...``."""
    return ", ".join(f"{k} = {v!r}" for k, v in params.items())


def assign(data: dict, key: str, value: Any, where: str) -> None:
    """Set the dotted ``key`` of a scenario document in place (list entries by index)."""
    parts = key.split(".")
    node: Any = data
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise CampaignError(
                    f"key '{where}': '{'.'.join(parts[:depth]) or key}' has {len(node)} entries, "
                    f"so '{part}' is not one of its indices 0..{len(node) - 1}"
                )
            part = int(part)
        elif not isinstance(node, dict):
            raise CampaignError(f"key '{where}': '{'.'.join(parts[:depth])}' is a value, not a table")
        if last:
            node[part] = value
        else:
            if isinstance(node, dict) and part not in node:
                node[part] = {}
            node = node[part]


def _numbers(t: Table, kind: str, size: int | None = None) -> list:
    values = t.get(kind, kind=list)
    if not values:
        raise CampaignError(f"key '{t.key(kind)}' is empty: give at least one value")
    if any(isinstance(v, bool) or not isinstance(v, int | float) for v in values):
        raise CampaignError(f"key '{t.key(kind)}' must hold numbers, got {values!r}")
    if size is not None and len(values) != size:
        raise CampaignError(f"key '{t.key(kind)}' must be [low, high] (2 numbers), got {values!r}")
    if not all(math.isfinite(v) for v in values):
        raise CampaignError(f"key '{t.key(kind)}' must hold finite numbers, got {values!r}")
    return values if all(isinstance(v, int) for v in values) else [float(v) for v in values]


def _range(t: Table, key: str, values: list) -> tuple[float, float]:
    low, high = (float(v) for v in values)
    if not low < high:
        raise CampaignError(
            f"key '{t.key(key)}' = [{low:g}, {high:g}] is an inverted or empty range: low must be < high"
        )
    return low, high


def _dimension(key: str, data: Any) -> Dimension:
    t = Table(data, f'space."{key}"')
    kinds = [k for k in (*CROSSED, *RANDOM) if k in t.data]
    if len(kinds) != 1:
        raise CampaignError(
            f"key '{t.path}' needs exactly one of {', '.join((*CROSSED, *RANDOM))}; got {kinds or 'none'}"
        )
    kind = kinds[0]
    if kind == "grid":
        dim = Dimension(key, kind, tuple(_numbers(t, kind)))
    elif kind == "values":
        values = t.get(kind, kind=list)
        types = {type(v) for v in values}
        if not values:
            raise CampaignError(f"key '{t.key(kind)}' is empty: give at least one value")
        if types <= {int, float} and float in types:
            values = [float(v) for v in values]
        elif len(types) != 1 or not types <= {str, bool, int, float}:
            raise CampaignError(
                f"key '{t.key(kind)}' must hold strings, booleans or numbers of one kind, got {values!r}"
            )
        dim = Dimension(key, kind, tuple(values))
    elif kind == "seeds":
        seeds = t.get(kind, kind=(int, list))
        seeds = list(range(seeds)) if isinstance(seeds, int) else seeds
        if not seeds:
            raise CampaignError(f"key '{t.key(kind)}' is empty: give a count >= 1 or a list of seeds")
        if any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds):
            raise CampaignError(f"key '{t.key(kind)}' must be a count or a list of integers >= 0, got {seeds!r}")
        dim = Dimension(key, kind, tuple(seeds))
    elif kind == "uniform":
        dim = Dimension(key, kind, (), *_range(t, kind, _numbers(t, kind, 2)))
    else:
        mean, std = (float(v) for v in _numbers(t, kind, 2))
        if not std > 0:
            raise CampaignError(f"key '{t.key(kind)}' = [{mean:g}, {std:g}]: the std (second) must be > 0")
        clip = t.get("clip", None, kind=list)
        dim = Dimension(key, kind, (), mean, std, None if clip is None else _range(t, "clip", _numbers(t, "clip", 2)))
    t.done()  # "clip" of a dimension other than normal is an unknown key
    return dim


@dataclass(frozen=True)
class Campaign:
    """A validated campaign: the base scenario document, the space, the specs, run settings."""

    name: str
    description: str
    base: dict
    dimensions: tuple[Dimension, ...]
    samples: int
    seed: int
    chunk: int
    sample_dt: float
    specs: tuple[Spec, ...]
    source: dict
    limits: Limits = field(default_factory=current)  # travels with the campaign to Dask workers
    batched: bool = True  # linear scenarios (the batched simulator); False: JSBSim flights

    @property
    def size(self) -> int:
        """Number of scenarios."""
        return math.prod(len(d.values) for d in self.dimensions if not d.random) * self.samples

    @cached_property
    def parameters(self) -> list[dict[str, Any]]:
        """The parameters of every scenario, in index order (``{key: value}``)."""
        crossed = [d for d in self.dimensions if not d.random]
        random = [d for d in self.dimensions if d.random]
        rng = np.random.default_rng(self.seed)
        draws = {d.key: d.draw(rng, self.size) for d in random}
        cells = itertools.product(*(d.values for d in crossed))
        rows = []
        for c, cell in enumerate(cells):
            for s in range(self.samples):
                i = c * self.samples + s
                row = dict(zip((d.key for d in crossed), cell, strict=True))
                row |= {k: float(v[i]) for k, v in draws.items()}
                rows.append({d.key: row[d.key] for d in self.dimensions})
        return rows

    def scenario_data(self, params: dict[str, Any]) -> dict:
        """The scenario TOML document for ``params``: the base with its keys replaced.

        Only the tables and arrays on the paths of the keys are copied (shallow); the rest is
        shared with the base document, which nothing downstream modifies (a deep copy of the
        whole document cost about 1 ms per scenario)."""
        data = dict(self.base)
        copied: set[int] = set()  # the containers copied for this scenario (two keys may share a path)
        for key, value in params.items():
            node: Any = data
            *path, last = key.split(".")
            for part in path:  # copy the containers along the path, then assign
                index = int(part) if isinstance(node, list) and part.isdigit() else part
                try:
                    child = node[index]
                except (KeyError, IndexError, TypeError):
                    break  # assign() reports the bad path
                if isinstance(child, dict | list) and id(child) not in copied:
                    node[index] = child = child.copy()
                    copied.add(id(child))
                node = child
            else:
                if isinstance(node, dict):
                    node[last] = value
                    continue
            assign(data, key, value, f'space."{key}"')
        return data

    @cached_property
    def memo(self) -> Memo:
        """What the scenario readers built from the tables the space does not change, reused by
        :meth:`scenario` (per process: a pickled campaign leaves it behind)."""
        return {}

    def __getstate__(self) -> dict:
        """The campaign as pickled (for Dask workers): without :attr:`memo`, which holds this process's objects."""
        return {k: v for k, v in self.__dict__.items() if k != "memo"}

    def scenario(self, params: dict[str, Any], name: str = "scenario") -> Scenario:
        """The validated :class:`Scenario` for ``params``: :func:`~vadapt.scenario.parse_scenario` of
        :meth:`scenario_data`, which reads again only the tables the space changes (:attr:`memo`)."""
        try:
            # parse_campaign checked the base document's nesting; the space sets scalars only
            return parse_scenario(self.scenario_data(params), name=name, limits=self.limits, nesting_checked=True,
                                  memo=self.memo)  # fmt: skip
        except RejectedFlightError:
            raise  # a result of the campaign (a row with its reason), not an error of the file
        except VadaptError as exc:
            raise CampaignError(f"{name} ({params_text(params)}): {exc}") from None

    @cached_property
    def fingerprint(self) -> str:
        """SHA-256 of what decides the results: the campaign document (less the path of its base
        scenario) and the base scenario document."""
        source = {k: v for k, v in self.source.items() if k != "scenario"}
        text = json.dumps({"campaign": source, "base": self.base}, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    @cached_property
    def first_scenario(self) -> Scenario:
        """Scenario 0, or the base scenario where scenario 0 cannot be flown (a condition that does not trim)."""
        try:
            return self.scenario(self.parameters[0])
        except RejectedFlightError:
            return parse_scenario(copy.deepcopy(self.base), name="base scenario", limits=self.limits)

    @cached_property
    def signals(self) -> list[str]:
        """Signal names available to the specs."""
        return signal_names(self.first_scenario)

    @cached_property
    def signal_units(self) -> dict[str, str]:
        """The unit of each signal (from the base scenario's plant and reference model)."""
        return signal_units(self.first_scenario)

    def units(self, spec: Spec) -> str:
        """The unit of ``spec``'s robustness in this campaign."""
        return spec.units_for(self.signal_units)


def parse_campaign(data: dict, base: dict) -> Campaign:
    """Validate a campaign document against its base scenario document."""
    check_depth(data, "campaign", CampaignError)
    check_depth(base, "base scenario", CampaignError)
    limits = current()
    top = Table(data, "")
    name = top.get("name", "campaign", kind=str)
    description = top.get("description", "", kind=str)
    top.require("scenario", kind=str)
    seed = top.integer("seed", 0, minimum=0)
    samples = top.integer("samples", 1, minimum=1)
    fixed = Table(top.get("set", {}, kind=dict), "set")
    base = copy.deepcopy(base)
    for key in fixed.data:
        assign(base, key, fixed.get(key, kind=(str, int, float, bool, list, dict)), f'set."{key}"')
    fixed.done()
    try:
        parsed = parse_scenario(copy.deepcopy(base), name="base scenario", limits=limits)
    except VadaptError as exc:
        raise CampaignError(f"key 'scenario' (with [set] applied): {exc}") from None
    run = Table(top.get("run", {}, kind=dict), "run")
    chunk = run.integer("chunk", 64 if parsed.batched else JSBSIM_CHUNK, minimum=1)
    sample_dt = run.number("sample_dt", 0.05, positive=True)
    run.done()
    space = Table(top.get("space", {}, kind=dict), "space")
    if not space.data:
        raise CampaignError(
            "key 'space' is empty: give at least one dimension, e.g. "
            '"failures.0.lambda_alpha" = { uniform = [-1.5, 0.0] }'
        )
    dims = tuple(_dimension(key, space.get(key, kind=dict)) for key in space.data)
    space.done()
    if samples > 1 and not any(d.random for d in dims):
        raise CampaignError(f"key 'samples' = {samples} needs a uniform or normal dimension to draw from")
    probe = Campaign(name, description, base, dims, samples, seed, chunk, sample_dt, (), data, limits, parsed.batched)
    n_specs = len(top.data.get("specs", {})) if isinstance(top.data.get("specs"), dict) else 0
    per = BYTES_PER_SCENARIO + BYTES_PER_DIMENSION * len(dims) + BYTES_PER_SPEC * n_specs
    check(f"keys 'samples' x 'space' ({probe.size:.4g} scenarios)", probe.size * per / 1e9, "max_memory_gb", "GB",
          limits)  # fmt: skip
    for dim in dims:
        _check_dimension(probe, dim)
    _check_horizons(probe)
    _check_sampling(probe, parsed.t_final)
    specs = parse_specs(top.get("specs", None, kind=dict), probe.signals)
    top.done()
    return Campaign(name, description, base, dims, samples, seed, chunk, sample_dt, specs, data, limits,
                    parsed.batched)  # fmt: skip


def _check_dimension(probe: Campaign, dim: Dimension) -> None:
    """Parse the base scenario with ``dim`` at each of its values (or range ends), others at scenario 0.

    Paired with scenario 0's draw of another random dimension, a value makes a scenario the campaign
    does not have (its draws are not scenario 0's), so where that fails the value is tried again with
    the other random dimensions at the base scenario's values: a value that passes there is the
    dimension's own (two random dimensions whose values are coupled, such as a failure time and
    ``t_final``, are judged per scenario by :func:`_check_horizons`); where both fail, the error is
    the latter's. With the crossed dimensions only, the probe is a scenario of the campaign, and its
    failure is final."""
    first = probe.parameters[0]
    probes = dim.values if not dim.random else dim.bounds() if dim.kind == "uniform" or dim.clip else (dim.low,)
    where = f'space."{dim.key}"'
    alone = {d.key: first[d.key] for d in probe.dimensions if not d.random and d.key != dim.key}
    others = [first, alone] if any(d.random and d.key != dim.key for d in probe.dimensions) else [first]
    for value in probes:
        errors: list[VadaptError] = []
        for params in others:
            try:
                parse_scenario(probe.scenario_data(params | {dim.key: value}), name="scenario", limits=probe.limits)
                break
            except CampaignError:
                raise
            except RejectedFlightError:  # a condition that does not trim: a row with its reason, not a bad file
                break
            except VadaptError as exc:
                errors.append(exc)
        else:
            raise CampaignError(f"key '{where}' = {value!r}: {errors[-1]}") from None


def horizon_keys(campaign: Campaign) -> list[str]:
    """The keys of the space that set ``simulation.t_final`` or a failure's ``time``."""
    return [d.key for d in campaign.dimensions if d.key == "simulation.t_final"
            or (d.key.startswith("failures.") and d.key.endswith(".time"))]  # fmt: skip


def late_failure(data: dict) -> str:
    """Why a scenario document has a failure not before its horizon (``""``: none has; a value that
    is not a number is left to the scenario's reader)."""

    def number(v: Any) -> bool:
        return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)

    t_final, fails = document_horizon(data), data.get("failures", [])
    if t_final is None or not isinstance(fails, list):
        return ""
    for j, f in enumerate(fails):
        t = f.get("time") if isinstance(f, dict) else None
        if number(t) and t >= t_final:
            return f"failures.{j}.time = {t:g} s is not before simulation.t_final = {t_final:g} s"
    return ""


def _check_horizons(probe: Campaign) -> None:
    """Every scenario's failures inside its horizon, where the space sets ``simulation.t_final`` or a
    failure's ``time``: :func:`_check_dimension` judges one dimension at a time, so a short horizon
    of one dimension met a late failure of another only when that scenario was built, mid-run
    (the campaign stopped there). Checked here for every scenario, before any runs (the first one
    that fails is named)."""
    keys = horizon_keys(probe)
    if not keys:
        return
    for i, params in enumerate(probe.parameters):
        why = late_failure(probe.scenario_data({k: params[k] for k in keys}))
        if why:
            shown = params_text({k: params[k] for k in keys})
            raise CampaignError(f"scenario {i} ({shown}): {why}; every scenario's failures must happen within its "
                                "horizon: narrow the space's failure times or raise its t_final")  # fmt: skip


def _check_sampling(probe: Campaign, base_t_final: float) -> None:
    """``run.sample_dt`` within every scenario's horizon: a longer one leaves the specs only the
    sample at t = 0 (refused by the simulator mid-run otherwise)."""
    if any(d.key == "simulation.t_final" for d in probe.dimensions):
        i, t_final = min(enumerate(p["simulation.t_final"] for p in probe.parameters), key=lambda it: it[1])
        which = f"scenario {i}'s simulation.t_final"
    else:
        t_final, which = base_t_final, "the base scenario's simulation.t_final"
    if probe.sample_dt > t_final:
        raise CampaignError(f"key 'run.sample_dt' = {probe.sample_dt:g} s is longer than {which} = {t_final:g} s: "
                            "the specs would see the sample at t = 0 only; give a sample_dt shorter than every "
                            "horizon")  # fmt: skip


def load_campaign(path: str | Path, *, base: str | Path | None = None) -> Campaign:
    """Read a campaign file; its base scenario is ``scenario`` (relative to the file) or ``base``."""
    path = Path(path)
    data = read_toml(path, "campaign", CampaignError)
    if base is None:
        ref = data.get("scenario")
        if not isinstance(ref, str):
            raise CampaignError(f"{path}: key 'scenario' is required (the base scenario file, a string)")
        base = path.parent / ref
    return parse_campaign(data, read_toml(Path(base), "base scenario", CampaignError))
