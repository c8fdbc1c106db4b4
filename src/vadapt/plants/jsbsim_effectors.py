"""A JSBSim aircraft with every effector driven separately and physically failable (thesis ch. 5).

:class:`JSBSimEffectorPlant` is a :class:`~vadapt.plants.jsbsim_plant.JSBSimPlant` (the elevator
channel of (3.1), its aerodynamic uncertainties and its 4-state linearisation all still work) whose
generated definition also drives each of chapter 5's ten effectors separately, so that each can be
locked, run hard over, left floating, weakened, or (an engine) lost. Nothing of JSBSim's is copied:
the definition is generated at run time in a temporary directory from the installed aircraft file.

**Effectors** (named as the transport's, in its order ``t1..t4 e1 e2 a1 a2 r1 r2``; B747 values):

- ``t1..t4``: the engines, left to right by their thrusters' lateral position (B747: left outboard,
  left inboard, right inboard, right outboard = JSBSim's ``engine[0..3]``), input in throttle units
  (0-1), travel ``[0, 1]``.
- ``e1``, ``e2``: the left and right elevator halves (rad, travel ``[-0.35, 0.175]``, positive
  trailing edge down). The B747 has one elevator; its aerodynamics read ``fcs/elevator-pos-rad``
  (``CLde``, ``Cmde``) and ``fcs/mag-elevator-pos-rad`` (``CDde``). The generated definition writes
  ``fcs/elevator-pos-rad = 0.5 (k1 e1 + k2 e2)`` and makes ``CDde`` read
  ``0.5 (|k1 e1| + |k2 e2|)`` (``k`` the halves' effectiveness, 1 when healthy), so two healthy halves
  at the same deflection are the original elevator exactly and each half carries half of its effect.
- ``a1``, ``a2``: the left and right ailerons (rad, +-0.35, each positive trailing edge down, as the
  transport's; a roll command moves them oppositely, ``a2 = -a1``). The B747's aerodynamics read only
  ``fcs/left-aileron-pos-rad`` (``Clda``; ``Cnda = 0``) and never the right aileron, so the two are
  modelled as each giving half of the rolling moment: the definition writes
  ``fcs/left-aileron-pos-rad = 0.5 (k1 a1 - k2 a2)`` (and the unread ``fcs/right-aileron-pos-rad``
  its negative). Healthy ailerons give the original moment exactly; one locked aileron halves the
  roll authority and adds the rolling moment of its offset. Neither aileron makes lift, drag or yaw
  (the B747 file models none).
- ``r1``, ``r2``: the lower and upper rudder halves (rad, +-0.35): ``fcs/rudder-pos-rad =
  0.5 (k1 r1 + k2 r2)`` (``Cldr``, ``Cndr``; this rudder makes no side force).

Each effector is ``summer(command, input) -> actuator clipped to travel -> switch`` where
``command`` is the aircraft's own flight-control output (its trim and pilot commands, shared by
both halves; for an engine ``fcs/throttle-cmd-norm[i]``), ``input`` the controller's perturbation
(:meth:`JSBSimEffectorPlant.set_inputs`), and the switch outputs ``fault/<s>-jam-rad`` (engines:
``fault/<s>-jam-norm``) instead of the actuator while ``fault/<s>-jam`` is 1. The surfaces have
no actuator dynamics (the B747 file has none). The elevator's command is the (3.1) channel of
:mod:`~vadapt.plants.jsbsim_plant` (so its ``lambda_delta``, ``d_trm`` act on both halves, and its
output is clipped to travel by the halves' actuators).

**Failures** (:class:`EffectorFailure`; ``position`` is from trim, ``fraction`` of the travel from
trim, as on the transport): ``lock`` at a position or fraction (the switch jam); ``hardover``, a lock
at a stop (``fraction = +1``, the default, or ``-1``; JSBSim's actuator ``fail_hardover`` is not
latched, it follows the command's sign every frame, so it is not used); ``float``, a surface disconnected from its
actuator: the definition has no hinge moments, so a floating surface trails streamlined at 0 rad and
has no effect (unlike the linear transport's float, which trails at trim); ``effectiveness``, the gain
``k`` in ``[0, 1]`` on the surface's aerodynamic effect, trim deflection included; ``engine_out``,
``propulsion/engine[i]/seized = 1`` (thrust 0 within a step). An engine takes ``engine_out``,
``lock`` and ``hardover`` (a stuck or runaway throttle); a surface every kind but ``engine_out``.
Any number are scheduled at given times (:meth:`JSBSimEffectorPlant.schedule_effector_failure`)
and combine with the (3.1) uncertainties of :meth:`~vadapt.plants.jsbsim_plant.JSBSimPlant.schedule_failure`.

**The built-in yaw damper** (B747: 0.70 rad of rudder per rad/s of yaw rate, clipped at +-0.07 rad)
is gated by ``vadapt/yaw-damper`` (1 = on, 0 = off; off by default: chapter 5's plant is the bare
airframe).

**Identification** (:meth:`JSBSimEffectorPlant.identify`): central differences at trim, as
:meth:`~vadapt.plants.jsbsim_plant.JSBSimPlant.linearise`, of the lateral-directional and
short-period model with every effector as input, ``x = [alpha, q, beta, p, r, phi]`` (perturbations
from trim; rad, rad/s). The thesis's 5-state model (alpha, q, beta, p, r) is
:attr:`EffectorModel.five_state`; phi is kept as a sixth state because sideslip is driven by gravity
through the bank angle (``beta_dot`` has ``g cos(theta) / V phi``, 0.096 phi on the B747), which the
5-state model leaves out.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import jsbsim
import numpy as np
from numpy.typing import ArrayLike

from vadapt.errors import FailureError
from vadapt.models.validation import Array, as_vector
from vadapt.plants.failures import FailureKind, check_failure_values
from vadapt.plants.jsbsim_plant import FT, JSBSimModelError, JSBSimPlant, TrimError, TrimPoint

STATES = ("alpha", "q", "beta", "p", "r", "phi")
STATE_UNITS = ("rad", "rad/s", "rad", "rad/s", "rad/s", "rad")
SURFACE_KINDS = ("lock", "hardover", "float", "effectiveness")
ENGINE_KINDS = ("engine_out", "lock", "hardover")

# The aircraft's single surfaces and what the definition makes of them: halves, the property the
# aircraft's own flight control wrote (rerouted), and the sign of each half in the effective deflection.
_SPLIT = (  # surface, the property the aero reads, where the travel is, halves (name, description, sign, source)
    ("elevator", "fcs/elevator-pos-rad", "vadapt/elevator-fcs-rad",
     (("e1", "left elevator half", 1.0, "fcs/elevator-pos-rad"),
      ("e2", "right elevator half", 1.0, "fcs/elevator-pos-rad"))),
    ("aileron", "fcs/left-aileron-pos-rad", "fcs/left-aileron-pos-rad",
     (("a1", "left aileron", 1.0, "fcs/left-aileron-pos-rad"),
      ("a2", "right aileron", -1.0, "fcs/right-aileron-pos-rad"))),
    ("rudder", "fcs/rudder-pos-rad", "fcs/rudder-pos-rad",
     (("r1", "lower rudder half", 1.0, "fcs/rudder-pos-rad"), ("r2", "upper rudder half", 1.0, "fcs/rudder-pos-rad"))),
)  # fmt: skip
_READ = {"fcs/elevator-pos-rad", "fcs/mag-elevator-pos-rad", "fcs/left-aileron-pos-rad", "fcs/rudder-pos-rad"}
_YAW_DAMPER = "fcs/yaw-damper-final"
_STATE_PROPERTIES = ("aero/alpha-rad", "velocities/q-rad_sec", "aero/beta-rad", "velocities/p-rad_sec",
                     "velocities/r-rad_sec", "attitude/phi-rad")  # fmt: skip
_COMMANDS = {"ThtlCmd": "fcs/throttle-cmd-norm", "DaCmd": "fcs/aileron-cmd-norm",
             "DeCmd": "fcs/elevator-cmd-norm", "DrCmd": "fcs/rudder-cmd-norm"}  # fmt: skip


@dataclass(frozen=True)
class Effector:
    """One driven effector of the generated definition (module docstring).

    ``lower``, ``upper``: travel, absolute (rad, or throttle 0-1); ``input``: property of the
    controller's perturbation; ``position``: property of its position after failures; ``jam``,
    ``jam_position``: the switch and where it holds; ``effectiveness``: property of the gain on a
    surface's effect (``None`` for an engine); ``engine``: JSBSim's engine index (``None`` for a surface).
    """

    name: str
    description: str
    unit: str
    lower: float
    upper: float
    input: str
    position: str
    jam: str
    jam_position: str
    effectiveness: str | None = None
    engine: int | None = None

    @property
    def kinds(self) -> tuple[str, ...]:
        """The failure kinds this effector can take."""
        return SURFACE_KINDS if self.engine is None else ENGINE_KINDS


@dataclass(frozen=True)
class EffectorFailure:
    """A physical failure of one effector (module docstring): the keys of a scenario's ``[[failures]]``.

    ``position``: lock position, a variation from trim (rad, or throttle units); ``fraction``: of the
    travel from trim, -1 = lower stop, 0 = trim, +1 = upper stop; ``effectiveness``: in ``[0, 1]``.
    """

    actuator: str
    kind: FailureKind
    position: float | None = None
    fraction: float | None = None
    effectiveness: float | None = None

    def __str__(self) -> str:
        value = next((f"{k} {v:+.4g}" for k, v in (("position", self.position), ("fraction", self.fraction),
                      ("effectiveness", self.effectiveness)) if v is not None), "")  # fmt: skip
        return f"{self.actuator} {self.kind}" + (f" ({value})" if value else "")


@dataclass(frozen=True)
class EffectorModel:
    """``x_dot = A x + B u`` at trim: ``x = [alpha, q, beta, p, r, phi]`` from trim, ``u`` the inputs.

    ``input_names`` (``t1..t4 e1 e2 a1 a2 r1 r2``) with ``input_units`` (throttle or rad).
    """

    A: Array
    B: Array
    input_names: tuple[str, ...]
    input_units: tuple[str, ...]
    state_names: tuple[str, ...] = STATES
    state_units: tuple[str, ...] = STATE_UNITS

    @property
    def five_state(self) -> tuple[Array, Array]:
        """``(A, B)`` of the thesis's 5-state model ``(alpha, q, beta, p, r)`` (chapter 5): phi left out."""
        return self.A[:5, :5].copy(), self.B[:5].copy()


