"""A JSBSim aircraft as a vadapt plant: load quietly, trim, step, fail, linearise (thesis 3.5-3.7).

The nonlinear 6-DoF aircraft of section 3.5 is JSBSim's (default: its Boeing 747). JSBSim keeps its
own units (ft, slug, lbf); everything this module returns is SI and radians.

**Elevator channel.** The aircraft is loaded from a definition generated at run time in a
temporary directory from the installed ``<aircraft>.xml`` (deleted once JSBSim has read it; no JSBSim
file is kept or copied anywhere else). In it, the flight-control component that wrote
``fcs/elevator-pos-rad`` writes ``vadapt/elevator-fcs-rad`` instead, and two components are added::

    vadapt/elevator-command-rad = clip(vadapt/elevator-fcs-rad + vadapt/elevator-delta-rad)
    fcs/elevator-pos-rad        = lambda_delta * (vadapt/elevator-command-rad + d_trm)     (3.1)

JSBSim's trim sets the aircraft's own pitch-trim command (so ``vadapt/elevator-fcs-rad`` is the trim
elevator ``delta_trim``); :meth:`JSBSimPlant.step` sets ``vadapt/elevator-delta-rad``, the elevator
perturbation ``delta`` of (3.1)/(3.11) in rad. The clip is the surface range of the aircraft's
``aerosurface_scale`` (B747: -0.35 to 0.175 rad), none for other component types.

**Pitching-moment channel.** An ``external_reactions`` body-axis moment adds::

    M_ext = Iyy [dM_alpha (alpha - alpha_trim) + dM_q q + dM_delta (delta_e - delta_e_trim)]

with ``dM_alpha = lambda_alpha M_alpha^0 - M_alpha``, ``dM_q = lambda_q M_q^0 - M_q``,
``dM_delta = M_delta^0 - M_delta`` (``M`` identified by :meth:`JSBSimPlant.linearise`, ``M^0`` the
pitch row the plant should have: the identified one, or a given one after
:meth:`JSBSimPlant.match_pitch_row`). A failure therefore makes the pitch row of the nonlinear
aircraft ``lambda_alpha M_alpha^0, lambda_q M_q^0, lambda_delta M_delta^0`` as in (3.1).

``lambda_delta`` scales the whole elevator command, trim included. So that a failure means what it
means in the perturbation model (3.1), ``delta_e - delta_trim = lambda_delta (delta + d_trm)``, the
channel's offset is set to ``d_trm + delta_trim (1/lambda_delta - 1)``
(:meth:`JSBSimPlant.channel_offset`).

**Linearisation** (:meth:`JSBSimPlant.linearise`): central differences of JSBSim's own state
derivatives, each evaluated by ``run_ic`` at a perturbed initial condition, of the 4-state
longitudinal model ``x = [V (m/s), alpha (rad), theta (rad), q (rad/s)]`` with the elevator
perturbation as input; the short-period approximation (3.3) is its ``(alpha, q)`` block.
"""

from __future__ import annotations

import shutil
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import jsbsim
import numpy as np

from vadapt.errors import RejectedFlightError, VadaptError
from vadapt.models.validation import Array
from vadapt.plants.short_period import ShortPeriodDerivatives, ShortPeriodUncertainty

FT = 0.3048  # m per ft
ELEVATOR = "fcs/elevator-pos-rad"


class JSBSimModelError(VadaptError, ValueError):
    """An aircraft JSBSim cannot load, or whose definition has no elevator output to route."""


class TrimError(RejectedFlightError):
    """JSBSim could not trim the aircraft at the requested flight condition (or it is not trimmed yet)."""


class _QuietLogger(jsbsim.FGLogger):
    """Drops JSBSim's console output (about 15 kB per load)."""

    def set_level(self, level: jsbsim.LogLevel) -> None:
        """Start of a record: ignored."""

    def file_location(self, filename: str, line: int) -> None:
        """Source location of a record: ignored."""

    def message(self, message: str) -> None:
        """Record text: ignored."""

    def format(self, format: jsbsim.LogFormat) -> None:
        """Formatting hint: ignored."""

    def flush(self) -> None:
        """End of a record: ignored."""


