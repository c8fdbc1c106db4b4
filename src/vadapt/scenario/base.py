"""What every scenario has, whatever its plant: the :class:`Scenario` type and the tables they share.

``[command]``, ``[simulation]`` and ``[rlas]`` are read here; ``[plant]``, ``[[failures]]`` and the
controller tables belong to the plant kind's module (:mod:`.linear`, :mod:`.transport`,
:mod:`.jsbsim`).
"""

from __future__ import annotations

import contextlib
import json
import operator
from collections.abc import Callable, Iterator
from contextvars import ContextVar
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Literal, TypeVar

import numpy as np
import xarray as xr

from vadapt.control.commands import Command, Constant, Doublets, Schedule, SquareWave, Step
from vadapt.errors import ModelError, ScenarioError, VadaptError
from vadapt.limits import check, current
from vadapt.models.gains import MODIFICATION_PARAMETERS, Modification, modification
from vadapt.models.plant import LinearPlant
from vadapt.plants.failures import Actuated, ActuatorFailure, ParameterChange, actuator_failure
from vadapt.sim.case import FailureCase
from vadapt.sim.closed_loop import ClosedLoop
from vadapt.sim.simulate import input_path as input_path_arrays
from vadapt.sim.simulate import simulate
from vadapt.toml_table import Table

Save = Literal["full", "metrics"]
T = TypeVar("T")
# a campaign's memo of its scenario readers' results (reused): reader -> (inputs, keys marked read, result)
Memo = dict[str, tuple]
_MEMO: ContextVar[Memo | None] = ContextVar("vadapt_scenario_memo", default=None)


@contextlib.contextmanager
def reusing(memo: Memo | None) -> Iterator[None]:
    """Make ``memo`` the one :func:`reused` consults inside the ``with`` block (None: build everything)."""
    token = _MEMO.set(memo)
    try:
        yield
    finally:
        _MEMO.reset(token)


def reused(what: str, inputs: tuple, tables: tuple[Table, ...], read: Callable[[], T]) -> T:
    """``read()``, or, inside :func:`reusing` a campaign's memo, what it returned for the previous
    scenario if that one's ``inputs`` were the same objects (compared by identity).

    A campaign's scenarios are its base document with the keys of its space replaced
    (:meth:`~vadapt.campaign.space.Campaign.scenario_data`): every table those keys do not touch
    is the base document's own object, which nothing modifies, so a reader given the same objects
    builds the same thing. The tables the space does not change are thus read and checked once
    per campaign, those it changes for every scenario, by the same code. ``inputs`` must hold
    everything ``read`` depends on: the raw tables (None where absent) and the objects built
    before it. The keys ``read`` marked read in ``tables`` (for their
    :meth:`~vadapt.toml_table.Table.done` checks) are marked again when its result is reused. An
    error is never kept: the next scenario reads its tables again and raises it again.
    """
    memo = _MEMO.get()
    if memo is None:
        return read()
    entry = memo.get(what)
    if entry is not None and len(entry[0]) == len(inputs) and all(map(operator.is_, entry[0], inputs)):
        for table, keys in zip(tables, entry[1], strict=True):
            table.used |= keys
        return entry[2]
    before = [set(t.used) for t in tables]
    result = read()
    memo[what] = (inputs, tuple(t.used - b for t, b in zip(tables, before, strict=True)), result)
    return result


@dataclass(frozen=True)
class VerificationSettings:
    """``[rlas]``: the constant command ``delta_c`` (one value per command channel; default: the
    scenario's largest command), optional fixed ``theta_xc``, spec and verification windows."""

    delta_c: tuple[float, ...] = (0.1,)
    theta_xc: np.ndarray | None = None
    spec: str | None = None  # None: thesis-3.10 for a loop with alpha and q, else no spec
    n_alpha: float | None = None
    tau_max: float | None = None
    verify_t1: tuple[float, ...] = (0.0, 1.0, 2.0, 5.0, 10.0, 20.0)
    verify_window: float = 5.0


