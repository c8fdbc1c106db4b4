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
from vadapt.models.layout import StateLayout
from vadapt.models.validation import Array
from vadapt.plants.failures import ParameterChange
from vadapt.sim.closed_loop import ClosedLoop
from vadapt.sim.trajectory import unit_labels

# Columns of the per-scenario metrics array.
ERR_SQ_SUM, ERR_MAX, ERR_FINAL, ERR_COUNT = 0, 1, 2, 3


def allocate(size: int, n_save: int, lay: StateLayout) -> dict[str, np.ndarray]:
    """Outputs of a run of ``size`` scenarios with ``n_save`` samples each: ``Y`` (states), ``U``,
    ``UC`` (inputs, commanded inputs), ``metrics`` (columns ``ERR_*``: sum of ``||x - x_m||^2``, its
    peak, final value, count of steps), ``sat_steps`` (per input), ``t_div`` (NaN: no divergence)."""
    return {
        "Y": np.empty((size, n_save, lay.size)),
        "U": np.empty((size, n_save, lay.m)),
        "UC": np.empty((size, n_save, lay.m)),
        "metrics": np.zeros((size, 4)),
        "sat_steps": np.zeros((size, lay.m)),
        "t_div": np.full(size, np.nan),
    }


def trajectory_dataset(
    loop0: ClosedLoop,
    out: dict[str, np.ndarray],
    schedules: Sequence[Schedule],
    fails: Sequence[Sequence[ParameterChange]],
    t_metric: Array,
    dt: float,
    nsteps: int,
    save_every: int = 1,
) -> xr.Dataset:
    """The trajectory Dataset of a batch from the arrays of :func:`allocate` (filled by a run).

    ``loop0`` names the states, inputs and commands; ``schedules`` and ``fails`` are each
    scenario's command and failures, ``t_metric`` (s) where its metrics start; the samples are
    every ``save_every``-th of ``nsteps`` steps of ``dt`` s (none when ``out["Y"]`` holds none).
    Variables: :func:`vadapt.sim.simulate.simulate`'s, units in their ``units`` attributes.
    """
    lay = loop0.layout
    n_save = out["Y"].shape[1]
    plant = loop0.plant
    cmd_names = list(loop0.command_names)
    met = out["metrics"]
    counted = met[:, ERR_COUNT] > 0  # no step at or after metrics_from: metrics undefined
    count = np.where(counted, met[:, ERR_COUNT], np.nan)
    size = met.shape[0]
    unit_coords, attrs = unit_labels(plant.state_names, plant.input_names, cmd_names, plant.state_units,
                                     plant.input_units, loop0.law.reference.command_units)  # fmt: skip
    coords = {
        "scenario": np.arange(size),
        "state": _index(tuple(plant.state_names), "state"),
        "input": _index(tuple(plant.input_names), "input"),
        "command": _index(tuple(cmd_names), "command"),
        "regressor": _index((*plant.state_names, *cmd_names, "1"), "regressor"),
    } | {k: v for k, v in unit_coords.items() if n_save or k != "theta_units"}
    data = {
        "diverged": ("scenario", np.isfinite(out["t_div"]).astype(np.int8)),
        "t_diverged": ("scenario", out["t_div"]),
        "error_rms": ("scenario", np.sqrt(met[:, ERR_SQ_SUM] / count)),
        "error_max": ("scenario", np.where(counted, met[:, ERR_MAX], np.nan)),
        "error_final": ("scenario", np.where(counted, met[:, ERR_FINAL], np.nan)),
        "metrics_from": ("scenario", np.asarray(t_metric, dtype=float)),
        "saturated_fraction": (("scenario", "input"), out["sat_steps"] / count[:, None]),
    }
    if n_save:
        time = np.arange(n_save) * dt * save_every
        coords["time"] = ("time", time, attrs["time"])
        Y = out["Y"]
        data |= {
            "x": (("scenario", "time", "state"), Y[..., lay.x]),
            "x_m": (("scenario", "time", "state"), Y[..., lay.x_m]),
            "e_delta": (("scenario", "time", "state"), Y[..., lay.e_delta]),
            "theta": (("scenario", "time", "input", "regressor"), lay.theta_of(Y)),
            "lambda_hat": (("scenario", "time", "input"), Y[..., lay.lambda_hat]),
            "u": (("scenario", "time", "input"), out["U"]),
            "u_c": (("scenario", "time", "input"), out["UC"]),
            "r": (("scenario", "time", "command"), command_samples(schedules, time + 0.5 * dt, nsteps * dt)),
        }
    # one constructor call, attributes included (setting them afterwards merges the Dataset again)
    data = {k: (*v, attrs[k]) for k, v in data.items()}
    ds = xr.Dataset(data, coords=coords)
    ds.attrs |= {
        "dt_s": dt,
        "t_final_s": nsteps * dt,
        "failures": json.dumps([[{"time_s": f.time, "label": f.label} for f in fl] for fl in fails]),
    }
    return ds


@functools.lru_cache(maxsize=256)
def _index(names: tuple[str, ...], dim: str) -> pd.Index:
    """The index of a name coordinate, built once per names (an immutable pandas Index: shared)."""
    return pd.Index(list(names), name=dim)


def command_samples(schedules: Sequence[Schedule], t: Array, t_end: float) -> Array:
    """Each schedule's command at the times ``t`` (s; clipped to ``t_end``): ``(scenarios, times, l)``."""
    t = np.minimum(np.asarray(t, dtype=float), t_end)
    return np.stack([s(t) for s in schedules])