_LOGGER = _QuietLogger()

_FCS_PROPERTIES = """<root>
  <property value="0">vadapt/elevator-delta-rad</property>
  <property value="1">vadapt/lambda-delta</property>
  <property value="0">vadapt/d-trm-rad</property>
</root>"""

_FCS_COMPONENTS = """<root>
  <summer name="vadapt elevator command">
    <input>vadapt/elevator-fcs-rad</input>
    <input>vadapt/elevator-delta-rad</input>
    {clip}
    <output>vadapt/elevator-command-rad</output>
  </summer>
  <fcs_function name="vadapt elevator failure">
    <function>
      <product>
        <property>vadapt/lambda-delta</property>
        <sum>
          <property>vadapt/elevator-command-rad</property>
          <property>vadapt/d-trm-rad</property>
        </sum>
      </product>
    </function>
    <output>fcs/elevator-pos-rad</output>
  </fcs_function>
</root>"""

_MOMENT = """<root>
  <property value="0">vadapt/dM-alpha</property>
  <property value="0">vadapt/dM-q</property>
  <property value="0">vadapt/dM-delta</property>
  <property value="0">vadapt/alpha-trim-rad</property>
  <property value="0">vadapt/elevator-trim-rad</property>
  <moment name="vadapt-pitch" frame="BODY">
    <function>
      <product>
        <property>inertia/iyy-slugs_ft2</property>
        <sum>
          <product>
            <property>vadapt/dM-alpha</property>
            <difference>
              <property>aero/alpha-rad</property><property>vadapt/alpha-trim-rad</property>
            </difference>
          </product>
          <product><property>vadapt/dM-q</property><property>velocities/q-rad_sec</property></product>
          <product>
            <property>vadapt/dM-delta</property>
            <difference>
              <property>fcs/elevator-pos-rad</property><property>vadapt/elevator-trim-rad</property>
            </difference>
          </product>
        </sum>
      </product>
    </function>
    <direction><x>0</x><y>1</y><z>0</z></direction>
  </moment>
</root>"""


def _writable(fdm: jsbsim.FGFDMExec) -> list[str]:
    """The writable properties of ``fdm`` outside ``ic/`` and ``simulation/`` (the state a reset clears)."""
    lines = fdm.query_property_catalog("").splitlines()
    names = [line.rsplit(" ", 1)[0] for line in lines if line.endswith("(RW)")]
    return [n for n in names if not n.startswith(("ic/", "simulation/"))]


def _elevator_component(fcs: ET.Element) -> tuple[ET.Element, ET.Element, ET.Element]:
    """``(channel, component, output element)`` of the component writing ``fcs/elevator-pos-rad``."""
    for channel in fcs.iter("channel"):
        for component in channel:
            for out in component.findall("output"):
                if (out.text or "").strip() == ELEVATOR:
                    return channel, component, out
    raise JSBSimModelError(
        f"no flight-control component of this aircraft writes {ELEVATOR} in its main file, so the "
        "elevator cannot be commanded or failed; use an aircraft whose <flight_control> sets it"
    )