@dataclass(frozen=True)
class InputPath:
    """``[plant] input_delay_s`` and ``input_gain``: the plant sees ``input_gain * u(t - input_delay_s)``
    (an exact delay of a whole number of steps; before ``t = input_delay_s`` the input at rest, 0)."""

    delay_s: float = 0.0
    gain: np.ndarray | float = 1.0

    def kwargs(self) -> dict:
        """:func:`~vadapt.sim.simulate.simulate`'s ``input_delay`` and ``input_gain``."""
        return {"input_delay": self.delay_s, "input_gain": self.gain}


def read_input_path(pt: Table) -> InputPath:
    """``[plant] input_delay_s`` (s, >= 0) and ``input_gain`` (a positive scalar or one per input);
    :func:`finish` checks the delay against the step and the gain against the inputs."""
    return reused("input path", (pt.data,), (pt,), lambda: _input_path(pt))


def _input_path(pt: Table) -> InputPath:
    delay = pt.number("input_delay_s", 0.0)
    if delay < 0:
        raise ScenarioError(f"key '{pt.key('input_delay_s')}' = {delay:g} s is negative; give a delay >= 0 s")
    gain = pt.array("input_gain", 1.0)
    if np.any(gain <= 0):
        raise ScenarioError(f"key '{pt.key('input_gain')}' = {gain.tolist()} must be > 0 (the plant sees gain x u)")
    return InputPath(delay, gain if gain.ndim else float(gain))


def run_linear(sc: Scenario, *, baseline: bool = False, save: Save = "full") -> xr.Dataset:
    """Run a scenario whose ``loop`` is the plant itself, in the batched simulator."""
    return simulate(sc.baseline if baseline else sc.loop, sc.command, list(sc.failures), t_final=sc.t_final,
                    dt=sc.dt, save=save, save_every=sc.save_every, divergence_bound=sc.divergence_bound,
                    specialize_gains=sc.specialize_gains, **sc.input_path.kwargs())  # fmt: skip


@dataclass(frozen=True)
class Scenario:
    """A complete scenario: what to simulate and how to analyse it, for any plant kind.

    ``loop`` and ``failures`` are the linear closed loop the analyses use (for a JSBSim aircraft,
    the design model identified at trim and its failures; ``model`` says which); ``baseline`` is the same loop with
    adaptation off. :meth:`run` simulates the scenario on its plant (the batched simulator for
    linear plants, JSBSim for an aircraft); ``batched`` says whether it can run in a campaign.
    """

    name: str
    loop: ClosedLoop
    baseline: ClosedLoop
    command: Command
    failures: tuple[ParameterChange, ...]
    t_final: float
    dt: float
    save_every: int = 1
    divergence_bound: float = 1e3
    rlas: VerificationSettings = field(default_factory=VerificationSettings)
    description: str = ""
    runner: Callable[..., xr.Dataset] = field(default=run_linear, repr=False)
    model: str = "the plant itself"
    input_path: InputPath = field(default_factory=InputPath)
    #: the batched simulator's kernel compiled with the gains written in (``[simulation]
    #: specialize_gains``; :func:`~vadapt.sim.simulate.simulate`'s ``specialize_gains``)
    specialize_gains: bool = False

    @cached_property
    def case(self) -> FailureCase:
        """The adaptive loop under the scenario's failures (segments, final plant, ``Theta*``)."""
        return FailureCase(self.loop, self.failures)

    @property
    def batched(self) -> bool:
        """Whether the plant is the linear loop itself (the batched simulator and campaigns run it)."""
        return self.runner is run_linear

    def run(self, *, baseline: bool = False, save: Save = "full") -> xr.Dataset:
        """Simulate the scenario (``baseline``: with adaptation off); the trajectory as a Dataset
        (:func:`vadapt.sim.simulate.simulate`'s variables and metrics)."""
        return self.runner(self, baseline=baseline, save=save)


