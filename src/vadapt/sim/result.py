"""What a simulation returns: one Dataset builder for every loop (batched kernel, JSBSim).

A run fills the arrays of :func:`allocate` (states and inputs at the saved samples, the summed
metrics, saturated steps, divergence times); :func:`trajectory_dataset` names them.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Sequence

import numpy as np
import pandas as pd
import xarray as xr

from vadapt.control.commands import Schedule
from vadapt.errors import ModelError
from vadapt.models.layout import StateLayout
from vadapt.models.validation import Array
from vadapt.plants.failures import ParameterChange
from vadapt.sim.closed_loop import ClosedLoop
from vadapt.sim.trajectory import unit_labels

# Columns of the per-scenario metrics array.
ERR_SQ_SUM, ERR_MAX, ERR_FINAL, ERR_COUNT = 0, 1, 2, 3


def check_save_every(every: int, steps: int, dt: float, which: str = "", *, full: bool = True) -> None:
    """Samples every ``every`` steps of ``dt`` (s): refused below 1, and for a ``full`` trajectory
    where that is longer than the horizon of ``steps`` steps (of the scenario ``which`` names),
    which would save t = 0 only."""
    if every < 1:
        raise ModelError(f"save_every = {every} must be a whole number of steps >= 1 (save every k-th step)")
    if full and every > steps:
        raise ModelError(f"save_every = {every} steps ({every * dt:g} s) is longer than the horizon t_final = "
                         f"{steps * dt:g} s{which} ({steps} steps of dt = {dt:g} s): only t = 0 would be saved; "
                         f"give save_every <= {steps} or a longer t_final")  # fmt: skip


def allocate(size: int, n_save: int, lay: StateLayout) -> dict[str, np.ndarray]:
    """Outputs of a run of ``size`` scenarios with ``n_save`` samples each: ``Y`` (states), ``U``,
    ``UC`` (inputs, commanded inputs), ``metrics`` (columns ``ERR_*``: sum of ``||x - x_m||^2``, its
    peak, final value, count of steps), ``sat_steps`` (per input), ``t_div`` (NaN: no divergence),
    ``Y_end``, ``U_end``, ``UC_end`` (the state and inputs at each scenario's end; NaN: diverged)."""
    return {
        "Y": np.empty((size, n_save, lay.size)),
        "U": np.empty((size, n_save, lay.m)),
        "UC": np.empty((size, n_save, lay.m)),
        "metrics": np.zeros((size, 4)),
        "sat_steps": np.zeros((size, lay.m)),
        "t_div": np.full(size, np.nan),
        "Y_end": np.full((size, lay.size), np.nan),
        "U_end": np.full((size, lay.m), np.nan),
        "UC_end": np.full((size, lay.m), np.nan),
    }


def with_input_path(ds: xr.Dataset, delay_s: Array, gain: Array) -> xr.Dataset:
    """``ds`` with the plant's input path as data variables, when it is not the identity.

    ``input_delay`` (``scenario``; s) and ``input_gain`` (``scenario``, ``input``; -): the plant
    received ``input_gain * u(t - input_delay)``. Data variables, not attributes, because they may
    differ per scenario of a batch (they follow ``ds.sel(scenario=...)`` and a concatenation); the
    linear simulator and the JSBSim loop write them alike, and a run without delay and with unit
    gain has neither.
    """
    delay_s, gain = np.atleast_1d(np.asarray(delay_s, dtype=float)), np.atleast_2d(np.asarray(gain, dtype=float))
    if not delay_s.any() and np.all(gain == 1.0):
        return ds
    ds["input_delay"] = ("scenario", delay_s, {"units": "s", "long_name": "plant input delay"})
    ds["input_gain"] = (("scenario", "input"), gain, {"units": "-", "long_name": "plant input gain"})
    return ds


def trajectory_dataset(
    loop0: ClosedLoop,
    out: dict[str, np.ndarray],
    schedules: Sequence[Schedule],
    fails: Sequence[Sequence[ParameterChange]],
    t_metric: Array,
    dt: float,
    nsteps: int,
    save_every: int = 1,
    k_end: Array | None = None,
) -> xr.Dataset:
    """The trajectory Dataset of a batch from the arrays of :func:`allocate` (filled by a run).

    ``loop0`` names the states, inputs and commands; ``schedules`` and ``fails`` are each
    scenario's command and failures, ``t_metric`` (s) where its metrics start; the samples are
    every ``save_every``-th of ``nsteps`` steps of ``dt`` s (none when ``out["Y"]`` holds none).
    ``k_end``: each scenario's own last step (a horizon per scenario; ``nsteps`` is the longest),
    which adds ``t_final`` and the state and inputs at each end (``x_end``, ...; from ``out``'s
    ``Y_end``, ``U_end``, ``UC_end``) and makes the command samples after an end NaN.
    Variables: :func:`vadapt.sim.simulate.simulate`'s, units in their ``units`` attributes.
    """
    lay = loop0.layout
    n_save = out["Y"].shape[1]
    met = out["metrics"]
    counted = met[:, ERR_COUNT] > 0  # no step at or after metrics_from: metrics undefined
    count = np.where(counted, met[:, ERR_COUNT], np.nan)
    data = {
        "diverged": np.isfinite(out["t_div"]).astype(np.int8),
        "t_diverged": out["t_div"],
        "error_rms": np.sqrt(met[:, ERR_SQ_SUM] / count),
        "error_max": np.where(counted, met[:, ERR_MAX], np.nan),
        "error_final": np.where(counted, met[:, ERR_FINAL], np.nan),
        "metrics_from": np.asarray(t_metric, dtype=float),
        "saturated_fraction": out["sat_steps"] / count[:, None],
    }
    t_end = nsteps * dt if k_end is None else np.asarray(k_end)[:, None] * dt
    if k_end is not None:
        Y = out["Y_end"]
        data |= {"t_final": t_end[:, 0], "x_end": Y[:, lay.x], "x_m_end": Y[:, lay.x_m],
                 "e_delta_end": Y[:, lay.e_delta], "theta_end": lay.theta_of(Y), "lambda_hat_end": Y[:, lay.lambda_hat],
                 "u_end": out["U_end"], "u_c_end": out["UC_end"]}  # fmt: skip
    if n_save:
        time = np.arange(n_save) * dt * save_every
        Y = out["Y"]
        data |= {
            "x": Y[..., lay.x],
            "x_m": Y[..., lay.x_m],
            "e_delta": Y[..., lay.e_delta],
            "theta": lay.theta_of(Y),
            "lambda_hat": Y[..., lay.lambda_hat],
            "u": out["U"],
            "u_c": out["UC"],
            "r": command_samples(schedules, time + 0.5 * dt, t_end),
        }
        if k_end is not None:  # no command after a scenario's end, as no state
            data["r"][np.arange(n_save)[None, :] * save_every > np.asarray(k_end)[:, None]] = np.nan
    plant = loop0.plant
    labels = (tuple(plant.state_names), tuple(plant.input_names), tuple(loop0.command_names),
              tuple(plant.state_units), tuple(plant.input_units), tuple(loop0.law.reference.command_units))  # fmt: skip
    ds = filled(_template(labels, met.shape[0], n_save, float(dt), int(save_every), k_end is not None), data)
    ds.attrs |= {
        "dt_s": dt,
        "t_final_s": nsteps * dt,
        "failures": json.dumps([[{"time_s": f.time, "label": f.label} for f in fl] for fl in fails]),
    }
    return ds


# (dims, dtype) of each variable; trajectories (the second group) only when samples are saved
_METRICS = {"diverged": (("scenario",), np.int8), "t_diverged": (("scenario",), float),
            "error_rms": (("scenario",), float), "error_max": (("scenario",), float),
            "error_final": (("scenario",), float), "metrics_from": (("scenario",), float),
            "saturated_fraction": (("scenario", "input"), float)}  # fmt: skip
_SAMPLES = {"x": ("scenario", "time", "state"), "x_m": ("scenario", "time", "state"),
            "e_delta": ("scenario", "time", "state"), "theta": ("scenario", "time", "input", "regressor"),
            "lambda_hat": ("scenario", "time", "input"), "u": ("scenario", "time", "input"),
            "u_c": ("scenario", "time", "input"), "r": ("scenario", "time", "command")}  # fmt: skip


# with a horizon per scenario: each one, and the state and inputs at each scenario's end
_ENDS = {"t_final": ("scenario",), "x_end": ("scenario", "state"), "x_m_end": ("scenario", "state"),
         "e_delta_end": ("scenario", "state"), "theta_end": ("scenario", "input", "regressor"),
         "lambda_hat_end": ("scenario", "input"), "u_end": ("scenario", "input"),
         "u_c_end": ("scenario", "input")}  # fmt: skip


@functools.lru_cache(maxsize=64)
def _template(labels: tuple[tuple[str, ...], ...], size: int, n_save: int, dt: float, save_every: int,
              ends: bool = False) -> xr.Dataset:  # fmt: skip
    """An empty trajectory Dataset (coordinates, variables with their units, no data) for
    :func:`trajectory_dataset` to copy with its data: building the coordinates, their indexes and
    the units once per structure, batch size and time grid (``n_save`` samples, every ``save_every``-th step of
    ``dt`` s), not per run (it took most of a single
    scenario's Python time). ``labels``: the state, input and command names, then their units;
    ``ends``: with the variables of a horizon per scenario (``t_final``, ``x_end``, ...).

    The copies share its coordinates, so their arrays are read-only (the name indexes are
    immutable anyway); data, attributes and the Dataset itself are each copy's own.
    """
    state, inputs, command, *units = labels
    unit_coords, attrs = unit_labels(state, inputs, command, *units)
    coords = {
        "scenario": np.arange(size),
        "state": pd.Index(list(state), name="state"),
        "input": pd.Index(list(inputs), name="input"),
        "command": pd.Index(list(command), name="command"),
        "regressor": pd.Index([*state, *command, "1"], name="regressor"),
    } | {k: v for k, v in unit_coords.items() if n_save or ends or k != "theta_units"}
    dims = dict(_METRICS)
    if ends:
        dims |= {k: (d, float) for k, d in _ENDS.items()}
        attrs["t_final"] = {"units": "s", "long_name": "horizon of the scenario"}
        for k in _ENDS:
            if k != "t_final":
                base = attrs[k.removesuffix("_end")]
                attrs[k] = {"units": base["units"], "long_name": f"{base['long_name']} at the scenario's end"}
    if n_save:
        coords["time"] = ("time", np.arange(n_save) * dt * save_every, attrs["time"])
        dims |= {k: (d, float) for k, d in _SAMPLES.items()}
    sizes = {"scenario": size, "time": n_save, "state": len(state), "input": len(inputs), "command": len(command),
             "regressor": len(state) + len(command) + 1}  # fmt: skip
    # no data of its own: a zero-stride view of one zero per variable
    data = {k: (d, np.broadcast_to(np.zeros((), dtype), tuple(sizes[n] for n in d)), attrs[k])
            for k, (d, dtype) in dims.items()}  # fmt: skip
    ds = xr.Dataset(data, coords=coords)
    for name, var in ds.coords.variables.items():
        if name not in ds.xindexes:
            var.data.setflags(write=False)
    return ds


def filled(template: xr.Dataset, data: dict[str, np.ndarray]) -> xr.Dataset:
    """``template.copy(deep=False, data=data)`` (``data``: an array for every data variable, of
    its shape), built without rebuilding the template's indexes.

    Each variable is a new one with its own attributes (the data variables with ``data``, the
    coordinates sharing the template's read-only arrays); the name indexes, immutable, are
    shared. xarray's copy rebuilds every index and re-checks every array: 3-4x the time, most
    of a single scenario's Dataset. This uses xarray internals (``Dataset._replace``,
    ``Variable(..., fastpath=True)``); where an xarray without them raises, the copy is taken.
    """
    try:
        variables = {}
        for name, var in template._variables.items():
            new = data.get(name)
            attrs = dict(var._attrs) if var._attrs else None
            variables[name] = type(var)(var.dims, var._data if new is None else new, attrs, fastpath=True)
        return template._replace(variables, attrs=dict(template._attrs) if template._attrs else None)
    except (AttributeError, TypeError):
        return template.copy(deep=False, data=data)


def command_samples(schedules: Sequence[Schedule], t: Array, t_end: float) -> Array:
    """Each schedule's command at the times ``t`` (s; clipped to ``t_end``): ``(scenarios, times, l)``.

    ``t_end`` is one end, or one per schedule (``(scenarios, 1)``)."""
    t = np.asarray(t, dtype=float)
    if np.ndim(t_end) == 0:
        t = np.minimum(t, t_end)
        return np.stack([s(t) for s in schedules])
    ends = np.asarray(t_end, dtype=float).reshape(-1).tolist()
    return np.stack([s(np.minimum(t, e)) for s, e in zip(schedules, ends, strict=True)])
