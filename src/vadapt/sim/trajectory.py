"""Units of a trajectory (``xarray.Dataset``) and its plots: the ``ds.vadapt`` accessor.

Every trajectory builder (:func:`vadapt.sim.simulate.simulate`, the JSBSim loop) labels its
variables here, once: ``time`` in s, per-element units as coordinates ``state_units``,
``input_units``, ``command_units`` and ``theta_units`` (input unit per regressor unit), and a
``units`` attribute on every signal (one unit, or one per element). Units come from the plant
(``state_units``, ``input_units``) and the reference model (``command_units``); ``""`` means not
given. ``import vadapt.sim.simulate`` (or :func:`vadapt.simulate`) registers the accessor.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import xarray as xr

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

NOT_GIVEN = "unit not given"


def per_element_unit(names: Sequence[str], units: Sequence[str]) -> str:
    """``"alpha: rad, q: rad/s"`` (one unit if they all agree)."""
    units = [u or NOT_GIVEN for u in units]
    if len(set(units)) == 1:
        return units[0]
    return ", ".join(f"{n}: {u}" for n, u in zip(names, units, strict=True))


def norm_unit(names: Sequence[str], units: Sequence[str]) -> str:
    """The unit of a 2-norm over the elements ``names``: their unit where they all share one, else
    ``"2-norm over (alpha rad, q rad/s)"`` (a norm over mixed units is a number of no single unit,
    and says which it sums)."""
    units = [u or NOT_GIVEN for u in units]
    if len(set(units)) == 1:
        return units[0]
    return "2-norm over (" + ", ".join(f"{n} {u}" for n, u in zip(names, units, strict=True)) + ")"


def gain_unit(num: str, den: str) -> str:
    """Unit of a gain from a ``den`` signal to a ``num`` one."""
    if not num or not den:
        return ""
    if den == "1":
        return num
    if num == den:
        return f"{num}/{num}"
    return f"{num}/({den})" if any(c in den for c in "/ *") else f"{num}/{den}"


def unit_labels(
    state_names: Sequence[str],
    input_names: Sequence[str],
    command_names: Sequence[str],
    state_units: Sequence[str],
    input_units: Sequence[str],
    command_units: Sequence[str],
) -> tuple[dict, dict[str, dict[str, str]]]:
    """The units of a trajectory's time, signals and gains, to build its Dataset with.

    Parameters
    ----------
    state_names, input_names, command_names : sequence of str
        The ``state``, ``input`` and ``command`` coordinates.
    state_units, input_units, command_units : sequence of str
        One unit per state, input and command (``""``: not given).

    Returns
    -------
    coords : dict
        ``state_units``, ``input_units``, ``command_units`` and ``theta_units`` (``(input,
        regressor)``: input unit per regressor unit) as ``(dims, values)``.
    attrs : dict
        Per variable (``time`` and the signals), its ``units`` and ``long_name`` attributes.
    """
    su, iu, cu = list(state_units), list(input_units), list(command_units)
    per_state = per_element_unit(state_names, su)
    norm = norm_unit(state_names, su)
    per_input = per_element_unit(input_names, iu)
    signals = {
        "time": ("s", "time"),
        "x": (per_state, "plant state x"),
        "x_m": (per_state, "reference model state x_m"),
        "e_delta": (per_state, "hedge error e_Delta (4.18)"),
        "u": (per_input, "actuator input u = sat(u_c)"),
        "u_c": (per_input, "commanded input u_c"),
        "r": (per_element_unit(command_names, cu), "command r"),
        "lambda_hat": ("1", "effectiveness estimate lambda_hat (dimensionless)"),
        "error_rms": (norm, "RMS of ||x - x_m||_2 from metrics_from on"),
        "error_max": (norm, "peak of ||x - x_m||_2 from metrics_from on"),
        "error_final": (norm, "final ||x - x_m||_2"),
        "t_diverged": ("s", "time of divergence (NaN: none)"),
        "metrics_from": ("s", "metrics counted from this time"),
        "diverged": ("1", "1 if the run diverged"),
        "saturated_fraction": ("1", "fraction of steps with sat(u_c) != u_c (magnitude limit active)"),
        "theta": ("see theta_units", "adaptive gains Theta = [K_x K_r k_f]"),
    }
    reg_units = [*su, *cu, "1"]
    gain = [[gain_unit(i, w) for w in reg_units] for i in iu]
    coords = {
        "state_units": ("state", su),
        "input_units": ("input", iu),
        "command_units": ("command", cu),
        "theta_units": (("input", "regressor"), np.array(gain, dtype=object).astype(str)),
    }
    return coords, {name: {"units": u, "long_name": long} for name, (u, long) in signals.items()}


def unit_label(var: xr.DataArray, element: str | None = None) -> str:
    """``"[rad/s]"``: the unit of ``var`` (of one ``state``/``input``/``command`` element if given)."""
    if element is not None:
        for dim, coord in (("state", "state_units"), ("input", "input_units"), ("command", "command_units")):
            if dim in var.dims and coord in var.coords:
                unit = str(var[coord].sel({dim: element}).values)
                return f"[{unit or NOT_GIVEN}]"
    return f"[{var.attrs.get('units') or NOT_GIVEN}]"


def axes_or_new(ax: Axes | None, nrows: int = 1) -> tuple[Figure, Axes]:
    """``(figure, ax)`` for a given ``ax``, else a new figure with ``nrows`` stacked axes."""
    import matplotlib.pyplot as plt

    if ax is not None:
        return ax.figure, ax
    fig, axes = plt.subplots(nrows, 1, figsize=(7.0, 2.6 * nrows), sharex=True, squeeze=False)
    return fig, axes[:, 0] if nrows > 1 else axes[0, 0]


@xr.register_dataset_accessor("vadapt")
class TrajectoryAccessor:
    """``ds.vadapt``: plots of a vadapt trajectory (:func:`vadapt.sim.simulate.simulate`'s Dataset)."""

    def __init__(self, ds: xr.Dataset) -> None:
        self._ds = ds

    def plot(self, scenario: int = 0, *, theta: bool = True) -> Figure:
        """Plant and reference states, inputs and (optionally) the adaptive gains against time.

        One panel per state (``x`` solid, ``x_m`` dashed), one for the inputs (``u`` solid,
        ``u_c`` dotted) and one for ``Theta``; every axis is labelled with its unit.

        Parameters
        ----------
        scenario : int, default 0
            Which scenario of the batch.
        theta : bool, default True
            Add the panel of the adaptive gains.

        Returns
        -------
        matplotlib.figure.Figure

        Raises
        ------
        ValueError
            When the Dataset holds no trajectory (simulated with ``save="metrics"``).
        """
        ds = self._ds
        if "x" not in ds:
            raise ValueError("this Dataset holds metrics only; simulate with save='full' to plot it")
        one = ds.isel(scenario=scenario)
        states = list(ds.state.values)
        show_theta = theta and "theta" in ds
        fig, axes = axes_or_new(None, len(states) + 1 + int(show_theta))
        t = one.time.values
        for ax, name in zip(axes, states, strict=False):
            ax.plot(t, one.x.sel(state=name), label=f"{name}")
            ax.plot(t, one.x_m.sel(state=name), "k--", lw=1.0, label=f"{name} reference model")
            ax.set_ylabel(f"{name} {unit_label(ds.x, name)}")
            ax.legend(fontsize=7, loc="upper right")
        ax = axes[len(states)]
        for name in ds.input.values:
            (line,) = ax.plot(t, one.u.sel(input=name), label=f"{name} {unit_label(ds.u, name)}")
            if "u_c" in ds:
                ax.plot(t, one.u_c.sel(input=name), ":", color=line.get_color(), lw=1.0)
        ax.set_ylabel("input u (u_c dotted)")
        ax.legend(fontsize=7, loc="upper right", ncol=max(1, ds.sizes["input"] // 4))
        if show_theta:
            ax = axes[-1]
            th = one.theta.values.reshape(t.size, -1)
            units = ds.theta_units.values.ravel() if "theta_units" in ds.coords else [""] * th.shape[1]
            pairs = [(i, w) for i in ds.input.values for w in ds.regressor.values]
            for k, ((i, w), unit) in enumerate(zip(pairs, units, strict=True)):
                label = f"{i} per {w} [{unit or NOT_GIVEN}]" if th.shape[1] <= 12 else None
                ax.plot(t, th[:, k], lw=1.0, label=label)
            ax.set_ylabel("Theta [legend]" if th.shape[1] <= 12 else "Theta [see theta_units]")
            if th.shape[1] <= 12:
                ax.legend(fontsize=6, loc="upper right", ncol=2)
        axes[-1].set_xlabel(f"time {unit_label(ds.time)}")
        return fig