def read_command(t: Table, names: tuple[str, ...]) -> Command:
    """``[command]``: ``constant``, ``step``, ``doublets``, ``schedule`` or ``square`` (docs/scenarios.md)."""
    kind = t.get("kind", None, kind=str)
    ch = t.get("channel", 0, kind=(int, str))
    if isinstance(ch, str):
        if ch not in names:
            raise ScenarioError(f"key 'command.channel' = {ch!r} is not a command; use one of {', '.join(names)}")
        ch = names.index(ch)
    if kind == "constant":
        value = t.get("value", None, kind=(int, float, list))
        if value is None:
            raise ScenarioError("command kind 'constant' needs 'command.value'")
        return Constant(value, channel=ch)
    if kind == "step":
        return Step(t.number("time"), t.number("value"), t.number("initial", 0.0), channel=ch)
    if kind == "doublets":
        starts = t.numbers("starts", [1.0])
        return Doublets(t.number("amplitude"), t.number("width", positive=True), starts, channel=ch)
    if kind == "schedule":
        times, values = t.array("times"), t.array("values")
        if times is None or values is None:
            raise ScenarioError("command kind 'schedule' needs 'command.times' and 'command.values'")
        if values.ndim == 1:
            values = values.reshape(-1, 1)
        return Schedule(times, values)
    if kind == "square":
        return SquareWave(t.number("amplitude"), t.number("period", positive=True), t.integer("seed", 0, minimum=0),
                          min_fraction=t.number("min_fraction", 0.25), channel=ch)  # fmt: skip
    raise ScenarioError(f"key 'command.kind' = {kind!r}; use 'constant', 'step', 'doublets', 'schedule' or 'square'")


def command_table(top: Table, loop: ClosedLoop) -> Command:
    """Read ``[command]`` (default: a constant zero) for ``loop``'s command names."""
    return reused("command", (top.data.get("command"), loop), (top,), lambda: _command(top, loop))


def _command(top: Table, loop: ClosedLoop) -> Command:
    ct = Table(top.get("command", {"kind": "constant", "value": 0.0}, kind=dict), "command")
    command = read_command(ct, loop.law.reference.command_names)
    ct.done()
    return command


def read_modification(t: Table, m: int) -> Modification:
    """``modification`` (``"none"`` | ``"sigma"`` | ``"e"`` | ``"projection"`` | ``"dead_zone"``) and its
    parameters (``sigma``, ``mu``, ``theta_max``, ``lambda_max``, ``projection_tolerance``, ``e0``)
    of a controller table (docs/modifications.md); a parameter of another modification is refused."""
    kind = t.get("modification", "none", kind=str)
    params: dict[str, object] = {}
    for name in sorted({p for ps in MODIFICATION_PARAMETERS.values() for p in ps}):
        if name in t.data:
            params[name] = t.array(name) if name == "theta_max" else t.number(name, positive=True)
    try:
        return modification(kind, m=m, prefix=f"{t.path}.", **params)
    except VadaptError as exc:
        raise ScenarioError(str(exc)) from None


def read_actuator_failure(t: Table, model: Actuated) -> ActuatorFailure:
    """An actuator failure in the words every plant shares: ``actuator``, ``kind`` (``lock`` |
    ``hardover`` | ``float`` | ``effectiveness`` | ``engine_out``, default ``lock``) and ``position``,
    ``fraction`` or ``effectiveness`` (:func:`vadapt.plants.failures.actuator_failure`)."""
    actuator = t.require("actuator", kind=str)
    kind = t.get("kind", "lock", kind=str)
    values = {k: t.number(k) for k in ("position", "fraction", "effectiveness") if k in t.data}
    return actuator_failure(model, actuator, kind, **values)


def read_failures(
    top: Table,
    plant: LinearPlant,
    build: Callable[[Table, float, tuple[ParameterChange, ...]], ParameterChange],
    depends: tuple | None = None,
) -> tuple[ParameterChange, ...]:
    """``[[failures]]`` in time order (file order on ties): ``build(table, time, earlier)`` makes each
    one (``earlier``: the failures before it); ``label`` renames it; each is checked against ``plant``.

    ``depends``: the objects ``build`` reads besides the tables; given, a campaign whose space
    leaves ``[[failures]]`` and ``[simulation]`` alone builds them once (:func:`reused`)."""
    if depends is None:
        return _failures(top, plant, build)
    inputs = (top.data.get("failures"), top.data.get("simulation"), plant, *depends)
    return reused("failures", inputs, (top,), lambda: _failures(top, plant, build))


