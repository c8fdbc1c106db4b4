"""JSBSim aircraft in scenario files: ``[plant] kind = "jsbsim"`` (thesis sections 3.5-3.7).

The aircraft is trimmed at ``mach`` / ``altitude_m`` and its short-period model (3.3) identified
with the AOA integrator (3.11); the design is then an ordinary linear scenario on that model:
``[nominal]`` (``kind = "lq_pi"``, (3.11)-(3.12)), ``[reference]`` and ``[adaptive]`` as for a
linear plant (docs/scenarios.md), so the gains are data of the scenario file. ``[controller]
kind = "nominal"`` flies the LQ-PI loop alone.

``[[failures]]``, any number, each at its ``time``: at most one with the short-period words of
(3.1) (``lambda_alpha``, ``lambda_q``, ``lambda_delta``, ``d_trm``, or ``actuator = "elevator"``,
``kind = "effectiveness"`` for ``lambda_delta``), and any physical failures of the aircraft's
effectors in the actuator words every plant shares (``actuator = "e1"``, ``kind = "lock"``,
``position`` / ``fraction`` / ``effectiveness``; the effectors and kinds of
:mod:`vadapt.plants.jsbsim_effectors`: ``t1..t4 e1 e2 a1 a2 r1 r2``). With physical failures the
aircraft is flown as a :class:`~vadapt.plants.jsbsim_effectors.JSBSimEffectorPlant` (its healthy
short-period model is the unsplit aircraft's). The design model gets the same change where it has
it: (3.1)'s, and the elevator halves' locks and effectiveness as the ``Lambda``, ``f`` of the one
elevator input (:func:`design_change`); failures of the ailerons, rudder halves and engines leave
the short-period design model as it is (it has no lateral states, and the thrust's pitching moment
is not in (3.1)).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, replace

import numpy as np
import xarray as xr

from vadapt.errors import FailureError, ModelError, ScenarioError
from vadapt.plants.failures import ParameterChange, failure_event
from vadapt.plants.jsbsim_effectors import EffectorFailure, JSBSimEffectorPlant
from vadapt.plants.jsbsim_plant import JSBSimPlant, TrimError
from vadapt.plants.jsbsim_transport import identified_transport, linear_failure
from vadapt.plants.short_period import (
    ShortPeriodDerivatives,
    ShortPeriodUncertainty,
    short_period_failure,
    short_period_matrices,
    short_period_plant,
)
from vadapt.scenario import linear, transport
from vadapt.scenario.base import Save, Scenario, command_table, failure_time, finish, read_failures, read_input_path
from vadapt.sim.jsbsim_loop import run_jsbsim
from vadapt.toml_table import Table

_UNCERTAINTY = ("lambda_alpha", "lambda_q", "lambda_delta", "d_trm")
_ELEVATOR = ("delta", "elevator")  # the (3.1) channel's names
EffectorEvents = tuple[tuple[float, EffectorFailure], ...]


def trimmed(aircraft: str, mach: float, altitude_m: float, *, effectors: bool = False) -> JSBSimPlant:
    """A fresh ``aircraft`` trimmed (and identified) at ``mach``, ``altitude_m`` (m); with
    ``effectors``, a :class:`JSBSimEffectorPlant` (every effector driven and failable)."""
    plant = JSBSimEffectorPlant(aircraft) if effectors else JSBSimPlant(aircraft)
    plant.trim(mach, altitude_m)
    return plant


_SHARED: dict[tuple, JSBSimPlant | TrimError] = {}  # shared(): one aircraft per flight condition and process
_MAX_SHARED = 16
# JSBSim is not thread-safe: every use of a shared aircraft (trim, flight) holds this lock
LOCK = threading.RLock()


def shared(aircraft: str, mach: float, altitude_m: float, *, effectors: bool = False) -> JSBSimPlant:
    """:func:`trimmed`, once per flight condition and process: the aircraft scenarios fly.

    Shared by every scenario of the condition: each flight starts with
    :meth:`~vadapt.plants.jsbsim_plant.JSBSimPlant.restore_trim` (0.7 ms instead of a new aircraft
    and a trim, 20 ms), which gives the same state whatever was flown before, so a flight's result
    does not depend on the process or the flights before it. A condition that does not trim raises
    :class:`~vadapt.plants.jsbsim_plant.TrimError` (remembered too). Hold :data:`LOCK` while using it.
    """
    key = (aircraft, float(mach), float(altitude_m), bool(effectors))
    with LOCK:
        if key not in _SHARED:
            try:
                plant: JSBSimPlant | TrimError = trimmed(aircraft, mach, altitude_m, effectors=effectors)
            except TrimError as exc:
                plant = exc
            if len(_SHARED) >= _MAX_SHARED:
                _SHARED.pop(next(iter(_SHARED)))
            _SHARED[key] = plant
        found = _SHARED[key]
    if isinstance(found, TrimError):
        raise TrimError(str(found))
    return found


@dataclass(frozen=True)
class Flight:
    """How a JSBSim scenario runs: the trim condition and the failures injected (the input path is
    the scenario's, ``[plant] input_delay_s``, ``input_gain``: the aircraft receives ``input_gain * u(t - tau)``)."""

    aircraft: str
    mach: float
    altitude_m: float
    failure: tuple[float, ShortPeriodUncertainty] | None
    effector_failures: EffectorEvents = ()

    def __call__(self, sc: Scenario, *, baseline: bool = False, save: Save = "full", extras: bool = True) -> xr.Dataset:
        """Fly ``sc``'s law (its baseline's with ``baseline``) on the aircraft restored to its trim
        (:func:`shared`); ``extras=False``: without the aircraft's own variables (airspeed, pitch,
        altitude, surface positions: :func:`~vadapt.sim.jsbsim_loop.run_jsbsim`)."""
        loop = sc.baseline if baseline else sc.loop
        with LOCK:
            plant = shared(self.aircraft, self.mach, self.altitude_m, effectors=bool(self.effector_failures))
            plant.restore_trim()
            return run_jsbsim(plant, loop, sc.command, sc.t_final, self.failure, self.effector_failures, save=save,
                              save_every=sc.save_every, divergence_bound=sc.divergence_bound,
                              input_delay=sc.input_path.delay_s, input_gain=sc.input_path.gain,
                              extras=extras)  # fmt: skip


def _needs_effectors(top: Table) -> bool:
    """Whether ``[[failures]]`` names an effector (not the (3.1) words)."""
    items = top.data.get("failures", [])
    return any(isinstance(i, dict) and i.get("actuator", "elevator") not in _ELEVATOR for i in items)


def _failures(
    top: Table, plant: JSBSimPlant
) -> tuple[tuple[float, ShortPeriodUncertainty] | None, EffectorEvents, tuple[ParameterChange, ...]]:
    """``[[failures]]``: the (3.1) failure, the effector failures, and the design model's changes."""
    items = top.get("failures", [], kind=list)
    unc: tuple[float, ShortPeriodUncertainty] | None = None
    physical: list[tuple[float, EffectorFailure]] = []
    labels: dict[float, list[str]] = {}
    for i, raw in enumerate(items):
        t = Table(raw, f"failures[{i}]")
        time = failure_time(top, t)
        actuator = t.get("actuator", None, kind=str)
        label = t.get("label", None, kind=str)
        if actuator is None or actuator in _ELEVATOR:
            if unc is not None:
                raise ScenarioError(f"[failures[{i}]]: a jsbsim scenario takes at most one entry with the (3.1) "
                                    "words (lambda_alpha, lambda_q, lambda_delta, d_trm); put them in one")  # fmt: skip
            values = {k: t.number(k, getattr(ShortPeriodUncertainty(), k)) for k in _UNCERTAINTY}
            if actuator is not None:
                kind = t.get("kind", "lock", kind=str)
                if kind != "effectiveness":
                    raise ScenarioError(f"[failures[{i}]]: actuator {actuator!r} is the (3.1) elevator channel and "
                                        "takes kind = 'effectiveness' (= lambda_delta) only; lock, float or run "
                                        "hard over the elevator halves 'e1', 'e2'")  # fmt: skip
                values["lambda_delta"] = t.number("effectiveness")
            unc = (time, ShortPeriodUncertainty(**values))
            text = label or short_period_failure(time, unc[1]).label
        else:
            kind = t.require("kind", kind=str)
            values = {k: t.number(k) for k in ("position", "fraction", "effectiveness") if k in t.data}
            failure = EffectorFailure(actuator, kind, **values)  # type: ignore[arg-type]
            try:
                plant.failure_properties(failure)  # type: ignore[attr-defined]
            except FailureError as exc:
                raise ScenarioError(f"[failures[{i}]]: {exc}") from exc
            physical.append((time, failure))
            text = label or str(failure)
        labels.setdefault(time, []).append(text)
        t.done()
    der = plant.identified.short_period
    changes = tuple(design_change(t, der, plant, unc[1] if unc and unc[0] <= t else ShortPeriodUncertainty(),
                                  [f for tf, f in physical if tf <= t], ", ".join(labels[t]))
                    for t in sorted(labels))  # fmt: skip
    return unc, tuple(physical), changes


def design_change(
    time: float,
    der: ShortPeriodDerivatives,
    plant: JSBSimPlant,
    unc: ShortPeriodUncertainty,
    failures: list[EffectorFailure],
    label: str,
) -> ParameterChange:
    """The short-period design model (3.11) under ``unc`` and the effector ``failures`` in force.

    The aircraft's elevator is ``0.5 (k1 e1 + k2 e2)`` (:mod:`vadapt.plants.jsbsim_effectors`); a free
    half follows the (3.1) channel ``delta_trim + lambda_delta (delta + d_trm)``, a jammed one holds its
    position ``J``. So the elevator's change from trim is ``Lambda delta + f`` with
    ``Lambda = 0.5 lambda_delta sum_free k`` and
    ``f = 0.5 sum_free k (delta_trim + lambda_delta d_trm) + 0.5 sum_jammed k J - delta_trim``
    (healthy halves: ``Lambda = lambda_delta``, ``f = lambda_delta d_trm``, as (3.1)).
    """
    halves = [f for f in failures if f.actuator in ("e1", "e2")]
    if not halves:
        return replace(short_period_failure(time, unc, der, integrator=True), label=label)
    A, _ = short_period_matrices(der, unc, integrator=True)
    trim = plant.trim_point.elevator_rad
    gain, jam = {"e1": 1.0, "e2": 1.0}, {}
    for failure in halves:
        e = plant.effector(failure.actuator)  # type: ignore[attr-defined]
        props = plant.failure_properties(failure)  # type: ignore[attr-defined]
        gain[e.name] = props.get(e.effectiveness, gain[e.name])
        if e.jam in props:
            jam[e.name] = props[e.jam_position]
    free = [h for h in gain if h not in jam]
    lam = 0.5 * unc.lambda_delta * sum(gain[h] for h in free)
    f = (0.5 * sum(gain[h] for h in free) * (trim + unc.lambda_delta * unc.d_trm)
         + 0.5 * sum(gain[h] * jam[h] for h in jam) - trim)  # fmt: skip
    return ParameterChange(time=time, A=A, Lambda=np.array([lam]), f=np.array([f]), label=label)


def _transport(top: Table, pt: Table, name: str, description: str, aircraft: str, mach: float,
               alt: float) -> Scenario:  # fmt: skip
    """``[plant] design = "transport"``: chapter 5's loops on the aircraft's identified 6-DoF model
    (:func:`vadapt.plants.jsbsim_transport.identified_transport`), flown with its ten effectors."""
    for key in ("reference", "nominal", "adaptive"):
        if key in top.data:
            raise ScenarioError(f"section [{key}] does not apply to plant.design = 'transport' (its loops are "
                                "chapter 5's, built from the identified model); use [controller]")  # fmt: skip
    ctl = Table(top.get("controller", {}, kind=dict), "controller")
    kind = ctl.get("kind", "adaptive", kind=str)
    tsh = ctl.get("tsh", True, kind=bool)
    ctl.done()
    if kind not in transport.CONTROLLERS:
        raise ScenarioError(f"key 'controller.kind' = {kind!r}; use one of {', '.join(transport.CONTROLLERS)}")
    with LOCK:
        plant = shared(aircraft, mach, alt, effectors=True)
        plant.restore_trim()  # a shared aircraft may have flown (engine_out_position reads it at trim)
        model = identified_transport(plant)
    path = read_input_path(pt)  # finish checks it against JSBSim's step
    pt.done()
    loop = transport.adaptive_loop(model, tsh=tsh) if kind == "adaptive" else transport.CONTROLLERS[kind](model)
    physical: list[tuple[float, EffectorFailure]] = []

    def failure(t: Table, time: float, earlier: tuple[ParameterChange, ...]) -> ParameterChange:
        actuator = t.require("actuator", kind=str)
        if actuator in _ELEVATOR:
            raise ScenarioError(f"key '{t.key('actuator')}' = {actuator!r}: plant.design = 'transport' has no (3.1) "
                                "elevator channel; fail the "
                                "effectors t1..t4, e1, e2, a1, a2, r1, r2")  # fmt: skip
        values = {k: t.number(k) for k in ("position", "fraction", "effectiveness") if k in t.data}
        eff = EffectorFailure(actuator, t.get("kind", "lock", kind=str), **values)  # type: ignore[arg-type]
        try:
            with LOCK:
                plant.restore_trim()
                linear = linear_failure(model, plant, eff)
        except (FailureError, ModelError) as exc:
            known = actuator in plant.input_names
            key = ("actuator" if not known else "kind" if eff.kind not in plant.effector(actuator).kinds
                   else next(iter(values), "kind"))  # fmt: skip
            raise ScenarioError(f"key '{t.key(key)}': {exc}") from exc
        physical.append((time, eff))
        return failure_event(model, time, linear, after=earlier[-1] if earlier else None, label=str(eff))

    failures = read_failures(top, model.plant, failure)
    physical.sort(key=lambda item: item[0])
    return finish(top, name, description, loop, transport.nominal_loop(model), command_table(top, loop), failures,
                  dt=plant.dt, runner=Flight(aircraft, mach, alt, None, tuple(physical)), input_path=path,
                  model=f"chapter 5's 5-state model of the {aircraft} identified at trim (alpha, q, beta, p, r; "
                  "10 effectors), not the nonlinear aircraft")  # fmt: skip


def parse(top: Table, pt: Table, name: str, description: str) -> Scenario:
    """A JSBSim scenario (``[plant]`` read from ``pt``): trims the aircraft to identify the design model."""
    aircraft = pt.get("aircraft", "B747", kind=str)
    mach, alt = pt.number("mach", 0.3, positive=True), pt.number("altitude_m", 1000.0)
    design = pt.get("design", "short_period", kind=str)
    if design == "transport":
        return _transport(top, pt, name, description, aircraft, mach, alt)
    if design != "short_period":
        raise ScenarioError(f"key 'plant.design' = {design!r}; use 'short_period' (the chapter-3 alpha loop) or "
                            "'transport' (chapter 5's 6-DoF loops on the ten effectors)")  # fmt: skip
    ctl = Table(top.get("controller", {}, kind=dict), "controller")
    kind = ctl.get("kind", "adaptive", kind=str)
    ctl.done()
    if kind not in ("adaptive", "nominal"):
        raise ScenarioError(f"key 'controller.kind' = {kind!r}; use 'adaptive' or 'nominal'")
    plant = shared(aircraft, mach, alt, effectors=_needs_effectors(top))
    der = plant.identified.short_period
    model = short_period_plant(der, integrator=True)
    path = read_input_path(pt)  # before linear.loops, which checks that [plant] is read; finish checks it
    adaptive, nominal = linear.loops(top, pt, model, {"model": "short_period", "derivatives": der, "integrator": True})
    failure, physical, changes = _failures(top, plant)
    loop = nominal if kind == "nominal" else adaptive
    return finish(top, name, description, loop, nominal, command_table(top, loop), changes, dt=plant.dt,
                  runner=Flight(aircraft, mach, alt, failure, physical), model="the short-period design model "
                  f"(3.3), (3.11) identified at trim, not the nonlinear {aircraft}", input_path=path)  # fmt: skip
