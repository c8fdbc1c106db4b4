"""``simulate(loop, command, failures, t_final=..., dt=...)``: the batched fixed-step simulator.

Pieces compose as in diffrax's ``diffeqsolve``: a closed loop (plant + law), a command, a list
of failures, the horizon, the step and what to save. Any of ``loop``, ``command``, ``failures``
may be a list (one entry per scenario; length-1 entries broadcast). A diverging scenario is a
result (``diverged = 1``, ``t_diverged``), not an exception; the rest of the batch continues.

Where each piece lives: the plant term (5.1) and its failure segments
(:mod:`vadapt.models.plant`, :class:`vadapt.sim.case.FailureCase`); the law
(:mod:`vadapt.control.law`); the input path between them: magnitude and rate limits
(:mod:`vadapt.control.saturation`), then an input gain and an exact input delay on the plant
side (``input_gain``, ``input_delay``, :func:`input_path`); the solver (``solver``, a name of
:data:`vadapt.sim.solver.SOLVERS`, from whose tableau :mod:`vadapt.sim.kernel` generates the
step); the initial state (``y0``); what is saved (``save``, ``save_every``);
the Dataset (:func:`vadapt.sim.result.trajectory_dataset`, shared with the JSBSim loop). Offsets
in the state come from :class:`vadapt.models.layout.StateLayout`.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Sequence
from typing import Literal

import numba
import numpy as np
import xarray as xr
from numpy.typing import ArrayLike

from vadapt import limits
from vadapt.control.commands import Command, Schedule
from vadapt.errors import ModelError, StepSizeError
from vadapt.models.plant import LinearPlant
from vadapt.models.validation import Array
from vadapt.plants.failures import ParameterChange, plant_segments
from vadapt.sim import kernel
from vadapt.sim.case import FailureCase
from vadapt.sim.closed_loop import ClosedLoop, fastest_command, rlas_gamma, rlas_matrices
from vadapt.sim.result import allocate, check_save_every, trajectory_dataset, with_input_path
from vadapt.sim.solver import Solver, get_solver
from vadapt.sim.stepsize import check_step

Save = Literal["full", "metrics"]


def _as_batch(value, kind: type | tuple[type, ...]) -> list:
    if isinstance(value, kind):
        return [value]
    return list(value)


def _failure_batch(failures) -> list[list[ParameterChange]]:
    if failures is None:
        return [[]]
    failures = list(failures)
    if not failures or isinstance(failures[0], ParameterChange):
        return [failures]
    return [list(f) for f in failures]


def _broadcast(name: str, items: list, size: int) -> list:
    if len(items) == size:
        return items
    if len(items) == 1:
        return items * size
    raise ModelError(f"{name} has {len(items)} entries for a batch of {size}; give 1 or {size}")


def check_loop_step(loop: ClosedLoop, r_big: Array, failures: Sequence[ParameterChange], dt: float,
                    solver: Solver | None = None) -> None:  # fmt: skip
    """Check ``dt`` against A_m, every plant segment under its nominal loop, and the adaptive modes.

    The adaptive modes are the RLAS's (2.15) (the LAS's nonzero ones) at the command ``r_big``
    (the one of the loop's commands where adaptation is fastest, its largest ``gamma``:
    :func:`~vadapt.sim.closed_loop.fastest_command`) for every plant segment. Checks
    passed are remembered for the process, per law, ``dt`` and what each check reads: ``A_m``
    (nothing more), a plant segment under its nominal loop (its ``A`` and ``B Lambda``), the RLAS
    (the segment's ``B Lambda`` and ``gamma = omega_mc^T Gamma_omega omega_mc``, through which
    alone the command enters it). ``solver`` (default RK4) gives the stability region.
    """
    check_segments_step(loop, r_big, FailureCase(loop, tuple(failures)).segments, dt, solver)


_WHAT = {"nominal": "plant with its nominal loop from t = {:g} s",
         "rlas": "adaptive loop (RLAS at the command of fastest adaptation) from t = {:g} s"}  # fmt: skip


def check_segments_step(loop: ClosedLoop, r_big: Array, segments: Sequence[tuple[float, LinearPlant]], dt: float,
                        solver: Solver | None = None) -> None:  # fmt: skip
    """:func:`check_loop_step` for the plant ``segments`` (``(t_start, plant)``) of a batch's scenarios.

    A check whose matrix has a norm (the smaller of its 1- and inf-norms, which bound every
    eigenvalue's modulus) within the solver's :attr:`~vadapt.sim.solver.Solver.half_disk` over
    ``dt`` passes without its eigenvalues: every stable one lies where the step is stable, so
    the eigenvalue test would pass too. The eigenvalues of the others are computed in stacked
    calls and tested together; where one fails, the checks are tested in the segments' order, so
    the error names the first, as one by one.
    """
    law = loop.law
    solver = get_solver(solver or "rk4")
    base = (law.fingerprint, float(dt), solver.name)
    if base not in _PASSED:
        check_step(dt, np.linalg.eigvals(law.reference.A_m), "reference model A_m", solver)
        if law.saturation.rate_limited and np.isfinite(law.saturation.rate_bandwidth):
            check_step(dt, np.array([-law.saturation.rate_bandwidth]), "actuator rate filter", solver)
        _passed(base)
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is refused below, in one line
        gamma = rlas_gamma(loop, r_big) if law.gains.adaptive else 0.0
    if not np.isfinite(gamma):
        raise _huge_command(r_big)
    todo: dict[tuple, tuple[float, str, LinearPlant]] = {}  # checks not passed before: key -> (t0, kind, plant)
    first: dict[int, tuple[float, LinearPlant]] = {}  # each plant once: scenarios share the segments before a failure
    for t0, plant in segments:
        first.setdefault(id(plant), (t0, plant))
    plants = [p for _, p in first.values()]
    bls = np.array([p.B for p in plants]) * np.array([p.Lambda for p in plants])[:, None, :] if plants else []
    for (t0, plant), b_lambda in zip(first.values(), bls, strict=True):
        bl = b_lambda.tobytes()
        keys = [(("nominal", base, plant.A.tobytes(), bl), "nominal")]
        keys += [(("rlas", base, gamma, bl), "rlas")] if law.gains.adaptive else []
        for key, kind in keys:
            if key not in _PASSED and key not in todo:
                todo[key] = (t0, kind, plant)
    radius = getattr(solver, "half_disk", 0.0) / dt
    for kind in ("nominal", "rlas"):
        keys = [key for key, (_, k, _) in todo.items() if k == kind]
        if keys:
            with np.errstate(over="ignore"):
                bounds = _norm_bounds(loop, kind, [todo[key][2] for key in keys], gamma)
            for key, bound in zip(keys, bounds.tolist(), strict=True):
                if bound <= radius:
                    _passed(key)
                    del todo[key]
    if not todo:
        return
    eigs: dict[str, np.ndarray] = {}
    nominal = [p for _, kind, p in todo.values() if kind == "nominal"]
    if nominal:
        eigs["nominal"] = np.linalg.eigvals(np.stack([p.A + (p.B * p.Lambda) @ law.nominal.K_x for p in nominal]))
    adaptive = [p for _, kind, p in todo.values() if kind == "rlas"]
    if adaptive:
        with np.errstate(over="ignore", invalid="ignore"):
            M = rlas_matrices(loop, r_big, adaptive)[0]
        if not np.all(np.isfinite(M)):
            raise _huge_command(r_big)
        eigs["rlas"] = np.linalg.eigvals(M)
    try:
        check_step(dt, np.concatenate([e.ravel() for e in eigs.values()]), "loop", solver)  # per eigenvalue
    except StepSizeError:
        done = dict.fromkeys(eigs, 0)
        for t0, kind, _ in todo.values():  # the first failing check, in order, as one by one
            check_step(dt, eigs[kind][done[kind]], _WHAT[kind].format(t0), solver)
            done[kind] += 1
        raise
    for key in todo:
        _passed(key)


def _norm_bounds(loop: ClosedLoop, kind: str, plants: Sequence[LinearPlant], gamma: float) -> Array:
    """Per plant, the smaller of the 1- and inf-norms of a check's matrix: ``A + B Lambda K_x``
    (``nominal``) or the RLAS ``[[A_m, B Lambda], [-gamma S, 0]]`` (``S = Gamma_u B_s^T P``;
    :func:`rlas_matrices` with ``theta_xc = 0``), from its blocks (``inf`` where they overflow:
    the eigenvalues' path then refuses the command)."""
    law = loop.law
    bl = np.stack([plant.B * plant.Lambda for plant in plants])
    if kind == "nominal":
        a = np.abs(np.stack([plant.A for plant in plants]) + bl @ law.nominal.K_x)
        return np.minimum(a.sum(axis=1).max(axis=1), a.sum(axis=2).max(axis=1))
    bl = np.abs(bl)
    a, s = _rlas_abs(law)
    g = abs(gamma)
    rows = np.maximum((a.sum(axis=1) + bl.sum(axis=2)).max(axis=1), g * s.sum(axis=1).max())
    cols = np.maximum((a.sum(axis=0) + g * s.sum(axis=0)).max(), bl.sum(axis=1).max(axis=1))
    return np.minimum(rows, cols)


def _huge_command(r: Array) -> ModelError:
    """The one-line refusal of a command whose RLAS (2.15) overflows."""
    return ModelError(
        f"the command reaches {np.max(np.abs(r)):.3g} (command units, largest channel), so large that the "
        "adaptive loop's RLAS (2.15) overflows; give commands of a physical size"
    )


def _rlas_abs(law) -> tuple[Array, Array]:
    """``|A_m|`` and ``|Gamma_u B_s^T P|`` (elementwise), once per law."""
    key = law.fingerprint
    if key not in _RLAS_ABS:
        if len(_RLAS_ABS) >= 64:
            _RLAS_ABS.pop(next(iter(_RLAS_ABS)))
        _RLAS_ABS[key] = (np.abs(law.reference.A_m), np.abs(law.gains.Gamma_u @ law.BsTP))
    return _RLAS_ABS[key]


_RLAS_ABS: dict[str, tuple[Array, Array]] = {}
_PASSED: set = set()  # step-size checks passed in this process (check_loop_step)


def _passed(key: object) -> None:
    if len(_PASSED) >= 100_000:
        _PASSED.clear()
    _PASSED.add(key)


def simulate(
    loop: ClosedLoop | Sequence[ClosedLoop],
    command: Command | Sequence[Command],
    failures: Sequence[ParameterChange] | Sequence[Sequence[ParameterChange]] | None = None,
    *,
    t_final: float | Sequence[float],
    dt: float,
    save: Save = "full",
    save_every: int = 1,
    divergence_bound: float = 1e3,
    metrics_from: float | Sequence[float] | None = None,
    chunk: int = 4096,
    lanes: int | None = None,
    check_dt: bool = True,
    input_delay: float | Sequence[float] = 0.0,
    input_gain: float | ArrayLike = 1.0,
    input_hold: float | ArrayLike = 0.0,
    y0: ArrayLike | None = None,
    solver: str | Solver = "rk4",
    specialize_gains: bool = False,
) -> xr.Dataset:
    """Simulate a batch of closed loops with fixed-step RK4.

    Parameters
    ----------
    loop, command, failures : one scenario's pieces, or lists (one per scenario).
    t_final, dt : horizon and step (s). ``t_final`` is rounded to a whole number of steps; one
        horizon, or one per scenario (a sequence): the batch then runs to the longest in one
        kernel call, each scenario ending at its own horizon (its state, metrics and inputs
        frozen from there on; see Returns).
    save : ``"full"`` keeps trajectories (every ``save_every``-th step), ``"metrics"`` only the
        per-scenario metrics (for large batches). With ``"full"``, a ``save_every`` longer than a
        horizon (in steps) is refused: it would save t = 0 only.
    divergence_bound : a scenario whose plant-state norm exceeds this (plant-state units, > 0;
        ``inf``: never) or whose state turns non-finite stops and is flagged ``diverged``.
    metrics_from : start time (s) of the error metrics; one, or one per scenario, within each
        scenario's horizon (a later start would leave the metrics without a step: refused).
        Default the first failure's time (0 if none): a run that ends before its first failure
        has no metrics after it (``error_rms``, ``error_max``, ``error_final`` NaN).
    chunk : scenarios per kernel call (bounds memory).
    lanes : scenarios integrated together, SIMD-style, by one thread (see :mod:`vadapt.sim.kernel`);
        each lane count compiles its own kernel. Default: the CPU's (:data:`vadapt.sim.kernel.LANES`),
        1 for a single scenario (which would otherwise pay for a whole chunk of lanes).
    check_dt : refuse a ``dt`` outside the solver's stability region (:class:`StepSizeError`).
    input_delay : an exact delay (s) between the law's input ``u`` and the plant: the plant
        sees ``u(t - input_delay)``; a whole number of steps ``dt``; one value, or one per
        scenario (a batch of delays runs in one kernel call). The law itself (its hedge, its
        metrics, the saved ``u``) sees its own undelayed ``u``.
    input_gain : the plant sees ``input_gain * u`` (delayed): a scalar, one value per input
        (m,), or one row per scenario (B, m) (-).
    input_hold : the plant input (input units) before ``t = input_delay``: scalar, (m,) or
        (B, m); default 0, the input at rest (no perturbation from trim).
    y0 : the closed-loop initial state in :class:`~vadapt.models.layout.StateLayout` order,
        (N,) or one row per scenario (B, N); default ``loop.initial_state()``.
    solver : the fixed-step method, a name of :data:`vadapt.sim.solver.SOLVERS` (``"rk4"``,
        the only one today) or a :class:`~vadapt.sim.solver.Solver`.
    specialize_gains : compile the kernel with the gains' values written in as constants
        (:func:`vadapt.sim.kernel.step_source`'s ``specialize``), where that is faster
        (:func:`vadapt.sim.kernel.specializes_gains`: where gains are read once before the lane
        loop, as on AVX2, NEON and SSE; where they are read per use, as on AVX-512, the generic
        kernel serves). It costs one compile (seconds; 10-15 s for chapter 5, cached on disk) per set
        of gain values: for many scenarios of one design (a failure campaign with fixed gains),
        not for a loop over gain designs. Results are RK4 to rounding, not bitwise the generic
        kernel's.

    Returns
    -------
    xarray.Dataset
        Dims ``scenario``, ``time`` (s), ``state``, ``input``, ``command``, ``regressor``; variables
        ``x``, ``x_m``, ``e_delta``, ``theta``, ``lambda_hat``, ``u``, ``u_c``, ``r`` (full save) and
        ``diverged``, ``t_diverged``, ``error_rms``, ``error_max``, ``error_final``,
        ``saturated_fraction`` (always), ``input_delay``, ``input_gain`` (when the input path is not
        the identity: :func:`~vadapt.sim.result.with_input_path`). With a horizon per scenario,
        ``time`` runs to the longest and a scenario's samples after its own end are NaN; then
        ``t_final`` (``scenario``; s) holds each horizon and ``x_end``, ``x_m_end``,
        ``e_delta_end``, ``theta_end``, ``lambda_hat_end``, ``u_end``, ``u_c_end`` each scenario's
        state and inputs at its own end (also with ``save="metrics"``, and where the end is not
        a saved sample), bitwise those of a run to that horizon alone. Units: a ``units`` attribute on
        each, per-element coordinates ``state_units``, ``input_units``, ``command_units``,
        ``theta_units`` (:mod:`vadapt.sim.trajectory`). ``ds.vadapt.plot()`` draws it.

    Raises
    ------
    ModelError
        On a bad horizon, batch, loop, solver, divergence bound, ``metrics_from`` (after the
        horizon) or input path (a negative delay,
        or one that is not a whole number of steps: the message names the nearest);
        :class:`~vadapt.errors.StepSizeError` when ``dt`` is outside the solver's stability
        region for the fastest mode (unless ``check_dt=False``).

    Notes
    -----
    Safe to call from several Python threads at once: on numba's ``workqueue`` threading layer,
    which is not thread safe, the calls into the parallel kernel take turns (:func:`parallel_guard`);
    on ``omp`` (the default where an OpenMP runtime is found) and ``tbb`` they run together.

    Examples
    --------
    >>> import vadapt as va
    >>> sc = va.load_scenario(va.example("short_period_severe"))
    >>> ds = va.simulate(sc.loop, va.Step(1.0, 0.1), sc.failures, t_final=20.0, dt=sc.dt)
    >>> ds.x.attrs["units"], ds.time.attrs["units"]
    ('alpha: rad, q: rad/s', 's')
    >>> round(float(ds.x.sel(state="alpha")[0, -1]), 3)      # alpha follows delta_c = 0.1 rad
    0.1
    """
    if not (np.isfinite(dt) and dt > 0):
        raise StepSizeError(f"dt = {dt} s is not a positive step; give dt > 0 in seconds")
    ends = np.ndim(t_final) == 1  # a horizon per scenario
    steps = _horizon_steps(t_final, dt)
    divergence_bound = kernel.divergence_bound_checked(divergence_bound)
    if (lanes is not None and (int(lanes) != lanes or lanes < 1)) or chunk < 1:
        raise ModelError(f"lanes = {lanes} and chunk = {chunk} must be whole numbers >= 1 (scenarios)")
    loops = _as_batch(loop, ClosedLoop)
    commands = _as_batch(command, (Schedule, *Command.__args__))  # type: ignore[attr-defined]
    fails = _failure_batch(failures)
    per_scenario = [np.size(input_delay) if np.ndim(input_delay) == 1 else 1, steps.size]
    per_scenario += [np.shape(v)[0] if np.ndim(v) == 2 else 1 for v in (input_gain, input_hold, y0)]
    size = max(len(loops), len(commands), len(fails), *per_scenario)
    loops = _broadcast("loop", loops, size)
    commands = _broadcast("command", commands, size)
    fails = _broadcast("failures", fails, size)
    if lanes is None:
        lanes = 1 if size == 1 else kernel.LANES
    lay = loops[0].layout
    for lp in loops:
        if lp.layout != lay:
            raise ModelError("every loop of a batch must have the same n, m and l")
    if steps.size not in (1, size):
        raise ModelError(f"t_final has {steps.size} horizons for a batch of {size}; give 1 or {size} (s)")
    k_end = np.broadcast_to(steps, (size,)).copy()  # each scenario's last step
    nsteps = int(k_end.max())
    i = int(np.argmin(k_end))
    check_save_every(save_every, int(k_end[i]), dt, f" of scenario {i}" if ends else "", full=save == "full")
    method = get_solver(solver)
    path = input_path(size, lay.m, dt, input_delay, input_gain, input_hold)
    if y0 is not None:
        y0 = np.asarray(y0, dtype=float)
        if y0.shape not in ((lay.size,), (1, lay.size), (size, lay.size)) or not np.all(np.isfinite(y0)):
            raise ModelError(f"y0 has shape {y0.shape}; give {lay.size} finite values (the closed-loop state "
                             "[x, x_m, e_Delta, Theta, lambda_hat, actuators]) or one row per scenario")  # fmt: skip
        path["y0"] = np.broadcast_to(y0.reshape(-1, lay.size), (size, lay.size))
    schedules = [c.to_schedule(k * dt, lay.l) for c, k in zip(commands, k_end.tolist(), strict=True)]
    segments = _segments(loops, fails)
    if check_dt:
        todo: dict[int, tuple[ClosedLoop, list, list]] = {}  # per loop: its scenarios' segments, command values
        for lp, sg, sch in zip(loops, segments, schedules, strict=True):
            _, segs, values = todo.setdefault(id(lp), (lp, [], []))
            segs.extend(sg)
            values.append(sch.values)
        for lp, segs, values in todo.values():  # the fastest of all the loop's command values (no RLAS: any)
            r_big = fastest_command(lp, np.concatenate(values))[1] if lp.law.gains.adaptive else values[0][0]
            check_segments_step(lp, r_big, segs, dt, method)
    t_metric = _metrics_start(metrics_from, fails, k_end * dt, dt)
    n_save = nsteps // save_every + 1 if save == "full" else 0
    limits.check(f"a full trajectory of {size} scenario(s) x {n_save} saved steps (x, u; save_every = {save_every})",
                 size * n_save * (lay.size + 2 * lay.m) * 8 * 2 / 1e9, "max_memory_gb", "GB")  # fmt: skip
    out = allocate(size, n_save, lay)
    path["k_end"] = k_end
    for start in range(0, size, chunk):
        stop = min(size, start + chunk)
        _run_chunk(
            loops[start:stop], schedules[start:stop], segments[start:stop], t_metric[start:stop],
            dt, nsteps, save_every, divergence_bound, {k: v[start:stop] for k, v in out.items()}, lanes,
            {k: v[start:stop] for k, v in path.items()}, method, bool(specialize_gains),
        )  # fmt: skip
    ds = trajectory_dataset(loops[0], out, schedules, fails, t_metric, dt, nsteps, save_every, k_end if ends else None)
    return with_input_path(ds, path["delay"] * dt, path["gain"])


def _metrics_start(metrics_from: float | Sequence[float] | None, fails: Sequence[Sequence[ParameterChange]],
                   horizon: np.ndarray, dt: float) -> np.ndarray:  # fmt: skip
    """Each scenario's start of the error metrics (s): ``metrics_from`` (one, or one per scenario),
    checked to be a time within its ``horizon`` (s), or its first failure's time (0 if none; a run
    that ends before its failure has no metrics after it: NaN, see :func:`simulate`).

    Raises
    ------
    ModelError
        A ``metrics_from`` that is not a finite time, the wrong number of them, or one after the
        scenario's horizon, where no step would be counted and every error metric would be NaN.
    """
    size = horizon.size
    if metrics_from is None:
        t_metric = np.array([min((f.time for f in fl), default=0.0) for fl in fails])
    else:
        try:
            t = np.asarray(metrics_from, dtype=float)
        except (TypeError, ValueError):
            raise ModelError(f"metrics_from = {metrics_from!r} must be a time (s) or one per scenario") from None
        if t.ndim > 1 or t.size not in (1, size) or not np.all(np.isfinite(t)):
            raise ModelError(f"metrics_from = {metrics_from!r}: give one finite time (s) or one per scenario "
                             f"({size})")  # fmt: skip
        t_metric = np.broadcast_to(t.reshape(-1), (size,)).copy()
        late = np.flatnonzero(t_metric > horizon + 1e-9 * dt)  # the kernel counts the steps t >= t_metric - 1e-9 dt
        if late.size:
            i = int(late[0])
            which = f" of scenario {i}" if size > 1 else ""
            raise ModelError(f"metrics_from = {t_metric[i]:g} s{which} is after the horizon t_final = "
                             f"{horizon[i]:g} s, so no step would be counted and every error metric would be NaN: "
                             "give metrics_from <= t_final (s), or a longer t_final")  # fmt: skip
    return t_metric


def _horizon_steps(t_final: float | Sequence[float], dt: float) -> np.ndarray:
    """The number of steps of each horizon ``t_final`` (s; one, or one per scenario), each
    rounded to a whole number of steps ``dt``, as a 1-d int64 array.

    Raises
    ------
    ModelError
        A horizon that is not a positive finite time or is shorter than one step, or ``t_final``
        not a number or a 1-d sequence of numbers.
    """
    try:
        t = np.asarray(t_final, dtype=float)
    except (TypeError, ValueError):
        raise ModelError(f"t_final = {t_final!r} must be a time (s) or one per scenario") from None
    if t.ndim > 1 or t.size == 0:
        raise ModelError(f"t_final has shape {t.shape}; give one horizon (s) or one per scenario")
    t = t.reshape(-1)
    steps = np.rint(t / dt)
    for value, k in zip(t.tolist(), steps.tolist(), strict=True):  # each value given, once
        if not (math.isfinite(value) and value > 0):
            raise ModelError(f"t_final = {value} s must be a positive time")
        if k < 1:
            raise ModelError(f"t_final = {value:g} s is shorter than one step (dt = {dt:g} s)")
    return steps.astype(np.int64)


def input_path(size: int, m: int, dt: float, delay, gain, hold) -> dict[str, np.ndarray]:
    """The input path of ``size`` scenarios checked and broadcast: ``delay`` (whole steps, (B,)),
    ``gain`` and ``hold`` ((B, m)); see :func:`simulate`'s ``input_delay``, ``input_gain``,
    ``input_hold``.

    Raises
    ------
    ModelError
        A delay that is negative, not finite or not a whole number of steps (the nearest is
        named); a gain or held input of the wrong shape or not finite.
    """
    tau = np.asarray(delay, dtype=float)
    if tau.ndim > 1 or (tau.ndim == 1 and tau.size not in (1, size)):
        raise ModelError(f"input_delay has {tau.size} values for a batch of {size}; give 1 or {size} (s)")
    tau = tau.reshape(-1)
    steps = np.rint(tau / dt)
    for t, d in zip(tau.tolist(), steps.tolist(), strict=True):  # each value given, once
        if not (np.isfinite(t) and t >= 0.0):
            raise ModelError(f"input delay {t:g} s must be a finite time >= 0 s")
        if abs(t - d * dt) > 1e-9 * max(dt, t):
            lo, hi = np.floor(t / dt), np.ceil(t / dt)
            nearest = f"{lo * dt:.10g} s ({lo:.0f} steps) and {hi * dt:.10g} s ({hi:.0f} steps)"
            raise ModelError(f"input delay {t:g} s is not a whole number of steps of dt = {dt:g} s; the nearest "
                             f"are {nearest}")  # fmt: skip
    out = {"delay": np.broadcast_to(steps.astype(np.int64), (size,)).copy()}  # the kernel's: contiguous
    for name, value in (("gain", gain), ("hold", hold)):
        if isinstance(value, float | int) and math.isfinite(value):  # the usual scalar: no array checks
            out[name] = np.full((size, m), float(value))
            continue
        v = np.asarray(value, dtype=float)
        rows = v.ndim == 2 and v.shape[1] == m and v.shape[0] in (1, size)
        ok = v.ndim == 0 or (v.ndim == 1 and v.size == m) or rows
        if not ok or not np.all(np.isfinite(v)):
            raise ModelError(f"input_{name} has shape {v.shape}; give a finite scalar, {m} values (one per input) "
                             f"or one row of {m} per scenario")  # fmt: skip
        out[name] = np.ascontiguousarray(np.broadcast_to(v.reshape(-1, m) if v.ndim else v, (size, m)))
    return out


def _segments(loops: list[ClosedLoop], fails: list[list[ParameterChange]]) -> list[list[tuple[float, LinearPlant]]]:
    """Each scenario's plant segments (:func:`~vadapt.plants.failures.plant_segments`, as
    :attr:`FailureCase.segments`), once per distinct loop and failures."""
    memo: dict[tuple, list] = {}
    out = []
    for lp, fl in zip(loops, fails, strict=True):
        key = (id(lp), *map(id, fl))
        if key not in memo:
            memo[key] = plant_segments(lp.plant, fl)
        out.append(memo[key])
    return out


def _run_chunk(loops, schedules, segs, t_metric, dt, nsteps, save_every, bound, out, lanes, path,
               solver, specialize=False) -> None:  # fmt: skip
    groups: dict[tuple, list[int]] = {}
    keys: dict[int, tuple] = {}
    for i, lp in enumerate(loops):
        if id(lp) not in keys:
            keys[id(lp)] = kernel.loop_key(lp)
        groups.setdefault(keys[id(lp)], []).append(i)
    if len(groups) == 1:  # the usual case: write straight into the outputs, no copies
        _run_group(
            loops, schedules, segs, t_metric, dt, nsteps, save_every, bound, out, lanes, path, solver, specialize
        )
        return
    for idx in groups.values():
        part = {k: v[idx] for k, v in out.items()}
        _run_group([loops[i] for i in idx], [schedules[i] for i in idx], [segs[i] for i in idx],
                   t_metric[idx], dt, nsteps, save_every, bound, part, lanes,
                   {k: v[idx] for k, v in path.items()}, solver, specialize)  # fmt: skip
        for k, v in part.items():
            out[k][idx] = v


def _run_group(loops, schedules, segs, t_metric, dt, nsteps, save_every, bound, out, lanes, path,
               solver, specialize=False) -> None:  # fmt: skip
    lay = loops[0].layout
    n, m, l = lay.n, lay.m, lay.l
    S = max(len(s) for s in segs)
    B = len(loops)
    delayed = bool(path["delay"].any())
    nd = len(solver.b) * m if delayed else 0
    rows = kernel.lane_rows(n, m, l, nd)
    # each scenario's segments fill the first slots of its row (the mask `used`, in row-major
    # order); the parameters of each distinct plant are gathered once
    seg_t = np.full((B, S), np.inf)
    seg_q = np.zeros((B, S, rows["size"]))
    used = np.arange(S) < np.array([len(sg) for sg in segs])[:, None]
    seg_t[used] = [t0 for sg in segs for t0, _ in sg]
    plants = {id(pl): pl for sg in segs for _, pl in sg}
    row = {key: i for i, key in enumerate(plants)}
    which = np.array([row[id(pl)] for sg in segs for _, pl in sg])
    at = {k: np.array([getattr(pl, k) for pl in plants.values()])[which] for k in ("A", "Lambda", "f", "d")}
    seg_q[used, rows["A"] : rows["lam"]] = at["A"].reshape(-1, n * n)
    seg_q[used, rows["lam"] : rows["f"]] = at["Lambda"] * path["gain"][np.nonzero(used)[0]]  # the plant sees gain * u
    seg_q[used, rows["f"] : rows["d"]] = at["f"]
    seg_q[used, rows["d"] : rows["on"]] = at["d"]
    K = max(s.times.size for s in schedules)
    cmd_t = np.full((B, K), np.inf)
    cmd_v = np.zeros((B, K, l))
    listed = np.arange(K) < np.array([sch.times.size for sch in schedules])[:, None]
    cmd_t[listed] = np.concatenate([sch.times for sch in schedules])
    cmd_v[listed] = np.concatenate([sch.values for sch in schedules])
    a_part = seg_q[:, :, rows["A"] : rows["lam"]]
    a_nz = np.any(a_part != 0.0, axis=(0, 1)).reshape(n, n)
    rk4, par = kernel.compile_batch(loops[0], lanes, a_nz, delayed, solver, specialize)
    if "y0" in path:
        y0 = np.ascontiguousarray(path["y0"], dtype=float)
    else:
        distinct: dict[int, int] = {}  # a batch usually shares one loop object
        index = np.array([distinct.setdefault(id(lp), len(distinct)) for lp in loops])
        y0 = np.stack([lp.initial_state() for lp in {id(lp): lp for lp in loops}.values()])[index]
    # no more threads than chunks: an idle OpenMP thread of the team spins for milliseconds after
    # the call, a core taken from other work (a single scenario's process time was twice its wall
    # time), and waiting for it to be scheduled on a busy machine delayed the call
    threads = numba.get_num_threads()
    numba.set_num_threads(max(1, min(threads, -(-B // int(lanes)))))
    try:
        with parallel_guard():
            rk4(
                y0, float(dt), int(nsteps), int(save_every),
                m, l, int(lanes), lay.size + kernel.out_rows(m, nd)["size"], rows["size"], seg_t, seg_q, par, cmd_t,
                cmd_v, np.ascontiguousarray(t_metric, dtype=float), float(bound), path["delay"], path["hold"],
                path["k_end"], out["Y"], out["U"], out["UC"], out["metrics"], out["sat_steps"], out["t_div"],
                out["Y_end"], out["U_end"], out["UC_end"],
            )  # fmt: skip
    finally:
        numba.set_num_threads(threads)


_SERIAL = threading.Lock()  # serialises calls into the parallel kernel where the threading layer needs it


def parallel_guard() -> contextlib.AbstractContextManager:
    """What a call into the parallel kernel (``parallel=True``) holds while it runs.

    numba's ``workqueue`` threading layer is not thread safe: two Python threads in a parallel
    region at once make it abort the whole process ("Concurrent access has been detected"). There
    the calls are serialised with a lock; the ``omp`` and ``tbb`` layers are thread safe (numba's
    threading-layer documentation) and run lock-free. Before the first parallel call of the process
    numba has not chosen its layer yet (``numba.threading_layer()`` raises): such a call holds the
    lock too, so no two first calls race into a layer that turns out to be ``workqueue``.
    """
    try:
        layer = numba.threading_layer()
    except ValueError:  # not initialised: the first parallel call chooses the layer
        return _SERIAL
    return _SERIAL if layer == "workqueue" else contextlib.nullcontext()


def save_trajectory(ds: xr.Dataset, path: str) -> None:
    """Write a trajectory to netCDF (h5netcdf engine), units and metadata included.

    Parameters
    ----------
    ds : xarray.Dataset
        A trajectory from :func:`simulate`.
    path : str
        The ``.nc`` file to write.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> import vadapt as va
    >>> sc = va.load_scenario(va.example("short_period_severe"))
    >>> ds = va.simulate(sc.loop, va.Step(0.5, 0.1), t_final=2.0, dt=sc.dt)
    >>> path = str(pathlib.Path(tempfile.mkdtemp()) / "traj.nc")
    >>> va.save_trajectory(ds, path)
    >>> back = va.load_trajectory(path)
    >>> bool((back.x == ds.x).all()), back.state_units.values.tolist()
    (True, ['rad', 'rad/s'])
    """
    ds.to_netcdf(path, engine="h5netcdf")


def load_trajectory(path: str) -> xr.Dataset:
    """Read a trajectory written by :func:`save_trajectory` (loaded into memory, file closed).

    Parameters
    ----------
    path : str
        The ``.nc`` file.

    Returns
    -------
    xarray.Dataset
        The trajectory, with ``ds.vadapt.plot()``.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> import vadapt as va
    >>> sc = va.load_scenario(va.example("short_period_severe"))
    >>> path = str(pathlib.Path(tempfile.mkdtemp()) / "traj.nc")
    >>> va.save_trajectory(va.simulate(sc.loop, va.Step(0.5, 0.1), t_final=2.0, dt=sc.dt), path)
    >>> ds = va.load_trajectory(path)
    >>> ds.time.attrs["units"], float(ds.time[-1])
    ('s', 2.0)
    """
    return xr.load_dataset(path, engine="h5netcdf")


def trajectory_metrics(ds: xr.Dataset, t_from: float, scenario: int = 0) -> dict[str, float]:
    """``error_rms``, ``error_max``, ``error_final`` of ``||x - x_m||_2`` from ``t_from`` on, for a
    saved trajectory (plants stepped from Python, such as JSBSim); NaN samples are dropped."""
    e = np.linalg.norm((ds.x - ds.x_m).isel(scenario=scenario).values, axis=1)
    keep = (ds.time.values >= t_from - 1e-12) & np.isfinite(e)
    e = e[keep]
    if e.size == 0:
        return {"error_rms": float("nan"), "error_max": float("nan"), "error_final": float("nan")}
    final = float("nan") if bool(ds.diverged[scenario]) else float(e[-1])
    return {"error_rms": float(np.sqrt(np.mean(e**2))), "error_max": float(e.max()), "error_final": final}
