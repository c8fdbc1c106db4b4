"""The adaptive law closed around a JSBSim aircraft (thesis sections 3.5-3.7; chapter 5 on the 6-DoF plant).

The linear simulator (:mod:`vadapt.sim.kernel`) integrates plant and law together; here JSBSim
owns the aircraft's integration. Over each JSBSim step ``dt`` the plant state ``x`` and the command
(at mid-step, as in :func:`vadapt.sim.simulate.simulate`) are held (zero-order hold) and the law's
state is stepped by the one generated RK4 step of the linear simulator
(:func:`vadapt.sim.kernel.step_source`, one lane, its plant term zero so that ``x`` stays as
measured). That step, the plant state read from JSBSim, the integrator states, the input delay line
and gain, and the saved sample are one compiled call per JSBSim step (:func:`flight_step`); Python
only reads and writes the JSBSim properties the law needs, through cached property nodes, and
calls ``FGFDMExec.run``. The result is built by :func:`vadapt.sim.result.trajectory_dataset`, as
the linear simulator's is.

**Which law flies which aircraft** (:func:`wiring`): the law's plant states and inputs are named
(its design model's ``state_names`` and ``input_names``).

- A state named ``alpha``, ``q``, ``beta``, ``p``, ``r``, ``phi``, ``theta`` or ``V`` is read from
  JSBSim, as a perturbation from trim (rad, rad/s, m/s; ``alpha``, ``theta``, ``V`` from the trim
  point, ``beta`` and ``phi`` from the trimmed state the flight starts in, the rates from 0): the
  short-period design ``x = [alpha - alpha_trim, q, e_I]`` (3.11) and the 6-DoF model of
  :meth:`~vadapt.plants.jsbsim_effectors.JSBSimEffectorPlant.model_state` alike.
- Any other state is an integrator of measured states and commands: its row of the design model
  must be ``x_j_dot = A_j x + E_j r`` with ``A_j`` nonzero only on measured states and ``B_j = 0``
  (the AOA integrator ``e_I_dot = alpha - delta_c`` of (3.11)). It starts at 0 and is integrated
  by the trapezoid rule over each JSBSim step (the measured states at both ends, the command of
  the step).
- An input named ``delta`` or ``elevator`` is the elevator perturbation of the (3.1) channel
  (:class:`~vadapt.plants.jsbsim_plant.JSBSimPlant`); an input named like an effector of a
  :class:`~vadapt.plants.jsbsim_effectors.JSBSimEffectorPlant` (``t1..t4 e1 e2 a1 a2 r1 r2``) is that
  effector's perturbation from trim.

**Input path** (plant side, unknown to the law): the plant receives ``input_gain * u(t - tau)``,
``u = sat(u_c)`` the law's input, delayed by a whole number ``tau / dt`` of JSBSim steps and held at
rest (zero perturbation from trim) before ``t = tau``; the law's hedge (TSH) sees its own ``u``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import xarray as xr
from numpy.typing import ArrayLike

from vadapt import progress
from vadapt.codegen import compile_source, count, fingerprint, wide_kernel
from vadapt.control.commands import Command
from vadapt.control.saturation import clip, ellipse_scale, rate_limit
from vadapt.errors import ModelError, VadaptError
from vadapt.models.plant import LinearPlant
from vadapt.models.validation import Array
from vadapt.plants.failures import ParameterChange
from vadapt.plants.jsbsim_effectors import EffectorFailure, JSBSimEffectorPlant
from vadapt.plants.jsbsim_plant import FT, JSBSimPlant
from vadapt.plants.short_period import ShortPeriodUncertainty
from vadapt.sim.closed_loop import ClosedLoop
from vadapt.sim.kernel import divergence_bound_checked, lane_rows, out_rows, step_source
from vadapt.sim.result import (
    ERR_COUNT,
    ERR_FINAL,
    ERR_MAX,
    ERR_SQ_SUM,
    allocate,
    check_save_every,
    trajectory_dataset,
    with_input_path,
)

DIVERGENCE_RAD = 0.25  # |alpha - alpha_trim| beyond which a run is a departure

# law state name -> (JSBSim property, factor to SI, where its zero is: "trim" point, "start" state, or 0)
MEASURED = {
    "alpha": ("aero/alpha-rad", 1.0, "trim"),
    "q": ("velocities/q-rad_sec", 1.0, "zero"),
    "beta": ("aero/beta-rad", 1.0, "start"),
    "p": ("velocities/p-rad_sec", 1.0, "zero"),
    "r": ("velocities/r-rad_sec", 1.0, "zero"),
    "phi": ("attitude/phi-rad", 1.0, "start"),
    "theta": ("attitude/theta-rad", 1.0, "trim"),
    "V": ("velocities/vt-fps", FT, "trim"),
}
ELEVATOR_INPUTS = ("delta", "elevator")  # the (3.1) channel's names
_ELEVATOR_DELTA = "vadapt/elevator-delta-rad"
# saved beside the law's samples (name, property, factor to SI, unit)
_EXTRAS = (("airspeed", "velocities/vt-fps", FT, "m/s"), ("pitch", "attitude/theta-rad", 1.0, "rad"),
           ("altitude", "position/h-sl-ft", FT, "m"), ("elevator", "fcs/elevator-pos-rad", 1.0, "rad"))  # fmt: skip
Save = Literal["full", "metrics"]


class FlightError(VadaptError, RuntimeError):
    """JSBSim stopped or refused a flight (its ``run()`` returned false or raised)."""


@dataclass(frozen=True)
class Wiring:
    """How a law's plant state and inputs map onto a JSBSim plant (module docstring).

    ``measured``: ``(state index, property, factor to SI, zero)`` of each measured state;
    ``integrators``: indices of the integrator states; ``inputs``: the property each law input writes.
    """

    measured: tuple[tuple[int, str, float, str], ...]
    integrators: tuple[int, ...]
    inputs: tuple[str, ...]


def wiring(plant: JSBSimPlant, model: LinearPlant) -> Wiring:
    """The :class:`Wiring` of a law designed on ``model`` (its names) flying ``plant``.

    Raises :class:`~vadapt.errors.ModelError` naming a state JSBSim does not provide (and that is
    no integrator of measured states) or an input the plant does not have.
    """
    measured = tuple((j, *MEASURED[name]) for j, name in enumerate(model.state_names) if name in MEASURED)
    known = {j for j, *_ in measured}
    integrators = []
    for j, name in enumerate(model.state_names):
        if j in known:
            continue
        others = [model.state_names[k] for k in range(model.n) if k not in known and model.A[j, k] != 0.0]
        if np.any(model.B[j] != 0.0) or others or not (np.any(model.A[j] != 0.0) or np.any(model.E[j] != 0.0)):
            raise ModelError(f"the law's state {name!r} is neither measured on JSBSim ({', '.join(MEASURED)}) nor an "
                             "integrator of measured states and commands (x_dot = A x + E r with A nonzero only on "
                             "measured states, B = 0); name the design model's states as JSBSim's")  # fmt: skip
        integrators.append(j)
    effectors = {e.name: e.input for e in plant.effectors} if isinstance(plant, JSBSimEffectorPlant) else {}
    inputs = []
    for name in model.input_names:
        if name in ELEVATOR_INPUTS:
            inputs.append(_ELEVATOR_DELTA)
        elif name in effectors:
            inputs.append(effectors[name])
        else:
            have = ", ".join([*ELEVATOR_INPUTS, *effectors])
            hint = "" if effectors else " (effector inputs need a JSBSimEffectorPlant)"
            raise ModelError(f"the law's input {name!r} is not an input of {plant.aircraft} on JSBSim; its inputs "
                             f"are {have}{hint}")  # fmt: skip
    if len(set(inputs)) != len(inputs):
        raise ModelError(f"two of the law's inputs ({', '.join(model.input_names)}) drive the same JSBSim input")
    return Wiring(measured, tuple(integrators), tuple(inputs))


@dataclass(frozen=True)
class _Compiled:
    """The compiled flight step of one law and wiring, and where things are in its arrays."""

    fly: object  # flight_step(buf, par, io, ring, rr, trace, k)
    par: Array  # packed law gains, then the per-flight values (zero here)
    cfg: int  # first per-flight entry of par: dt, t_metric, delay steps, last step, alpha trim, bounds, reads
    offsets: int  # trim offsets of the plant states (n)
    gain: int  # input gains (m)
    reports: dict[str, int]  # rows of the step's reports in buf (out_rows, from N)
    buf_size: int


_CFG = ("dt", "t_metric", "delay", "last", "alpha_trim", "alpha_bound", "x2_bound", "every", "n_raw")
_MEMO: dict[str, _Compiled] = {}


def needed_reads(w: Wiring) -> tuple[str, ...]:
    """The properties every flight of the wiring ``w`` reads first, in this order: the law's measured
    states, then alpha (the departure test). A flight may read more after them (the extras)."""
    return tuple(dict.fromkeys([prop for _, prop, _, _ in w.measured] + ["aero/alpha-rad"]))


def _compiled(loop: ClosedLoop, w: Wiring) -> _Compiled:
    """Generate and compile ``flight_step(buf, par, io, ring, rr, trace, k)``, one JSBSim step of the
    loop, for ``loop``'s law and the wiring ``w`` (memoised).

    ``io[:n_raw]`` holds the properties just read (:func:`needed_reads`, then any extras: ``n_raw``
    is a per-flight value in ``par``, so flights that read different extras, sampled or metrics
    only, run the one compiled step and compute bitwise the same); the step forms the plant state
    (measured, minus trim; integrators by the trapezoid rule), puts the command ``rr[k]`` and the
    metrics switch in the lane inputs of ``buf`` (:func:`~vadapt.sim.kernel.lane_rows`), saves the
    sample in ``trace[k // every]`` every ``every`` steps (state, ``u``, ``u_c``, the reads), steps
    the law by the one generated RK4 step (:func:`~vadapt.sim.kernel.step_source` for one lane,
    plant term zero: zero-order hold),
    passes ``u`` through the delay line ``ring`` and the input gain into ``io[n_raw:n_raw + m]``, and
    sets ``io[n_raw + m]`` to 1 on a departure. The step's metric rows in ``buf`` sum the metrics
    as the linear simulator's do.
    """
    model, law, lay = loop.plant, loop.law, loop.layout
    n, m, l = model.n, model.m, law.l
    ints = list(w.integrators)
    A_int = model.A[ints] if ints else np.zeros((0, n))
    E_int = model.E[ints] if ints else np.zeros((0, l))
    key = fingerprint(law, w.measured, w.integrators, A_int, E_int, n, m)
    if key in _MEMO:
        return _MEMO[key]
    zeros = np.zeros(n)
    held = LinearPlant(np.zeros((n, n)), np.zeros((n, m)), np.ones(m), np.zeros(m), np.zeros((n, l)), zeros, zeros,
                       model.state_names, model.input_names, model.state_units, model.input_units)  # fmt: skip
    step_src, pk = step_source(ClosedLoop(held, law), lanes=1, a_pattern=np.zeros((n, n), dtype=bool))
    cfg = pk.values.size
    pk.add("cfg", np.zeros(len(_CFG)))
    offsets = pk.values.size
    pk.add("x_off", np.zeros(n))
    gain = pk.values.size
    pk.add("gain", np.zeros(m))
    pk.add("A_int", A_int)
    pk.add("E_int", E_int)
    N = lay.size
    rep = out_rows(m)
    R = N + rep["size"]
    rows = lane_rows(n, m, l)
    slot = {prop: s for s, prop in enumerate(needed_reads(w))}
    C = {name: f"par[{cfg + i}]" for i, name in enumerate(_CFG)}
    body = [f"dt = {C['dt']}"]
    for j, prop, factor, _ in w.measured:  # measured: perturbations from trim
        scaled = f"io[{slot[prop]}]" + (f" * {factor!r}" if factor != 1.0 else "")
        body.append(f"x_{j} = {scaled} - par[{offsets + j}]")
    for i, j in enumerate(ints):  # integrators: trapezoid over the step just flown, its command held
        terms = [f"{pk.ref('A_int', i, c)}*(0.5*(buf[{c}] + x_{c}))" for c, *_ in w.measured
                 if pk.ref("A_int", i, c) is not None]  # fmt: skip
        terms += [f"{pk.ref('E_int', i, c)}*rr[k - 1, {c}]" for c in range(l) if pk.ref("E_int", i, c) is not None]
        body.append(f"x_{j} = buf[{j}] + dt*({' + '.join(terms)}) if k > 0 else 0.0")
    body += [f"buf[{j}] = x_{j}" for j in range(n)]
    body.append(f"ok = np.isfinite({' + '.join(f'x_{j}' for j in range(n))})")
    body += [f"buf[{R + rows['r'] + c}] = rr[k, {c}]" for c in range(l)]
    body.append(f"buf[{R + rows['on']}] = 1.0 if ok and k * dt >= {C['t_metric']} - 1e-9 else 0.0")
    every = f"int({C['every']})"
    body += [f"saving = k % {every} == 0", f"row = min(k // {every}, trace.shape[0] - 1)", "if saving:",
             f"    for i in range({N}):", "        trace[row, i] = buf[i]"]  # fmt: skip
    body.append("report(buf, par)  # u_c and u at the step's start (rows uc, u)")
    body.append(f"step(buf, par, 0.0 if k >= {C['last']} else dt)")
    body.append("drain(buf)  # the step's packed saturation counts into the rows sat")
    body.append("check(buf)  # the row fin: the new state finite (each step: JSBSim's step costs far more)")
    body += [f"u_{i} = buf[{N + rep['u'] + i}]" for i in range(m)]
    body += ["if saving:"] + [f"    trace[row, {N + i}] = u_{i}" for i in range(m)]
    body += [f"    trace[row, {N + m + i}] = buf[{N + rep['uc'] + i}]" for i in range(m)]
    body += [f"    for i in range(int({C['n_raw']})):", f"        trace[row, {N + 2 * m} + i] = io[i]"]
    # the delay line (whole steps, at rest before t = tau) and the input gain
    body.append(f"a = int({C['n_raw']})")
    body += [f"delay = int({C['delay']})", "if delay > 0:", "    s = k % delay"]
    body += [f"    v_{i} = ring[s, {i}]\n    ring[s, {i}] = u_{i}" for i in range(m)]
    body += ["else:"] + [f"    v_{i} = u_{i}" for i in range(m)]
    body += [f"io[a + {i}] = par[{gain + i}]*v_{i}" for i in range(m)]
    # departure: |alpha - alpha_trim| over the bound, |x| over divergence_bound, a state not finite
    body += [f"da = io[{slot['aero/alpha-rad']}] - {C['alpha_trim']}",
             f"fine = ok and abs(da) <= {C['alpha_bound']} and buf[{N + rep['x2']}] <= {C['x2_bound']} "
             f"and buf[{N + rep['fin']}] == 0.0",
             f"io[a + {m}] = 0.0 if fine else 1.0"]  # fmt: skip
    source = "\n".join([
        step_src,
        "",
        "@nb.njit(cache=True)",
        "def flight_step(buf, par, io, ring, rr, trace, k):",
        '    """One JSBSim step of the loop (generated by vadapt.sim.jsbsim_loop)."""',
        *("    " + line for line in "\n".join(body).split("\n")),
        "",
    ])  # fmt: skip
    what = f"the flight step of this law: {count(n, 'state')}, {count(m, 'input')}"
    fn = compile_source("jsbsim", source, (clip, ellipse_scale, rate_limit, wide_kernel), what, entry="flight_step")
    out = _Compiled(fn, pk.values, cfg, offsets, gain, {k: N + v for k, v in rep.items()}, R + rows["size"])
    if len(_MEMO) >= 32:
        _MEMO.pop(next(iter(_MEMO)))
    _MEMO[key] = out
    return out


def delay_steps(input_delay_s: float, dt: float) -> int:
    """``input_delay_s`` as a whole number of steps of ``dt``; :class:`~vadapt.errors.ModelError` otherwise."""
    steps = round(input_delay_s / dt) if np.isfinite(input_delay_s) else -1
    if steps < 0 or input_delay_s < 0 or abs(steps * dt - input_delay_s) > 1e-9 * max(1.0, dt):
        raise ModelError(f"input delay {input_delay_s:g} s must be >= 0 and a whole number of JSBSim steps of "
                         f"{dt:.6g} s (for example {max(steps, 1) * dt:.6g} s)")  # fmt: skip
    return int(steps)


def run_jsbsim(
    plant: JSBSimPlant,
    loop: ClosedLoop,
    command: Command,
    t_final: float,
    failure: tuple[float, ShortPeriodUncertainty] | None = None,
    effector_failures: Sequence[tuple[float, EffectorFailure]] = (),
    *,
    input_delay: float = 0.0,
    input_gain: ArrayLike = 1.0,
    save: Save = "full",
    save_every: int = 1,
    divergence_bound: float = 1e3,
    show_progress: bool = True,
    extras: bool = True,
) -> xr.Dataset:
    """Fly ``loop``'s law on the trimmed ``plant`` (sections 3.6, 5.4), JSBSim stepped from Python.

    Parameters
    ----------
    plant : JSBSimPlant
        Trimmed and not yet flown (time 0); a :class:`JSBSimEffectorPlant` for effector inputs or
        failures.
    loop : ClosedLoop
        The law and its design model, whose state and input names say what it reads and drives
        (module docstring): ``x = [alpha, q, e_I]`` with the elevator ``delta`` (3.11), or the
        6-DoF states with the effectors ``t1..r2``.
    command : Command
        The command, held at its mid-step value over each JSBSim step.
    t_final : float
        Horizon (s); ``round(t_final / plant.dt)`` steps.
    failure : (time, ShortPeriodUncertainty), optional
        A (3.1) failure injected at ``time`` (s).
    effector_failures : sequence of (time, EffectorFailure), optional
        Physical failures, each at its time (``plant`` a :class:`JSBSimEffectorPlant`).
    input_delay : float, optional
        Input delay ``tau`` (s), a whole number of JSBSim steps (module docstring).
    input_gain : float or array, optional
        Gain on the plant input, one or one per input.
    save : {"full", "metrics"}, optional
        The samples (every ``save_every``-th step), or the metrics only (no time dimension).
    save_every : int, optional
        Steps between saved samples (the metrics count every step).
    divergence_bound : float, optional
        ``|x|`` beyond which a run counts as diverged (as for linear plants).
    show_progress : bool, optional
        Report progress (when the CLI turned progress on).
    extras : bool, optional
        With ``save="full"``, also read and save the aircraft's airspeed, pitch, altitude, elevator
        and effector positions (False: the law's signals only, as campaigns read them; fewer
        property reads per step and no variables merged into the Dataset).

    Returns
    -------
    xarray.Dataset
        As :func:`vadapt.sim.simulate.simulate`'s (one scenario), plus
        ``airspeed`` (m/s), ``pitch`` (rad), ``altitude`` (m), ``elevator`` (surface position, rad),
        and on a :class:`JSBSimEffectorPlant` ``actuator_position`` (each effector's position,
        absolute: rad, throttle 0-1 for the engines). A failure is applied at the first step
        starting at or after its time; the metrics count from the first failure on. A run whose
        ``|alpha - alpha_trim|`` exceeds 0.25 rad, whose ``|x|`` exceeds ``divergence_bound`` or whose
        state turns non-finite stops at that sample and is flagged ``diverged`` (later samples NaN).

    Raises
    ------
    ModelError
        A law that does not fit the plant (:func:`wiring`), a plant already flown, effector
        failures without a :class:`JSBSimEffectorPlant`, a delay that is no whole number of steps,
        a divergence bound that is not positive.
    FlightError
        When JSBSim stops or refuses the flight.
    """
    if plant.time != 0.0:
        raise ModelError(f"the plant has already flown {plant.time:g} s; give a freshly trimmed JSBSimPlant")
    if effector_failures and not isinstance(plant, JSBSimEffectorPlant):
        raise ModelError("effector failures need a JSBSimEffectorPlant (every effector driven and failable)")
    divergence_bound = divergence_bound_checked(divergence_bound)
    lay, model = loop.layout, loop.plant
    w = wiring(plant, model)
    dt = plant.dt
    steps = round(t_final / dt)
    full = save == "full"
    check_save_every(save_every, steps, dt, full=full)
    every = int(save_every)
    delay = delay_steps(float(input_delay), dt)
    gain = np.array(np.broadcast_to(np.asarray(input_gain, dtype=float), (lay.m,))) if np.ndim(input_gain) == 0 \
        else np.asarray(input_gain, dtype=float)  # fmt: skip
    if gain.shape != (lay.m,) or not np.all(np.isfinite(gain)):
        raise ModelError(f"input gain {np.asarray(input_gain).tolist()} must be one finite number or one per input "
                         f"({lay.m}: {', '.join(model.input_names)})")  # fmt: skip
    for _, effector_failure in effector_failures:
        plant.failure_properties(effector_failure)  # type: ignore[attr-defined]  # checked before flying
    # each failure at the first step starting at or after its time
    timed = [] if failure is None else [(failure[0], plant.apply_failure, failure[1], f"{failure[1]}")]
    timed += [(t, plant.apply_effector_failure, f, str(f)) for t, f in effector_failures]  # type: ignore[attr-defined]
    timed.sort(key=lambda e: e[0])
    events = [ParameterChange(t, label=label) for t, _, _, label in timed]
    due = [(max(0, int(np.ceil((t - 1e-9) / dt))), apply, arg) for t, apply, arg, _ in timed]
    t_metric = events[0].time if events else 0.0
    effectors = isinstance(plant, JSBSimEffectorPlant)
    # the properties read each step: the law's states and alpha; then, when saving, the extras
    needed = needed_reads(w)
    extra = tuple(prop for _, prop, _, _ in _EXTRAS)
    extra += tuple(e.position for e in plant.effectors) if effectors else ()  # type: ignore[attr-defined]
    reads = needed + extra if extras or not full else needed  # metrics only: the extras are not read
    extras = extras and full
    comp = _compiled(loop, w)
    trim, pm = plant.trim_point, plant.fdm.get_property_manager()
    nodes = [pm.get_node(prop, False) for prop in reads]
    par = comp.par.copy()
    start = {prop: node.get_double_value() for prop, node in zip(reads, nodes, strict=True)}
    zero = {"alpha": trim.alpha_rad, "theta": trim.theta_rad, "V": trim.airspeed_mps}
    for j, prop, factor, where in w.measured:
        at_start = start[prop] * factor if where == "start" else 0.0
        par[comp.offsets + j] = zero[model.state_names[j]] if where == "trim" else at_start
    par[comp.gain : comp.gain + lay.m] = gain
    cfg = dict(dt=dt, t_metric=t_metric, delay=delay, last=steps, alpha_trim=trim.alpha_rad,
               alpha_bound=DIVERGENCE_RAD, x2_bound=divergence_bound**2, every=every, n_raw=len(reads))  # fmt: skip
    par[comp.cfg : comp.cfg + len(_CFG)] = [cfg[k] for k in _CFG]
    buf = np.zeros(comp.buf_size)
    buf[lay.controller] = loop.law.initial_state()
    io = np.zeros(len(reads) + lay.m + 1)
    ring = np.zeros((max(delay, 1), lay.m))
    schedule = command.to_schedule(steps * dt, lay.l)
    time = np.arange(steps + 1) * dt
    rr = np.ascontiguousarray(schedule(np.minimum(time + 0.5 * dt, steps * dt)).reshape(steps + 1, lay.l))
    n_save = steps // every + 1 if full else 0
    trace = np.full((max(n_save, 1), lay.size + 2 * lay.m + len(reads)), np.nan)
    used = nodes if extras else nodes[: len(needed)]
    k_stop, diverged = _fly(plant, comp, w, used, len(reads), buf, par, io, ring, rr, trace, due, steps, show_progress)
    out = allocate(1, n_save, lay)
    rep = comp.reports
    out["metrics"][0, ERR_SQ_SUM] = buf[rep["sq"]]
    out["metrics"][0, ERR_MAX] = np.sqrt(buf[rep["max"]])
    out["metrics"][0, ERR_COUNT] = buf[rep["count"]]
    out["metrics"][0, ERR_FINAL] = np.nan if diverged else np.sqrt(buf[rep["last"]])
    out["sat_steps"][0] = buf[rep["sat"] : rep["sat"] + lay.m]
    if diverged:
        out["t_div"][0] = time[k_stop]
    N, m = lay.size, lay.m
    if full:
        trace[k_stop // every + 1 :] = np.nan
        out["Y"][0], out["U"][0], out["UC"][0] = trace[:, :N], trace[:, N : N + m], trace[:, N + m : N + 2 * m]
    ds = trajectory_dataset(loop, out, [schedule], [events], np.array([t_metric]), dt, steps, every)
    if extras:
        raw = trace[:, N + 2 * m :]
        for name, prop, factor, unit in _EXTRAS:
            ds[name] = (("scenario", "time"), raw[None, :, reads.index(prop)] * factor, {"units": unit})
        if effectors:
            cols = [reads.index(e.position) for e in plant.effectors]  # type: ignore[attr-defined]
            ds = ds.assign(actuator_position=(("scenario", "time", "actuator"), raw[None][..., cols]))
            ds = ds.assign_coords(actuator=list(plant.input_names))  # type: ignore[attr-defined]
            ds["actuator_position"].attrs["units"] = "rad (t1..tN: throttle 0-1), absolute"
    ds.attrs |= {"aircraft": plant.aircraft,
                 "failure": "; ".join(f"{e.label} at t = {e.time:g} s" for e in events) or "none"}  # fmt: skip
    return with_input_path(ds, [delay * dt], gain[None])


def _fly(plant, comp, w, nodes, n_raw, buf, par, io, ring, rr, trace, due, steps, show_progress) -> tuple[int, bool]:
    """The Python side of the loop: property reads and writes, failures, ``run()``; ``(last k, diverged)``."""
    pm = plant.fdm.get_property_manager()
    getters = [node.get_double_value for node in nodes]
    setters = [pm.get_node(prop, False).set_double_value for prop in w.inputs]
    fly, run = comp.fly, plant.fdm.run
    mv = memoryview(io)  # item access without NumPy scalars
    applied, status = n_raw, n_raw + len(w.inputs)
    bar = progress.start(f"JSBSim {plant.aircraft}", total=steps, unit=f"steps of {plant.dt:.4g} s") \
        if show_progress else None  # fmt: skip
    k_next = due[0][0] if due else steps + 1
    k = 0
    try:
        for k in range(steps + 1):
            for i, get in enumerate(getters):
                mv[i] = get()
            fly(buf, par, io, ring, rr, trace, k)
            if mv[status] != 0.0 or k == steps:
                break
            while k >= k_next:
                _, apply, arg = due.pop(0)
                apply(arg)
                k_next = due[0][0] if due else steps + 1
            for i, put in enumerate(setters):
                put(mv[applied + i])
            try:
                ok = run()
            except Exception as exc:  # JSBSim raises on a state it cannot integrate
                raise FlightError(f"JSBSim stopped the flight at t = {(k + 1) * plant.dt:.4g} s: {exc}") from exc
            if not ok:
                raise FlightError(f"JSBSim stopped the flight at t = {(k + 1) * plant.dt:.4g} s (run() returned false)")
            if bar is not None and k % 120 == 0:
                bar.update(k, note=f"t = {k * plant.dt:.0f} s")
    finally:
        if bar is not None:
            bar.update(k)
            bar.close()
    return k, mv[status] != 0.0
