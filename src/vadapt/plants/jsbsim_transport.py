"""Chapter 5's transport model made from a JSBSim aircraft's identified model (the B747, 10 effectors).

:func:`identified_transport` turns the 5-state model ``(alpha, q, beta, p, r)`` that
:class:`~vadapt.plants.jsbsim_effectors.JSBSimEffectorPlant` identifies at trim into a
:class:`~vadapt.plants.transport_aircraft.TransportModel`, so that the loops of
:mod:`vadapt.scenario.transport` (``nominal_loop``, ``adaptive_loop``, ``fixed_allocation_loop``) are
built from it exactly as from Appendix A's data:

- ``A_p``, ``B_p``: the identified ``five_state`` model (``phi`` left out, as the thesis's 5-state model);
  inputs ``t1..t4 e1 e2 a1 a2 r1 r2``, perturbations from trim;
- ``B_a``: Appendix A's (``T`` all throttles, ``E`` both elevator halves, ``A = -a1 + a2``, ``R`` both
  rudder halves);
- the reference model the way Appendix A's is made (section 5.4, "chosen so as to decouple the
  aircraft roll and yaw desired dynamics"): ``A_m`` is ``A_p`` with the roll-rate row ``-p`` and the
  yaw-rate row ``-r`` (Appendix A's rows 4 and 5, ERRATA 14); ``B_m`` holds the columns of
  ``B_p B_a``, ``T`` and ``E`` in the alpha and q rows, ``A`` in the p row and ``R`` in the r row only
  (as Appendix A's ``B_m``);
- limits: each effector's travel from trim on the aircraft (throttle 0-1, elevator -0.35..0.175 rad,
  ailerons and rudders +-0.35 rad, absolute);
- ``Gamma_i``, ``Q``, ``lambda_hat0``: Appendix A's, unchanged (the B747's surfaces are less effective
  than the transport's, by 2.4x (ailerons) to 5.7x (elevator) in ``B_p``, so its adaptation is slower
  for the same rates; rates matched per actuator to the transport's ``b_i^T P b_i Gamma_ii`` were
  tried and left the throttles saturated for most of the rudder-jam manoeuvre).
"""

from __future__ import annotations

import numpy as np

from vadapt.control.saturation import saturation
from vadapt.errors import ModelError
from vadapt.models.plant import ReferenceModel, linear_plant
from vadapt.plants.failures import ActuatorFailure, lock, lock_at_fraction, partial_loss
from vadapt.plants.jsbsim_effectors import EffectorFailure, JSBSimEffectorPlant
from vadapt.plants.transport_aircraft import TransportModel, load_transport

COMMANDS = ("T", "E", "A", "R")
#: The rows of B_p B_a each pilot input keeps in B_m (Appendix A): T, E longitudinal, A roll, R yaw.
_B_M_ROWS = {"T": (0, 1), "E": (0, 1), "A": (3,), "R": (4,)}