def _writer(top: ET.Element, prop: str) -> tuple[ET.Element, ET.Element, ET.Element]:
    """``(channel, component, output element)`` of the flight-control component writing ``prop``."""
    for channel in top.iter("channel"):
        for component in channel:
            for out in component.findall("output"):
                if (out.text or "").strip() == prop:
                    return channel, component, out
    raise JSBSimModelError(f"no flight-control component of this aircraft writes {prop}, so its effectors "
                           "cannot be split and failed; use an aircraft laid out like JSBSim's B747")  # fmt: skip


def _travel(component: ET.Element, prop: str) -> tuple[float, float]:
    rng = component.find("range")
    if component.tag != "aerosurface_scale" or rng is None:
        raise JSBSimModelError(f"the component writing {prop} has no surface range to take the travel from")
    return float(rng.findtext("min")), float(rng.findtext("max"))


def _prop(name: str) -> str:
    return f"<property>{name}</property>"


def _chain(e: Effector, command: str, output: str) -> str:
    """summer(command, input) -> actuator clipped to travel -> jam switch, writing ``output``."""
    n = e.name
    return f"""<summer name="vadapt {n} command">
    <input>{command}</input><input>{e.input}</input><output>vadapt/{n}-command</output>
  </summer>
  <actuator name="vadapt {n} actuator">
    <input>vadapt/{n}-command</input>
    <clipto><min>{e.lower!r}</min><max>{e.upper!r}</max></clipto>
    <output>vadapt/{n}-actuator</output>
  </actuator>
  <switch name="vadapt {n} jam">
    <default value="vadapt/{n}-actuator"/>
    <test value="{e.jam_position}">{e.jam} GE 0.5</test>
    <output>{output}</output>
  </switch>"""