def generate_definition(
    aircraft: str, root_dir: Path, out_dir: Path, extend: Callable[[ET.Element], None] | None = None
) -> None:
    """Write ``out_dir/<aircraft>/<aircraft>.xml``: the installed one with the vadapt channels above.

    ``extend``, if given, edits the definition's root element further before it is written. The
    aircraft folder's other files are linked, not copied, so that files the definition includes
    are found.
    """
    src_dir = root_dir / "aircraft" / aircraft
    src = src_dir / f"{aircraft}.xml"
    if not src.is_file():
        raise JSBSimModelError(f"JSBSim has no aircraft {aircraft!r} (looked for {src})")
    tree = ET.parse(src)
    top = tree.getroot()
    fcs = top.find("flight_control")
    if fcs is None:
        raise JSBSimModelError(f"{src} has no <flight_control> section to route the elevator through")
    channel, component, out = _elevator_component(fcs)
    out.text = "vadapt/elevator-fcs-rad"
    clip = ""
    rng = component.find("range")
    if component.tag == "aerosurface_scale" and rng is not None:
        clip = f"<clipto><min>{rng.findtext('min')}</min><max>{rng.findtext('max')}</max></clipto>"
    for k, prop in enumerate(ET.fromstring(_FCS_PROPERTIES)):
        fcs.insert(k, prop)
    at = list(channel).index(component) + 1
    for k, element in enumerate(ET.fromstring(_FCS_COMPONENTS.format(clip=clip))):
        channel.insert(at + k, element)
    reactions = top.find("external_reactions")
    if reactions is None:
        reactions = ET.SubElement(top, "external_reactions")
    reactions.extend(ET.fromstring(_MOMENT))
    if extend is not None:
        extend(top)
    dst_dir = out_dir / aircraft
    dst_dir.mkdir(parents=True)
    for item in src_dir.iterdir():
        if item.name != src.name:
            (dst_dir / item.name).symlink_to(item)
    tree.write(dst_dir / src.name)


@dataclass(frozen=True)
class TrimPoint:
    """A trimmed flight condition (SI units, radians)."""

    mach: float
    altitude_m: float
    flaps: float
    alpha_rad: float
    theta_rad: float
    elevator_rad: float
    throttle: float
    airspeed_mps: float


@dataclass(frozen=True)
class Linearisation:
    """Longitudinal linear model at trim: ``x_dot = A x + B delta`` (3.1)-(3.3), section 3.5.

    ``x = [V (m/s), alpha (rad), theta (rad), q (rad/s)]``, ``delta`` the elevator perturbation (rad).
    """

    A: Array
    B: Array
    short_period: ShortPeriodDerivatives


