"""The chapter-5 transport (:mod:`vadapt.plants.transport_aircraft`) in scenario files, and its closed loops (5.3-5.4).

``[plant] model = "transport"`` with ``variant``; ``[controller] kind`` = ``adaptive`` (with ``tsh`` and
a robustness ``modification``, docs/modifications.md),
``nominal`` or ``fixed_allocation``; ``[[failures]]`` in the actuator words every plant shares
(cumulative: several failures all stay in force), optionally with a new ``A``. The loops are the
one adaptive law of :mod:`vadapt.control.law` with ``K_nom`` of Appendix A inside it and
``Theta0 = 0`` (so ``K_x(t0) = K_nom_x``, ``K_r(t0) = K_nom_r``, ``k_f(t0) = 0``).
"""

from __future__ import annotations

import numpy as np

from vadapt.control.law import adaptive_law
from vadapt.control.nominal import pseudo_inverse_allocation
from vadapt.errors import ModelError, ScenarioError
from vadapt.models.gains import Modification, NominalGains, adaptive_gains
from vadapt.models.validation import Array
from vadapt.plants.failures import ParameterChange, failure_event
from vadapt.plants.transport_aircraft import TransportModel, load_transport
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
from vadapt.sim.closed_loop import ClosedLoop, closed_loop
from vadapt.toml_table import Table


def nominal_gains(model: TransportModel) -> NominalGains:
    """Appendix A: ``K_nom_x = B_a (B_p B_a)^+ (A_m - A_p)``, ``K_nom_r = B_a (B_p B_a)^+ B_m``."""
    return pseudo_inverse_allocation(model.plant.A, model.plant.B, model.reference, model.B_a)


def _loop(model: TransportModel, B_s: Array, *, adaptive: bool, tsh: bool,
          modification: Modification | None = None) -> ClosedLoop:  # fmt: skip
    gains = adaptive_gains(
        B_s=B_s, n_commands=model.reference.l, Q=model.Q, Gamma_u=model.Gamma_i,
        Gamma_lambda=model.Gamma_i, lambda_hat0=model.lambda_hat0, tsh=tsh, adaptive=adaptive,
        modification=modification, prefix="controller.",
    )  # fmt: skip
    law = adaptive_law(model.reference, gains, nominal_gains(model), model.limits)
    return closed_loop(model.plant, law)


def nominal_loop(model: TransportModel) -> ClosedLoop:
    """The fixed nominal controller ``u_c = K_nom_x x + K_nom_r r`` (section 5.4)."""
    return _loop(model, model.plant.B, adaptive=False, tsh=False)


def adaptive_loop(model: TransportModel, *, tsh: bool = True, modification: Modification | None = None) -> ClosedLoop:
    """The adaptive allocation (5.4), (5.11)-(5.14); ``tsh`` adds the hedging of (5.10), (5.14).

    ``Gamma_1 = Gamma_2 = Gamma_3 = Gamma_4 = Gamma_i`` as input-side rates, ``B_s = B_p``;
    ``modification`` a robustness modification of the law (docs/modifications.md).
    """
    return _loop(model, model.plant.B, adaptive=True, tsh=tsh, modification=modification)


def fixed_allocation_loop(model: TransportModel) -> ClosedLoop:
    """The prior art of section 5.3: ``u_c = B_a u_a``, ``u_a`` adapted directly, without TSH.

    With ``Theta_a`` (4 x p) adapted by ``Theta_a_dot = -Gamma_a (B_p B_a)^T P e omega^T`` and
    ``Gamma_a = B_a^+ Gamma_i B_a^+T``, the actuator gains ``Theta = B_a Theta_a`` obey
    ``Theta_dot = -Gamma_i (B_p Pi)^T P e omega^T`` with ``Pi = B_a B_a^+`` (because ``Gamma_i`` is
    equal within each ``B_a`` channel, ``Gamma_i Pi = Pi Gamma_i``). So this is the one law with
    ``B_s = B_p Pi``: ``Theta`` stays in the range of ``B_a`` (``K_nom`` is there) and the 10
    real actuators keep their own limits and failures.
    """
    Pi = model.B_a @ np.linalg.pinv(model.B_a)
    if not np.allclose(model.Gamma_i @ Pi, Pi @ model.Gamma_i):
        raise ModelError("Gamma_i must be equal within each B_a channel for the fixed allocation")
    return _loop(model, model.plant.B @ Pi, adaptive=True, tsh=False)


CONTROLLERS = {"adaptive": adaptive_loop, "nominal": nominal_loop, "fixed_allocation": fixed_allocation_loop}


def parse(top: Table, pt: Table, name: str, description: str) -> Scenario:
    """A transport scenario (``[plant]`` read from ``pt``)."""

    def build() -> tuple:
        model = load_transport(pt.get("variant", "thesis", kind=str))
        pt.done()
        for key in ("reference", "nominal", "adaptive"):
            if key in top.data:
                raise ScenarioError(f"section [{key}] does not apply to model 'transport'; use [controller]")
        ctl = Table(top.get("controller", {}, kind=dict), "controller")
        kind = ctl.get("kind", "adaptive", kind=str)
        tsh = ctl.get("tsh", True, kind=bool)
        mod = read_modification(ctl, model.plant.m)
        ctl.done()
        if kind not in CONTROLLERS:
            raise ScenarioError(f"key 'controller.kind' = {kind!r}; use one of {', '.join(CONTROLLERS)}")
        if mod.kind != "none" and kind != "adaptive":
            raise ScenarioError(f"key 'controller.modification' applies to kind = 'adaptive', not {kind!r}")
        loop = adaptive_loop(model, tsh=tsh, modification=mod) if kind == "adaptive" else CONTROLLERS[kind](model)
        return model, loop, nominal_loop(model)

    path = read_input_path(pt)
    model, loop, nominal = built_once(top, pt, ("reference", "nominal", "adaptive", "controller"), build)
    command = command_table(top, loop)

    def failure(t: Table, time: float, earlier: tuple[ParameterChange, ...]) -> ParameterChange:
        A = t.array("A")
        failures = [read_actuator_failure(t, model)] if "actuator" in t.data else []
        return failure_event(model, time, *failures, A=A, after=earlier[-1] if earlier else None)

    failures = read_failures(top, model.plant, failure, depends=(model,))
    return finish(top, name, description, loop, nominal, command, failures, input_path=path)