def _weighted(e: Effector, sign: float) -> str:
    term = f"<product>{_prop(e.effectiveness)}{_prop(e.position)}</product>"
    return term if sign > 0 else f"<product><value>-1</value>{term}</product>"


def _function(name: str, body: str, output: str) -> str:
    return (f'<fcs_function name="{name}"><function><product><value>0.5</value>{body}</product></function>'
            f"<output>{output}</output></fcs_function>")  # fmt: skip


def _insert_after(channel: ET.Element, component: ET.Element, xml: str) -> None:
    at = list(channel).index(component) + 1
    for k, element in enumerate(ET.fromstring(f"<root>{xml}</root>")):
        channel.insert(at + k, element)


def _split_surface(
    top: ET.Element, surface: str, effective: str, travel_from: str, halves: tuple[tuple[str, str, float, str], ...]
) -> list[Effector]:
    """Reroute the aircraft's ``surface`` outputs, add each half's chain and write ``effective``."""
    lo, hi = _travel(_writer(top, travel_from)[1], travel_from)
    commands, placed = {}, []
    for source in dict.fromkeys(h[3] for h in halves):
        channel, component, out = _writer(top, source)
        out.text = commands[source] = source.replace("fcs/", "vadapt/").replace("-pos-rad", "-channel-rad")
        placed.append((list(channel).index(component), channel, component))
    if len({id(c) for _, c, _ in placed}) > 1:
        raise JSBSimModelError(f"this aircraft computes its {surface} outputs in different FCS channels")
    _, channel, last = max(placed, key=lambda item: item[0])
    effectors, xml, terms, drag = [], "", "", ""
    for name, description, sign, source in halves:
        e = Effector(name, description, "rad", lo, hi, f"vadapt/{name}-input-rad", f"vadapt/{name}-pos-rad",
                     f"fault/{name}-jam", f"fault/{name}-jam-rad", f"fault/{name}-effectiveness")  # fmt: skip
        effectors.append(e)
        xml += _chain(e, commands[source], e.position)
        terms += _weighted(e, sign)
        drag += f"<abs>{_weighted(e, 1.0)}</abs>"
    xml += _function(f"vadapt {surface} effective", f"<sum>{terms}</sum>", effective)
    if surface == "elevator":
        xml += _function("vadapt elevator drag", f"<sum>{drag}</sum>", "vadapt/elevator-drag-rad")
    if surface == "aileron":
        xml += _function("vadapt right aileron", f"<product><value>-1</value><sum>{terms}</sum></product>",
                         "fcs/right-aileron-pos-rad")  # fmt: skip
    _insert_after(channel, last, xml)
    return effectors