class JSBSimPlant:
    """One JSBSim aircraft, stepped from Python with an elevator perturbation command (rad).

    Typical use: ``plant = JSBSimPlant("B747"); plant.trim(0.3, 1000.0)`` (trims and identifies
    :attr:`identified`), ``plant.schedule_failure(unc, 7.0)``, then ``plant.step(delta)`` per ``dt``.
    Each instance is independent; JSBSim is not thread-safe, so run parallel simulations in processes.
    """

    def __init__(self, aircraft: str = "B747", *, dt: float = 1.0 / 120.0, root_dir: str | None = None) -> None:
        root = Path(root_dir or jsbsim.get_default_root_dir())
        jsbsim.set_logger(_LOGGER)
        tmp = Path(tempfile.mkdtemp(prefix="vadapt-jsbsim-"))
        try:
            generate_definition(aircraft, root, tmp, self._extend_definition)
            self.fdm = jsbsim.FGFDMExec(str(root))
            self.fdm.set_aircraft_path(str(tmp))
            if not self.fdm.load_model(aircraft):
                raise JSBSimModelError(f"JSBSim could not load aircraft {aircraft!r}")
        finally:
            shutil.rmtree(tmp)
        self.aircraft = aircraft
        self.dt = float(dt)
        self.fdm.set_dt(self.dt)
        self._trim: TrimPoint | None = None
        self._identified: Linearisation | None = None
        self._pitch_row: ShortPeriodDerivatives | None = None
        self._failure: tuple[float, ShortPeriodUncertainty] | None = None
        self._saved: dict[str, float] = {}

    def _extend_definition(self, top: ET.Element) -> None:
        """Further edits of the generated definition (none here; see :mod:`vadapt.plants.jsbsim_effectors`)."""

    # --- trim and identification --------------------------------------------------------------
    def trim(self, mach: float = 0.3, altitude_m: float = 1000.0, flaps: float = 0.0) -> TrimPoint:
        """Trim wings level (section 3.5), gear up, at ``mach``, ``altitude_m`` (m), ``flaps`` (0-1).

        Then identifies the aircraft at trim (:attr:`identified`, by :meth:`linearise`) and leaves
        it at the trimmed state, time 0. Raises :class:`TrimError` when JSBSim's full trim fails.
        """
        fdm = self.fdm
        fdm["ic/h-sl-ft"] = altitude_m / FT
        fdm["ic/gamma-deg"] = 0.0
        fdm["ic/phi-deg"] = 0.0
        fdm["ic/psi-true-deg"] = 0.0
        fdm["gear/gear-cmd-norm"] = 0.0
        fdm["gear/gear-pos-norm"] = 0.0
        fdm["fcs/flap-cmd-norm"] = flaps
        fdm["ic/mach"] = mach
        fdm.get_propulsion().init_running(-1)
        fdm.run_ic()
        try:
            fdm.do_trim(1)
        except jsbsim.TrimFailureError as exc:
            raise TrimError(
                f"JSBSim could not trim {self.aircraft} at Mach {mach:g}, {altitude_m:g} m, flaps "
                f"{flaps:g}: {exc}; try another Mach number or altitude within its envelope"
            ) from exc
        for ic, prop in (("u-fps", "velocities/u-fps"), ("v-fps", "velocities/v-fps"),
                         ("w-fps", "velocities/w-fps"), ("theta-rad", "attitude/theta-rad"),
                         ("h-sl-ft", "position/h-sl-ft")):  # fmt: skip
            fdm[f"ic/{ic}"] = fdm[prop]
        for rate in ("p", "q", "r"):
            fdm[f"ic/{rate}-rad_sec"] = 0.0
        fdm.run_ic()
        self._trim = TrimPoint(
            mach=float(mach),
            altitude_m=float(altitude_m),
            flaps=float(flaps),
            alpha_rad=fdm["aero/alpha-rad"],
            theta_rad=fdm["attitude/theta-rad"],
            elevator_rad=fdm[ELEVATOR],
            throttle=fdm["fcs/throttle-cmd-norm[0]"],
            airspeed_mps=fdm["velocities/vt-fps"] * FT,
        )
        fdm["vadapt/alpha-trim-rad"] = self._trim.alpha_rad
        fdm["vadapt/elevator-trim-rad"] = self._trim.elevator_rad
        self._identified = self.linearise()
        self._pitch_row = self._identified.short_period
        self._saved = {name: fdm[name] for name in _writable(fdm)}
        return self._trim

    def restore_trim(self) -> None:
        """Put the aircraft back at its trimmed state, time 0, healthy, for another flight.

        ``reset_to_initial_conditions``, then every writable property (outside ``ic/`` and
        ``simulation/``) as :meth:`trim` left it (the flight controls' trim, throttles, the vadapt
        channels and failure properties), the engines running at their steady state, and
        ``run_ic``. The state this gives does not depend on what was flown before (bit for bit; it
        differs from the state right after :meth:`trim` by about 1e-9 rad, so fly every flight
        from it). 0.7 ms on the B747, against 12-14 ms for a new FDM and 8 ms for a trim.
        """
        if self._trim is None:
            raise TrimError("the aircraft is not trimmed; call trim(mach, altitude_m) first")
        fdm = self.fdm
        fdm.reset_to_initial_conditions(0)
        for name, value in self._saved.items():
            fdm[name] = value
        fdm.get_propulsion().init_running(-1)
        fdm.run_ic()
        fdm.get_propulsion().get_steady_state()
        fdm.run_ic()
        self._failure = None

    @property
    def trim_point(self) -> TrimPoint:
        """The trimmed flight condition (after :meth:`trim`)."""
        if self._trim is None:
            raise TrimError("the aircraft is not trimmed; call trim(mach, altitude_m) first")
        return self._trim

    @property
    def identified(self) -> Linearisation:
        """The linearisation at trim before any failure or matching (section 3.5)."""
        if self._identified is None:
            raise TrimError("the aircraft is not trimmed; call trim(mach, altitude_m) first")
        return self._identified

    @property
    def short_period(self) -> ShortPeriodDerivatives:
        """The unfailed derivatives of (3.1) the plant has: identified, or matched."""
        return self._pitch_row or self.identified.short_period

    # --- states and stepping ---------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulation time (s)."""
        return self.fdm.get_sim_time()

    def state(self) -> Array:
        """``[V (m/s), alpha (rad), theta (rad), q (rad/s)]``."""
        fdm = self.fdm
        return np.array(
            [fdm["velocities/vt-fps"] * FT, fdm["aero/alpha-rad"], fdm["attitude/theta-rad"],
             fdm["velocities/q-rad_sec"]]
        )  # fmt: skip

    def short_period_state(self) -> Array:
        """``[alpha - alpha_trim (rad), q (rad/s)]``, the state of (3.1)."""
        return np.array([self.fdm["aero/alpha-rad"] - self.trim_point.alpha_rad,
                         self.fdm["velocities/q-rad_sec"]])  # fmt: skip

    @property
    def altitude_m(self) -> float:
        """Altitude above sea level (m)."""
        return self.fdm["position/h-sl-ft"] * FT

    @property
    def elevator_rad(self) -> float:
        """Elevator surface position (rad), after any failure."""
        return self.fdm[ELEVATOR]

    def step(self, delta: float) -> None:
        """Advance one ``dt`` with the elevator perturbation ``delta`` (rad from trim) held.

        A scheduled failure takes effect at the first step starting at or after its time.
        """
        if self._failure is not None and self.time >= self._failure[0] - 1e-9:
            self.apply_failure(self._failure[1])
            self._failure = None
        self.fdm["vadapt/elevator-delta-rad"] = delta
        self.fdm.run()

    # --- failures and the matched variant ----------------------------------------------------------
    def schedule_failure(self, unc: ShortPeriodUncertainty, time: float) -> None:
        """Inject the failure ``unc`` of (3.1) at ``time`` (s), during :meth:`step`."""
        self._failure = (float(time), unc)

    def apply_failure(self, unc: ShortPeriodUncertainty) -> None:
        """Set the channels now so the pitch row is ``unc`` applied to :attr:`short_period` (3.1)."""
        own, base = self.identified.short_period, self._pitch_row
        fdm = self.fdm
        fdm["vadapt/lambda-delta"] = unc.lambda_delta
        fdm["vadapt/d-trm-rad"] = self.channel_offset(unc)
        fdm["vadapt/dM-alpha"] = unc.lambda_alpha * base.M_alpha - own.M_alpha
        fdm["vadapt/dM-q"] = unc.lambda_q * base.M_q - own.M_q
        fdm["vadapt/dM-delta"] = base.M_delta - own.M_delta

    def channel_offset(self, unc: ShortPeriodUncertainty) -> float:
        """Offset (rad) of the elevator channel giving ``delta_e - delta_trim = lambda_delta (delta + d_trm)``."""
        return unc.d_trm + self.trim_point.elevator_rad * (1.0 / unc.lambda_delta - 1.0)

    def match_pitch_row(self, target: ShortPeriodDerivatives) -> ShortPeriodDerivatives:
        """The "matched" variant: add the moment that makes the pitch row ``target``'s.

        Only ``M_alpha``, ``M_q``, ``M_delta`` change; ``L_alpha``, ``L_q`` stay the aircraft's.
        Returns the derivatives of (3.1) the plant now has; failures then act on them.
        """
        own = self.identified.short_period
        self._pitch_row = ShortPeriodDerivatives(own.L_alpha, own.L_q, target.M_alpha, target.M_q, target.M_delta)
        self.apply_failure(ShortPeriodUncertainty())
        return self._pitch_row

    # --- linearisation -------------------------------------------------------------------------
    def _derivative(self, x: Array, delta: float) -> Array:
        """``x_dot`` of the 4-state model at ``x`` (SI) and elevator perturbation ``delta`` (rad)."""
        fdm = self.fdm
        V, alpha, theta, q = x
        fdm["ic/u-fps"] = V * np.cos(alpha) / FT
        fdm["ic/v-fps"] = 0.0
        fdm["ic/w-fps"] = V * np.sin(alpha) / FT
        fdm["ic/theta-rad"] = theta
        fdm["ic/q-rad_sec"] = q
        fdm["vadapt/elevator-delta-rad"] = delta
        fdm.run_ic()
        u, w = fdm["velocities/u-fps"], fdm["velocities/w-fps"]
        udot, wdot = fdm["accelerations/udot-ft_sec2"], fdm["accelerations/wdot-ft_sec2"]
        vt2 = u * u + w * w
        return np.array([(u * udot + w * wdot) / np.sqrt(vt2) * FT, (u * wdot - w * udot) / vt2,
                         q, fdm["accelerations/qdot-rad_sec2"]])  # fmt: skip

    def linearise(self, steps: tuple[float, ...] = (0.5, 1e-3, 1e-3, 1e-3, 1e-3)) -> Linearisation:
        """Central-difference linearisation at trim (section 3.5) with the channels as they are now.

        ``steps`` are the half-steps in ``V`` (m/s), ``alpha``, ``theta`` (rad), ``q`` (rad/s) and
        the elevator perturbation (rad). The aircraft is put back at the trimmed state, time 0.
        """
        trim = self.trim_point
        x0 = np.array([trim.airspeed_mps, trim.alpha_rad, trim.theta_rad, 0.0])
        A = np.empty((4, 4))
        for j in range(4):
            h = np.zeros(4)
            h[j] = steps[j]
            A[:, j] = (self._derivative(x0 + h, 0.0) - self._derivative(x0 - h, 0.0)) / (2 * steps[j])
        B = ((self._derivative(x0, steps[4]) - self._derivative(x0, -steps[4])) / (2 * steps[4])).reshape(4, 1)
        self._derivative(x0, 0.0)
        sp = ShortPeriodDerivatives(*(float(v) for v in (-A[1, 1], -A[1, 3], A[3, 1], A[3, 3], B[3, 0])))
        return Linearisation(A, B, sp)

    def jsbsim_linearisation(self) -> Linearisation:
        """JSBSim's own ``FGLinearization`` at the current state, in the coordinates of :meth:`linearise`.

        Its elevator input is the normalised pitch command; it is converted to rad with the slope
        of the elevator position against that command, measured by central differences.
        """
        lin = jsbsim.FGLinearization(self.fdm)
        names = list(lin.x_names)
        idx = [names.index(n) for n in ("Vt", "Alpha", "Theta", "Q")]
        scale = np.array([FT, 1.0, 1.0, 1.0])
        A = np.asarray(lin.system_matrix)[np.ix_(idx, idx)] * scale[:, None] / scale[None, :]
        b_norm = np.asarray(lin.input_matrix)[idx, list(lin.u_names).index("DeCmd")] * scale
        B = (b_norm / self._elevator_slope()).reshape(4, 1)
        sp = ShortPeriodDerivatives(*(float(v) for v in (-A[1, 1], -A[1, 3], A[3, 1], A[3, 3], B[3, 0])))
        return Linearisation(A, B, sp)

    def _elevator_slope(self, h: float = 1e-3) -> float:
        """d(elevator position, rad)/d(fcs/elevator-cmd-norm) at the current state."""
        fdm = self.fdm
        cmd = fdm["fcs/elevator-cmd-norm"]
        pos = []
        for value in (cmd + h, cmd - h, cmd):
            fdm["fcs/elevator-cmd-norm"] = value
            fdm.run_ic()
            pos.append(fdm[ELEVATOR])
        return (pos[0] - pos[1]) / (2 * h)