def _failures(
    top: Table, plant: LinearPlant, build: Callable[[Table, float, tuple[ParameterChange, ...]], ParameterChange]
) -> tuple[ParameterChange, ...]:
    tables = [Table(raw, f"failures[{i}]") for i, raw in enumerate(top.get("failures", [], kind=list))]
    out: list[ParameterChange] = []
    for time, i in sorted((failure_time(top, t), i) for i, t in enumerate(tables)):
        t = tables[i]
        label = t.get("label", None, kind=str)
        event = build(t, time, tuple(out))
        if label:
            event = replace(event, label=label)
        t.done()
        try:
            event.apply(plant)  # validate shapes now, naming the table
        except VadaptError as exc:
            raise ScenarioError(f"[{t.path}]: {exc}") from None
        out.append(event)
    return tuple(out)


_BUILT: dict[str, tuple] = {}  # built_once's memo, by the JSON of the tables the builder reads


def built_once(top: Table, pt: Table, sections: tuple[str, ...], build: Callable[[], tuple]) -> tuple:
    """``build()`` (the plant and its loops), once per process for each content of ``[plant]``
    and the top-level tables ``sections`` it reads: a campaign whose space changes the failures
    or the command solves the nominal design (Riccati) and the Lyapunov equation once, and its
    scenarios share the loop objects (one kernel call). The key is the JSON of exactly those
    tables; the objects built are immutable, so sharing them is safe."""
    inputs = (sections, pt.data, *(top.data.get(k) for k in sections))
    return reused("loops", inputs, (top, pt), lambda: _built(top, pt, sections, build))


def _built(top: Table, pt: Table, sections: tuple[str, ...], build: Callable[[], tuple]) -> tuple:
    present = {k: top.data[k] for k in sections if k in top.data}
    key = json.dumps([pt.data, present], sort_keys=True, default=repr)
    if key in _BUILT:
        top.used.update(present)  # read (and checked) when the entry was built
        return _BUILT[key]
    built = build()
    if len(_BUILT) >= 32:
        _BUILT.pop(next(iter(_BUILT)))
    _BUILT[key] = built
    return built


def horizon(top: Table) -> float | None:
    """``simulation.t_final`` (s) as :func:`finish` will read it, or None if it is not a number.

    Read ahead (without marking the key read) so that tables read before ``[simulation]``, such
    as ``[[failures]]``, can be checked against the horizon; :func:`finish` reports a bad value.
    """
    return document_horizon(top.data)


def document_horizon(data: dict) -> float | None:
    """``simulation.t_final`` (s) of a scenario document (parsed TOML), its default if not given,
    or None if it is not a number > 0."""
    st = data.get("simulation", {})
    value = st.get("t_final", 30.0) if isinstance(st, dict) else None
    ok = isinstance(value, int | float) and not isinstance(value, bool) and np.isfinite(value) and value > 0
    return float(value) if ok else None


def failure_time(top: Table, t: Table) -> float:
    """The ``time`` (s) of the failure table ``t``: in ``[0, simulation.t_final)``."""
    time = t.number("time", minimum=0.0)
    t_final = horizon(top)
    if t_final is not None and time >= t_final:
        raise ScenarioError(f"key '{t.key('time')}' = {time:g} s is not before simulation.t_final = {t_final:g} s; "
                            "a failure must happen within the simulated horizon")  # fmt: skip
    return time