def _gate_yaw_damper(fcs: ET.Element) -> bool:
    """Multiply the yaw damper's output by ``vadapt/yaw-damper``; ``False`` if the aircraft has none."""
    for channel in fcs.iter("channel"):
        for k, component in enumerate(list(channel)):
            for inp in component.findall("input"):
                if (inp.text or "").strip() == _YAW_DAMPER:
                    inp.text = "vadapt/yaw-damper-gated"
                    channel.insert(k, ET.fromstring(
                        f'<fcs_function name="vadapt yaw damper gate"><function><product>{_prop(_YAW_DAMPER)}'
                        f"{_prop('vadapt/yaw-damper')}</product></function>"
                        "<output>vadapt/yaw-damper-gated</output></fcs_function>"))  # fmt: skip
                    return True
    return False


def _engines(top: ET.Element) -> list[Effector]:
    """One throttle chain per engine, named ``t1..tN`` left to right by the thrusters' lateral position."""
    propulsion = top.find("propulsion")
    engines = [] if propulsion is None else propulsion.findall("engine")
    if not engines:
        raise JSBSimModelError("this aircraft has no engines in its main file to drive and fail")
    y_m = []
    for engine in engines:
        loc = engine.find("thruster/location")
        scale = {"IN": 0.0254, "FT": FT, "M": 1.0}[(loc.get("unit", "IN") if loc is not None else "IN").upper()]
        y_m.append(float(engine.findtext("thruster/location/y") or 0.0) * scale)
    effectors, xml = [], ""
    for k, i in enumerate(sorted(range(len(engines)), key=lambda i: y_m[i])):
        name = f"t{k + 1}"
        e = Effector(name, f"engine[{i}], thrust line at y = {y_m[i]:+.1f} m", "throttle", 0.0, 1.0,
                     f"vadapt/{name}-input-norm", f"fcs/throttle-pos-norm[{i}]", f"fault/{name}-jam",
                     f"fault/{name}-jam-norm", engine=i)  # fmt: skip
        effectors.append(e)
        xml += _chain(e, f"fcs/throttle-cmd-norm[{i}]", e.position)
    list(top.find("flight_control").iter("channel"))[-1].extend(ET.fromstring(f"<root>{xml}</root>"))
    return effectors