def identified_transport(plant: JSBSimEffectorPlant) -> TransportModel:
    """Chapter 5's model of a trimmed :class:`JSBSimEffectorPlant` (module docstring).

    Parameters
    ----------
    plant : JSBSimEffectorPlant
        Trimmed (its :attr:`~JSBSimEffectorPlant.effector_model` and trim positions are used).

    Returns
    -------
    TransportModel
        ``variant`` names the aircraft; ``fixes`` is empty.
    """
    appendix = load_transport("corrected")
    if plant.input_names != appendix.actuator_names:
        raise ModelError(f"{plant.aircraft}'s effectors {plant.input_names} are not chapter 5's "
                         f"{appendix.actuator_names}")  # fmt: skip
    A, B = plant.effector_model.five_state
    states = plant.effector_model.state_names[:5]
    units = plant.effector_model.state_units[:5]
    B_a = appendix.B_a
    A_m = A.copy()
    A_m[3], A_m[4] = 0.0, 0.0
    A_m[3, 3], A_m[4, 4] = -1.0, -1.0
    B_v = B @ B_a
    B_m = np.zeros_like(B_v)
    for j, name in enumerate(COMMANDS):
        rows = list(_B_M_ROWS[name])
        B_m[rows, j] = B_v[rows, j]
    p = linear_plant(A, B, n_commands=len(COMMANDS), state_names=states, input_names=plant.input_names,
                     state_units=units, input_units=plant.effector_model.input_units)  # fmt: skip
    reference = ReferenceModel(A_m, B_m, COMMANDS, appendix.reference.command_units)
    travel = np.array([[e.lower, e.upper] for e in plant.effectors]) - plant.trim_positions[:, None]
    return TransportModel(
        variant=f"{plant.aircraft} (JSBSim, identified at Mach {plant.trim_point.mach:g}, "
        f"{plant.trim_point.altitude_m:g} m)",
        plant=p,
        reference=reference,
        limits=saturation("rectangular", p.m, u_min=travel[:, 0], u_max=travel[:, 1]),
        B_a=B_a,
        Gamma_i=appendix.Gamma_i,
        Q=appendix.Q,
        lambda_hat0=np.ones(p.m),
        engines=appendix.engines,
        units=dict(zip([*states, *plant.input_names], [*units, *plant.effector_model.input_units], strict=True)),
        fixes=(),
    )


def engine_out_position(plant: JSBSimEffectorPlant, engine: str, h: float = 0.01) -> float:
    """The throttle change (from trim) whose thrust change in the linear model is the engine's whole
    trim thrust: ``-T_trim / (dT/dthrottle)``, the slope by central differences at trim.

    The B747's thrust goes as throttle squared, so a lock at ``-throttle_trim`` (what an engine out
    is on Appendix A's linear model) overstates the lost thrust of the linear model by about 1.7x.
    The aircraft must be at trim (``restore_trim`` after a flight); it is left there.
    """
    i = plant.input_names.index(engine)
    thrust0 = plant.thrust_n()[i]
    slope = []
    for sign in (1.0, -1.0):
        u = np.zeros(len(plant.input_names))
        u[i] = sign * h
        plant.set_inputs(u)
        plant.fdm.run_ic()
        slope.append(plant.thrust_n()[i])
    plant.set_inputs(np.zeros(len(plant.input_names)))
    plant.fdm.run_ic()
    slope = (slope[0] - slope[1]) / (2 * h)
    if not (np.isfinite(slope) and slope > 0 and thrust0 > 0):
        raise ModelError(f"{engine} gives no thrust or no thrust slope now ({thrust0:g} N, {slope:g} N per unit "
                         "throttle): the aircraft must be at trim with the engine running")  # fmt: skip
    return float(-thrust0 / slope)


def linear_failure(model: TransportModel, plant: JSBSimEffectorPlant, failure: EffectorFailure) -> ActuatorFailure:
    """``failure`` of the aircraft in the words of (5.1) on its identified ``model``.

    A lock or hardover holds the same position from trim (fractions of the same travel); an engine
    out is a lock at :func:`engine_out_position`; an effectiveness loss scales the column; a float
    trails at 0 rad (the aircraft's surfaces have no hinge moments), a lock at minus the trim
    deflection. The failure is checked against the aircraft first (``FailureError``).
    """
    plant.failure_properties(failure)
    a = failure.actuator
    if failure.kind == "engine_out":
        return lock(model, a, engine_out_position(plant, a))
    if failure.kind == "effectiveness":
        return partial_loss(model, a, float(failure.effectiveness))
    if failure.kind == "float":
        return lock(model, a, -float(plant.trim_positions[plant.input_names.index(a)]))
    if failure.position is not None:
        return lock(model, a, float(failure.position))
    return lock_at_fraction(model, a, float(1.0 if failure.fraction is None else failure.fraction))