def finish(
    top: Table,
    name: str,
    description: str,
    loop: ClosedLoop,
    baseline: ClosedLoop,
    command: Command,
    failures: tuple[ParameterChange, ...],
    *,
    dt: float | None = None,
    runner: Callable[..., xr.Dataset] = run_linear,
    model: str = "the plant itself",
    input_path: InputPath | None = None,
) -> Scenario:
    """Read ``[simulation]`` and ``[rlas]`` and build the :class:`Scenario`.

    ``dt`` fixes the step (a JSBSim aircraft's), refusing ``simulation.dt`` then; ``input_path``
    (:func:`read_input_path`) is checked against the step and the plant's inputs."""
    simulation = reused("simulation", (top.data.get("simulation"), dt), (top,), lambda: _simulation(top, dt))
    t_final, dt, save_every, bound, specialize = simulation
    if specialize and runner is not run_linear:
        raise ScenarioError("key 'simulation.specialize_gains': a JSBSim aircraft flies the one-lane law stepped "
                            "from Python, not the batched kernel; remove the key")  # fmt: skip
    if isinstance(command, SquareWave) and command.period < 2 * dt:
        raise ScenarioError(f"key 'command.period' = {command.period:g} s is shorter than two steps "
                            f"(2 x simulation.dt = {2 * dt:g} s); give a longer period or a smaller dt")  # fmt: skip
    rl = top.data.get("rlas")
    by_command = command if not (isinstance(rl, dict) and "delta_c" in rl) else None  # the default delta_c
    rlas = reused("rlas", (rl, by_command, simulation, loop), (top,), lambda: _rlas(top, loop, command, t_final))
    top.done()
    path = input_path or InputPath()
    reused("input path check", (path, loop, simulation), (), lambda: _check_input_path(path, loop.plant.m, dt))
    return Scenario(name, loop, baseline, command, failures, t_final, dt, save_every, bound, rlas, description,
                    runner, model, path, specialize)  # fmt: skip


def _simulation(top: Table, dt: float | None) -> tuple[float, float, int, float, bool]:
    """``[simulation]``: ``t_final``, ``dt`` (unless fixed), ``save_every``, ``divergence_bound``,
    ``specialize_gains``."""
    st = Table(top.get("simulation", {}, kind=dict), "simulation")
    t_final = st.number("t_final", 30.0, positive=True)
    if dt is None:
        dt = st.number("dt", 0.005, positive=True)
    save_every = st.integer("save_every", 1, minimum=1)
    bound = st.number("divergence_bound", 1e3, positive=True)
    specialize = st.get("specialize_gains", False, kind=bool)
    st.done()
    check("keys 'simulation.t_final' / 'simulation.dt'", t_final / dt, "max_steps", "integration steps", current())
    steps = round(t_final / dt)
    if save_every > steps:
        raise ScenarioError(f"key '{st.key('save_every')}' = {save_every} steps ({save_every * dt:g} s) is longer "
                            f"than simulation.t_final = {t_final:g} s ({steps} steps of dt = {dt:g} s): only t = 0 "
                            f"would be saved; give save_every <= {steps}")  # fmt: skip
    return t_final, dt, save_every, bound, specialize


def _rlas(top: Table, loop: ClosedLoop, command: Command, t_final: float) -> VerificationSettings:
    """``[rlas]`` (``delta_c`` by default the largest command of ``command`` over ``t_final``)."""
    rl = Table(top.get("rlas", {}, kind=dict), "rlas")
    plant, l = loop.plant, loop.law.l
    dc = rl.array("delta_c", None, shape=(l,)) if "delta_c" in rl.data else command.to_schedule(t_final, l).largest()
    rlas = VerificationSettings(
        delta_c=tuple(float(v) for v in np.atleast_1d(dc)),
        theta_xc=rl.array("theta_xc", shape=(plant.m, plant.n)),
        spec=rl.get("spec", None, kind=str),
        n_alpha=rl.number("n_alpha", positive=True) if "n_alpha" in rl.data else None,
        tau_max=rl.number("tau_max", positive=True) if "tau_max" in rl.data else None,
        verify_t1=rl.numbers("verify_t1", list(VerificationSettings.verify_t1), minimum=0.0),
        verify_window=rl.number("verify_window", 5.0, positive=True),
    )
    rl.done()
    return rlas


def _check_input_path(path: InputPath, m: int, dt: float) -> None:
    """Check ``[plant] input_delay_s`` against the step ``dt`` and ``input_gain`` against the ``m`` inputs."""
    try:
        input_path_arrays(1, m, dt, path.delay_s, path.gain, 0.0)
    except ModelError as exc:
        key = "plant.input_delay_s" if "delay" in str(exc) else "plant.input_gain"
        raise ScenarioError(f"key '{key}': {exc}") from None