class JSBSimEffectorPlant(JSBSimPlant):
    """A JSBSim aircraft with its ten effectors driven and failed one by one (module docstring).

    Typical use: ``plant = JSBSimEffectorPlant("B747"); plant.trim(0.3, 1000.0)`` (trims, then
    identifies :attr:`effector_model`), ``plant.schedule_effector_failure(EffectorFailure("e1",
    "lock", fraction=-0.2), 6.0)``, then per ``dt``: ``plant.set_inputs(u); plant.step()``.
    """

    def __init__(self, aircraft: str = "B747", *, dt: float = 1.0 / 120.0, root_dir: str | None = None,
                 yaw_damper: bool = False) -> None:  # fmt: skip
        self._effectors: tuple[Effector, ...] = ()
        self._has_yaw_damper = False
        super().__init__(aircraft, dt=dt, root_dir=root_dir)
        pm = self.fdm.get_property_manager()
        self._input_nodes = [pm.get_node(e.input, False) for e in self._effectors]
        self._position_nodes = [pm.get_node(e.position, False) for e in self._effectors]
        self._state_nodes = [pm.get_node(p, False) for p in _STATE_PROPERTIES]
        self.yaw_damper = yaw_damper
        self._scheduled: list[tuple[float, EffectorFailure]] = []
        self._trim_positions: Array | None = None
        self._trim_state: Array | None = None
        self._model: EffectorModel | None = None

    # --- the generated definition ------------------------------------------------------------------
    def _extend_definition(self, top: ET.Element) -> None:
        """Split, route and gate the effectors (module docstring) in the generated definition."""
        fcs, aero = top.find("flight_control"), top.find("aerodynamics")
        if aero is None:
            raise JSBSimModelError("this aircraft's main file has no <aerodynamics> to split the surfaces in")
        read = {(p.text or "").strip() for p in aero.iter("property")}
        unknown = {p for p in read if p.startswith(("fcs/elevator", "fcs/mag-elevator", "fcs/left-aileron",
                   "fcs/right-aileron", "fcs/rudder", "fcs/mag-rudder"))} - _READ  # fmt: skip
        if unknown:
            raise JSBSimModelError(f"this aircraft's aerodynamics read {', '.join(sorted(unknown))}, which the split "
                                   "effectors do not write; use an aircraft laid out like JSBSim's B747")  # fmt: skip
        surfaces = [e for split in _SPLIT for e in _split_surface(top, *split)]
        for p in aero.iter("property"):
            if (p.text or "").strip() == "fcs/mag-elevator-pos-rad":
                p.text = "vadapt/elevator-drag-rad"
        self._has_yaw_damper = _gate_yaw_damper(fcs)
        engines = _engines(top)
        declared = [("vadapt/yaw-damper", 0.0)]
        for e in engines + surfaces:
            declared += [(e.input, 0.0), (e.jam, 0.0), (e.jam_position, 0.0)]
            declared += [] if e.effectiveness is None else [(e.effectiveness, 1.0)]
        for k, (name, value) in enumerate(declared):
            element = ET.Element("property", value=repr(value))
            element.text = name
            fcs.insert(k, element)
        self._effectors = tuple(engines + surfaces)

    # --- effectors -------------------------------------------------------------------------------
    @property
    def effectors(self) -> tuple[Effector, ...]:
        """The driven effectors, ``t1..tN e1 e2 a1 a2 r1 r2``."""
        return self._effectors

    @property
    def input_names(self) -> tuple[str, ...]:
        """Names of the inputs of :meth:`set_inputs` and of :attr:`effector_model`."""
        return tuple(e.name for e in self._effectors)

    def effector(self, name: str) -> Effector:
        """The effector ``name``; :class:`~vadapt.errors.FailureError` naming the others if unknown."""
        for e in self._effectors:
            if e.name == name:
                return e
        raise FailureError(f"{self.aircraft} has no actuator {name!r}; its actuators are {', '.join(self.input_names)}")

    @property
    def yaw_damper(self) -> bool:
        """Whether the aircraft's built-in yaw damper acts (``vadapt/yaw-damper``)."""
        return bool(self.fdm["vadapt/yaw-damper"] >= 0.5)

    @yaw_damper.setter
    def yaw_damper(self, on: bool) -> None:
        if on and not self._has_yaw_damper:
            raise JSBSimModelError(f"{self.aircraft} has no yaw damper ({_YAW_DAMPER}) to switch on")
        self.fdm["vadapt/yaw-damper"] = 1.0 if on else 0.0

    def set_inputs(self, u: ArrayLike) -> None:
        """Hold the effector perturbations ``u`` (from trim; order :attr:`input_names`) from now on."""
        for node, value in zip(self._input_nodes, as_vector("effector inputs", u, len(self._effectors)), strict=True):
            node.set_double_value(float(value))

    def positions(self) -> Array:
        """Effector positions after failures, absolute (rad; throttle 0-1), order :attr:`input_names`."""
        return np.array([node.get_double_value() for node in self._position_nodes])

    def thrust_n(self) -> Array:
        """Thrust of each engine (N), order ``t1..tN``."""
        return np.array([self.fdm[f"propulsion/engine[{e.engine}]/thrust-lbs"] * 4.4482216152605
                         for e in self._effectors if e.engine is not None])  # fmt: skip

    def model_state(self) -> Array:
        """``[alpha, q, beta, p, r, phi]`` from trim (rad, rad/s): the state of :attr:`effector_model`."""
        return np.array([node.get_double_value() for node in self._state_nodes]) - self._trimmed_state()

    # --- trim ----------------------------------------------------------------------------------------
    def trim(self, mach: float = 0.3, altitude_m: float = 1000.0, flaps: float = 0.0) -> TrimPoint:
        """Trim (:meth:`JSBSimPlant.trim`), then identify :attr:`effector_model` (yaw damper as set)."""
        self.set_inputs(np.zeros(len(self._effectors)))
        trim = super().trim(mach, altitude_m, flaps)
        self._trim_positions = self.positions()
        self._trim_state = np.array([node.get_double_value() for node in self._state_nodes])
        self._trim_state[[1, 3, 4, 5]] = 0.0
        self._model = self.identify()
        return trim

    def restore_trim(self) -> None:
        """:meth:`JSBSimPlant.restore_trim`, with no effector failure scheduled."""
        super().restore_trim()
        self._scheduled = []

    def _trimmed_state(self) -> Array:
        if self._trim_state is None:
            raise TrimError("the aircraft is not trimmed; call trim(mach, altitude_m) first")
        return self._trim_state

    @property
    def trim_positions(self) -> Array:
        """Effector positions at trim, absolute (rad; throttle 0-1), order :attr:`input_names`."""
        self._trimmed_state()
        return self._trim_positions.copy()

    @property
    def effector_model(self) -> EffectorModel:
        """The model identified at trim by :meth:`trim`."""
        if self._model is None:
            raise TrimError("the aircraft is not trimmed; call trim(mach, altitude_m) first")
        return self._model

    # --- failures --------------------------------------------------------------------------------------
    def failure_properties(self, failure: EffectorFailure) -> dict[str, float]:
        """The JSBSim properties (and values) that inject ``failure``; checks it against this aircraft.

        Raises :class:`~vadapt.errors.FailureError` for an unknown actuator, a kind it cannot take,
        a value it does not take, a position outside its travel, an effectiveness outside ``[0, 1]``;
        :class:`~vadapt.errors.TrimError` before :meth:`trim` (positions are from trim).
        """
        e = self.effector(failure.actuator)
        given = {k for k in ("position", "fraction", "effectiveness") if getattr(failure, k) is not None}
        check_failure_values(e.name, failure.kind, given)
        if failure.kind not in e.kinds:
            what = "an engine" if e.engine is not None else "a surface"
            raise FailureError(f"{e.name} is {what} ({e.description}) and cannot take kind {failure.kind!r}; "
                               f"it takes {', '.join(e.kinds)}")  # fmt: skip
        if failure.kind == "engine_out":
            return {f"propulsion/engine[{e.engine}]/seized": 1.0}
        if failure.kind == "effectiveness":
            k = float(failure.effectiveness)
            if not 0.0 <= k <= 1.0:
                raise FailureError(f"effectiveness {k:g} of {e.name} must be in [0, 1] (1 = healthy, 0 = no effect)")
            return {e.effectiveness: k}
        if failure.kind == "float":
            return {e.jam: 1.0, e.jam_position: 0.0}
        trim = float(self.trim_positions[self.input_names.index(e.name)])
        lower, upper = e.lower - trim, e.upper - trim
        fraction = failure.fraction
        if failure.kind == "hardover":
            fraction = 1.0 if fraction is None else fraction
            if fraction not in (-1.0, 1.0):
                raise FailureError(f"a hardover of {e.name} locks it at a stop: fraction = -1 (lower) or +1 (upper, "
                                   f"the default), got {fraction:g}")  # fmt: skip
        if failure.position is not None:
            position = float(failure.position)
            if not lower - 1e-12 <= position <= upper + 1e-12:
                raise FailureError(
                    f"{e.name} cannot lock at {position:+g} {e.unit} from trim: its travel is [{lower:+.4g}, "
                    f"{upper:+.4g}] {e.unit} from trim ([{e.lower:g}, {e.upper:g}] absolute, trim {trim:+.4g})"
                )
        elif -1.0 <= fraction <= 1.0:
            position = fraction * (upper if fraction >= 0 else -lower)
        else:
            raise FailureError(f"fraction of travel {fraction:g} for {e.name} is outside [-1, 1] "
                               "(-1 = lower stop, 0 = trim, +1 = upper stop)")  # fmt: skip
        return {e.jam: 1.0, e.jam_position: trim + position}

    def apply_effector_failure(self, failure: EffectorFailure) -> None:
        """Inject ``failure`` now (it stays until the plant is rebuilt)."""
        for prop, value in self.failure_properties(failure).items():
            self.fdm[prop] = value

    def schedule_effector_failure(self, failure: EffectorFailure, time: float) -> None:
        """Inject ``failure`` at ``time`` (s), during :meth:`step`; checked now (:meth:`failure_properties`)."""
        if not np.isfinite(time) or time < 0:
            raise FailureError(f"failure time {time} must be a finite time >= 0 s")
        self.failure_properties(failure)
        self._scheduled.append((float(time), failure))
        self._scheduled.sort(key=lambda item: item[0])

    def step(self, delta: float = 0.0) -> None:
        """One ``dt`` with the inputs of :meth:`set_inputs` (and the (3.1) elevator perturbation ``delta``).

        Failures scheduled at or before the step's start take effect at its start.
        """
        while self._scheduled and self.time >= self._scheduled[0][0] - 1e-9:
            self.apply_effector_failure(self._scheduled.pop(0)[1])
        super().step(delta)

    # --- identification ------------------------------------------------------------------------------
    def _derivative6(self, x: Array, u: Array) -> Array:
        """``x_dot`` of the 6-state model at ``x`` (from trim) and inputs ``u``, by ``run_ic``."""
        fdm, trim = self.fdm, self.trim_point
        alpha, q, beta, p, r, phi = x + self._trimmed_state()
        V = trim.airspeed_mps / FT
        fdm["ic/phi-rad"] = phi
        fdm["ic/theta-rad"] = trim.theta_rad
        fdm["ic/psi-true-rad"] = 0.0
        fdm["ic/u-fps"] = V * np.cos(alpha) * np.cos(beta)
        fdm["ic/v-fps"] = V * np.sin(beta)
        fdm["ic/w-fps"] = V * np.sin(alpha) * np.cos(beta)
        fdm["ic/p-rad_sec"], fdm["ic/q-rad_sec"], fdm["ic/r-rad_sec"] = p, q, r
        self.set_inputs(u)
        fdm.run_ic()
        vel = np.array([fdm["velocities/u-fps"], fdm["velocities/v-fps"], fdm["velocities/w-fps"]])
        acc = np.array([fdm["accelerations/udot-ft_sec2"], fdm["accelerations/vdot-ft_sec2"],
                        fdm["accelerations/wdot-ft_sec2"]])  # fmt: skip
        (uu, vv, ww), (ud, vd, wd) = vel, acc
        vt = np.linalg.norm(vel)
        vt_dot = vel @ acc / vt
        uw2 = uu * uu + ww * ww
        theta, phi_now = fdm["attitude/theta-rad"], fdm["attitude/phi-rad"]
        p_, q_, r_ = fdm["velocities/p-rad_sec"], fdm["velocities/q-rad_sec"], fdm["velocities/r-rad_sec"]
        return np.array([
            (uu * wd - ww * ud) / uw2,
            fdm["accelerations/qdot-rad_sec2"],
            (vd * vt - vv * vt_dot) / (vt * np.sqrt(uw2)),
            fdm["accelerations/pdot-rad_sec2"],
            fdm["accelerations/rdot-rad_sec2"],
            p_ + np.tan(theta) * (q_ * np.sin(phi_now) + r_ * np.cos(phi_now)),
        ])  # fmt: skip

    def identify(self, state_step: float = 1e-3, input_step: float = 1e-3) -> EffectorModel:
        """Central-difference model at trim with the channels and failures as they are now.

        ``state_step``: half-step in each state (rad, rad/s); ``input_step``: in each input (rad, or
        throttle). The yaw damper acts as set (:attr:`yaw_damper`). The aircraft is put back at the
        trimmed state, time 0, inputs zero.
        """
        n, m = len(STATES), len(self._effectors)
        A, B = np.empty((n, n)), np.empty((n, m))
        x0, u0 = np.zeros(n), np.zeros(m)
        for j in range(n):
            h = np.zeros(n)
            h[j] = state_step
            A[:, j] = (self._derivative6(h, u0) - self._derivative6(-h, u0)) / (2 * state_step)
        for j in range(m):
            h = np.zeros(m)
            h[j] = input_step
            B[:, j] = (self._derivative6(x0, h) - self._derivative6(x0, -h)) / (2 * input_step)
        self._derivative6(x0, u0)
        return EffectorModel(A, B, self.input_names, tuple(e.unit for e in self._effectors))

    def jsbsim_effector_model(self, h: float = 1e-3) -> tuple[Array, Array, Array]:
        """JSBSim's ``FGLinearization`` at the current state, in the coordinates of :meth:`identify`.

        Returns ``(A, B_cmd, S)``: ``A`` (6 x 6) and ``B_cmd`` (6 x 4), the input matrix of JSBSim's
        normalised commands ``ThtlCmd, DaCmd, DeCmd, DrCmd`` (collective throttle, aileron,
        elevator, rudder), and ``S`` (effectors x 4), the effector positions' slopes against those
        commands measured by central differences, so that ``B_cmd`` should equal ``B S``.
        """
        lin = jsbsim.FGLinearization(self.fdm)
        names = list(lin.x_names)
        idx = [names.index(s) for s in ("Alpha", "Q", "Beta", "P", "R", "Phi")]
        A = np.asarray(lin.system_matrix)[np.ix_(idx, idx)]
        cols = [list(lin.u_names).index(c) for c in _COMMANDS]
        B_cmd = np.asarray(lin.input_matrix)[np.ix_(idx, cols)]
        fdm = self.fdm
        S = np.empty((len(self._effectors), len(_COMMANDS)))
        engines = [e.engine for e in self._effectors if e.engine is not None]
        for j, prop in enumerate(_COMMANDS.values()):
            props = [f"{prop}[{i}]" for i in engines] if prop == "fcs/throttle-cmd-norm" else [prop]
            base = [fdm[q] for q in props]
            pos = []
            for sign in (1.0, -1.0):
                for q, b in zip(props, base, strict=True):
                    fdm[q] = b + sign * h
                fdm.run_ic()
                pos.append(self.positions())
            for q, b in zip(props, base, strict=True):
                fdm[q] = b
            S[:, j] = (pos[0] - pos[1]) / (2 * h)
        fdm.run_ic()
        return A, B_cmd, S
