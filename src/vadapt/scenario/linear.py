"""Linear plants in scenario files: ``[plant] model = "linear"`` (the matrices) or ``"short_period"`` (3.1).

This module owns their ``[plant]``, ``[nominal]``, ``[reference]``, ``[adaptive]`` and ``[[failures]]``
tables (docs/scenarios.md). A failure sets plant parameters from its time on: the matrices
(``A``, ``Lambda``, ``f``, ``d``), the short period's uncertainty (3.1) (``lambda_alpha``,
``lambda_q``, ``lambda_delta``, ``d_trm``), or an actuator failure in the words every plant
shares (``actuator``, ``kind``, ``position`` / ``fraction`` / ``effectiveness``;
:mod:`vadapt.plants.failures`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from vadapt.control.law import adaptive_law
from vadapt.control.nominal import alpha_feedforward, lq_pi, lq_state_feedback
from vadapt.control.saturation import saturation
from vadapt.errors import ScenarioError
from vadapt.limits import check, current
from vadapt.models.gains import NominalGains, adaptive_gains
from vadapt.models.plant import LinearPlant, ReferenceModel, linear_plant
from vadapt.plants.failures import Actuators, ParameterChange, failure_event
from vadapt.plants.short_period import (
    ShortPeriodDerivatives,
    ShortPeriodUncertainty,
    short_period_failure,
    short_period_matrices,
    short_period_plant,
)
from vadapt.scenario.base import (
    Scenario,
    built_once,
    command_table,
    finish,
    read_actuator_failure,
    read_failures,
    read_input_path,
    read_modification,
)
from vadapt.sim.case import FailureCase
from vadapt.sim.closed_loop import ClosedLoop, closed_loop
from vadapt.toml_table import Table as _Table

_SP_DERIVATIVES = ("L_alpha", "L_q", "M_alpha", "M_q", "M_delta")
_SP_UNCERTAINTY = ("lambda_alpha", "lambda_q", "lambda_delta", "d_trm")
_NOMINAL = ShortPeriodUncertainty()  # the defaults of a failure's (3.1) uncertainty: none


def _plant(t: _Table) -> tuple[LinearPlant, dict]:
    model = t.get("model", "linear", kind=str)
    if model == "short_period":
        der = ShortPeriodDerivatives(**{k: t.number(k, getattr(ShortPeriodDerivatives(), k)) for k in _SP_DERIVATIVES})
        integrator = t.get("integrator", False, kind=bool)
        plant = short_period_plant(der, integrator=integrator)
        x0 = t.array("x0")
        if x0 is not None:
            plant = replace(plant, x0=x0)
        return plant, {"model": model, "derivatives": der, "integrator": integrator}
    if model != "linear":
        raise ScenarioError(f"key 'plant.model' = {model!r} is unknown; use 'short_period', 'linear' or 'transport'")
    A, B = t.array("A"), t.array("B")
    if A is not None:  # before any solve or compile, which grow as n^3 and n^2
        n = A.shape[0] if A.ndim else 1
        check(f"key 'plant.A' ({n} states: its kernel and Lyapunov solve)", n, "max_states", "states", current())
    if A is None or B is None:
        raise ScenarioError("a linear plant needs 'plant.A' and 'plant.B'")
    E = t.array("E")
    plant = linear_plant(
        A, B,
        Lambda=t.array("Lambda", 1.0), f=t.array("f", 0.0), E=E, d=t.array("d", 0.0),
        x0=t.array("x0", 0.0), n_commands=t.integer("n_commands", 1, minimum=1),
        state_names=t.get("state_names", None, kind=list),
        input_names=t.get("input_names", None, kind=list),
        state_units=t.get("state_units", None, kind=list), input_units=t.get("input_units", None, kind=list),
    )  # fmt: skip
    return plant, {"model": model}


def _nominal(t: _Table, plant: LinearPlant, info: dict, l: int) -> NominalGains:
    kind = t.get("kind", "none", kind=str)
    m, n = plant.m, plant.n
    if kind == "none":
        return NominalGains(np.zeros((m, n)), np.zeros((m, l)))
    if kind == "gains":
        K_x, K_r = t.array("K_x", shape=(m, n)), t.array("K_r", np.zeros((m, l)), shape=(m, l))
        if K_x is None:
            raise ScenarioError("nominal kind 'gains' needs 'nominal.K_x'")
        return NominalGains(K_x, K_r)
    Q_J, R_J = t.array("Q_J"), t.array("R_J", 1.0)
    if Q_J is None:
        raise ScenarioError(f"nominal kind {kind!r} needs 'nominal.Q_J'")
    if kind == "lq":
        k_x = lq_state_feedback(plant.A, plant.B, Q_J, R_J)
        ff = t.get("feedforward", "alpha", kind=str)
        if ff == "alpha":
            if m != 1:
                raise ScenarioError("nominal.feedforward = 'alpha' needs a single-input plant")
            K_r = np.array([[alpha_feedforward(plant.A, plant.B[:, 0], k_x[0])]])
        elif ff == "none":
            K_r = np.zeros((m, l))
        else:
            raise ScenarioError(f"key 'nominal.feedforward' = {ff!r}; use 'alpha' or 'none'")
        return NominalGains(k_x, K_r)
    if kind == "lq_pi":
        if not info.get("integrator"):
            raise ScenarioError("nominal kind 'lq_pi' needs plant.integrator = true")
        der = info["derivatives"]
        A_sp, b_sp = short_period_matrices(der, ShortPeriodUncertainty())
        _, _, k_x = lq_pi(A_sp, b_sp, Q_J, R_J)
        return NominalGains(k_x.reshape(1, -1), np.zeros((1, l)))
    raise ScenarioError(f"key 'nominal.kind' = {kind!r}; use 'none', 'gains', 'lq' or 'lq_pi'")


def _failure(t: _Table, time: float, earlier: tuple[ParameterChange, ...], loop: ClosedLoop, info: dict):
    """One ``[[failures]]`` table: an actuator failure, a short-period uncertainty (3.1) or new matrices."""
    if "actuator" in t.data:
        current = FailureCase(loop, earlier).final_plant
        units = {n: u for n, u in zip(current.input_names, current.input_units, strict=True) if u}
        actuators = Actuators(current, loop.law.saturation, units=units)
        failure = read_actuator_failure(t, actuators)
        return failure_event(actuators, time, failure, A=t.array("A"))
    if info["model"] == "short_period":
        unc = ShortPeriodUncertainty(**{k: t.number(k, getattr(_NOMINAL, k)) for k in _SP_UNCERTAINTY})
        return short_period_failure(time, unc, info["derivatives"], integrator=info["integrator"])
    return ParameterChange(time, A=t.array("A"), Lambda=t.array("Lambda"), f=t.array("f"), d=t.array("d"))


def parse(top: _Table, pt: _Table, name: str, description: str) -> Scenario:
    """A linear or short-period scenario (``[plant]`` read from ``pt``)."""

    def build() -> tuple:
        plant, info = _plant(pt)
        return (plant, info, *loops(top, pt, plant, info))

    path = read_input_path(pt)
    plant, info, loop, baseline = built_once(top, pt, ("reference", "nominal", "adaptive"), build)
    command = command_table(top, loop)
    failures = read_failures(top, plant, lambda t, time, earlier: _failure(t, time, earlier, loop, info),
                             depends=(loop, info))  # fmt: skip
    return finish(top, name, description, loop, baseline, command, failures, input_path=path)


def loops(top: _Table, pt: _Table, plant: LinearPlant, info: dict) -> tuple[ClosedLoop, ClosedLoop]:
    """The adaptive loop and its fixed-gain baseline on ``plant`` (``[plant]`` saturation keys,
    ``[nominal]``, ``[reference]``, ``[adaptive]``); ``info`` says what the plant is (``model``, and
    for the short period its ``derivatives`` and ``integrator``)."""
    sat_kind = pt.get("saturation", "none", kind=str)
    sat = saturation(sat_kind, plant.m, u_min=pt.array("u_min", finite=False), u_max=pt.array("u_max", finite=False),
                     rate_max=pt.array("rate_max", finite=False),
                     rate_bandwidth=pt.number("rate_bandwidth", np.inf, positive=True, finite=False))  # fmt: skip
    pt.done()
    rt = _Table(top.get("reference", {}, kind=dict), "reference")
    nt = _Table(top.get("nominal", {}, kind=dict), "nominal")
    l = plant.E.shape[1]
    nominal = _nominal(nt, plant, info, l)
    nt.done()
    A_m, B_m = rt.array("A_m", shape=(plant.n, plant.n)), rt.array("B_m", shape=(plant.n, l))
    if A_m is None:
        A_m = plant.A + plant.B @ nominal.K_x
    if B_m is None:
        B_m = plant.E + plant.B @ nominal.K_r
    short = info["model"] == "short_period"
    # the short-period's command is the elevator command delta_c; a generic plant's are r1, r2, ...
    reference = ReferenceModel(A_m, B_m,
                               tuple(rt.get("command_names", [], kind=list)) or (
                                   ("delta_c",) if short and l == 1 else ()),
                               tuple(rt.get("command_units", [], kind=list))
                               or (("rad",) if short else ()))  # fmt: skip
    rt.done()
    at = _Table(top.get("adaptive", {}, kind=dict), "adaptive")
    gains = adaptive_gains(
        B_s=at.array("B_s", plant.B), n_commands=reference.l, Q=at.array("Q", 1.0),
        Gamma=at.array("Gamma"), Gamma_u=at.array("Gamma_u"),
        Gamma_lambda=at.array("Gamma_lambda"), Theta0=at.array("Theta0"),
        lambda_hat0=at.array("lambda_hat0", 1.0), tsh=at.get("tsh", False, kind=bool),
        adapt_lambda=at.get("adapt_lambda", None, kind=bool),
        adaptive=at.get("enabled", True, kind=bool),
        adapted=_adapted(at.get("adapt", None, kind=list), plant, reference),
        modification=read_modification(at, plant.m), prefix="adaptive.",
    )  # fmt: skip
    at.done()
    law = adaptive_law(reference, gains, nominal, sat)
    loop = closed_loop(plant, law)
    fixed = adaptive_law(reference, replace(gains, adaptive=False, tsh=False, adapt_lambda=False),
                         nominal, sat)  # fmt: skip
    baseline = closed_loop(plant, fixed)
    return loop, baseline


def _adapted(names: list | None, plant: LinearPlant, reference: ReferenceModel) -> np.ndarray | None:
    """``[adaptive] adapt``: the regressor entries that adapt, by block (``"x"``, ``"r"``, ``"bias"``)
    or by state / command name; default all of ``omega = [x; r; 1]``."""
    if names is None:
        return None
    entries = [*plant.state_names, *reference.command_names, "bias"]
    blocks = {"x": list(plant.state_names), "r": list(reference.command_names), "bias": ["bias"]}
    mask = np.zeros(len(entries), bool)
    for name in names:
        if not isinstance(name, str) or (name not in blocks and name not in entries):
            raise ScenarioError(f"key 'adaptive.adapt' has {name!r}; use 'x', 'r', 'bias' or a state or command "
                                f"name ({', '.join(entries[:-1])})")  # fmt: skip
        for entry in blocks.get(name, [name]):
            mask[entries.index(entry)] = True
    if not mask.any():
        raise ScenarioError("key 'adaptive.adapt' is empty; name at least one regressor entry ('x', 'r', 'bias')")
    return mask
