"""Frequency content of ``delta_ad`` and of the tracking error, predicted from the RLAS (2.15).

The thesis's introduction asks: "will the control signal exceed actuator bandwidth? will the
response excite a structural mode?". Around the equilibrium of a constant command ``r_c``
(``e = 0``, ``Theta_tilde = Theta_c``, ``Theta_c omega_mc = 0``), a command change ``r = r_c + dr``
moves ``omega_m = omega_mc + [dx_m; dr; 0]``. To first order (the terms dropped are products of
``dr``, ``e`` and ``Theta_a``), the error equation of (2.9) and (2.14)-(2.15) give::

    dx_m'    = A_m dx_m + B_m dr
    e'       = B Lambda Theta_c [dx_m; dr; 0] + (A_m + B Lambda Theta_xc) e + B Lambda delta_a
    delta_a' = -gamma Gamma_u B_s^T P e

The ``[e; delta_a]`` block is the RLAS; ``B Lambda Theta_c`` feeds it from the command. Outputs:
``e``; ``delta_ad = Theta omega`` (the adaptive input (2.4)),
``d delta_ad = K (dx_m + e) + K_r dr + delta_a`` with ``[K K_r k] = Theta* + Theta_c``; and the
actuator command ``u = K_nom_x x + K_nom_r r + delta_ad``.

A step ``a`` in the command (within the envelope) leaves a decaying transient ``y(t) - y(inf)``
whose Fourier transform is ``(G(jw) - G(0)) a / (jw)`` (:func:`transient_spectrum`); per signal
its peak is the dominant frequency, and its energy above a bandwidth follows from Parseval
(:func:`content`, each signal in its own unit). :func:`bode`
gives the Bode data of ``G`` (drawn by ``vadapt.experiments.beyond``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import control as ct
import numpy as np
from scipy.integrate import trapezoid

from vadapt.analysis.rlas import RLAS, rlas, theta_xc_readout
from vadapt.control.commands import Constant
from vadapt.errors import ModelError
from vadapt.models.validation import Array
from vadapt.sim.case import FailureCase
from vadapt.sim.simulate import simulate
from vadapt.sim.trajectory import NOT_GIVEN


@dataclass(frozen=True)
class CommandResponse:
    """The RLAS at one command level, driven by a command perturbation (module docstring); each
    output's name and unit (``e_<state>``: the state's, ``delta_ad_<input>``, ``u_<input>``: the input's)."""

    system: ct.StateSpace
    model: RLAS
    outputs: tuple[str, ...]
    units: tuple[str, ...] = ()

    def rows(self, prefix: str) -> list[int]:
        """Output rows whose name starts with ``prefix`` (``"e_"``, ``"delta_ad_"``, ``"u_"``)."""
        return [i for i, name in enumerate(self.outputs) if name.startswith(prefix)]


def settled_gain_error(case: FailureCase, r_c, *, dt: float, t_settle: float = 120.0) -> Array:
    """``Theta_c = Theta(t) - Theta*`` (m x p) after holding ``r_c`` for ``t_settle`` s past the failures.

    fig 2-1's read-out (:func:`~vadapt.analysis.rlas.theta_xc_readout`), keeping the command and
    bias columns that the RLAS itself does not need.
    """
    horizon = t_settle + case.t_last
    ds = simulate(case.loop, Constant(r_c), list(case.failures), t_final=horizon, dt=dt,
                  save_every=max(1, round(horizon / dt)))  # fmt: skip
    return theta_xc_readout(case, ds)


def command_response(case: FailureCase, r_c, *, theta_c: Array) -> CommandResponse:
    """State space ``dr -> [e; delta_ad; u]`` about the equilibrium of ``r_c`` (states ``[dx_m; e; delta_a]``)
    after the case's failures."""
    loop, plant = case.loop, case.final_plant
    law = loop.law
    n, m, l = law.n, law.m, law.l
    theta_c = np.asarray(theta_c, dtype=float).reshape(m, law.p)
    model = rlas(case, r_c, theta_xc=theta_c[:, :n])
    BL = plant.B * plant.Lambda
    K = case.theta_star + theta_c
    Kx, Kr = K[:, :n], K[:, n : n + l]
    A = np.zeros((2 * n + m, 2 * n + m))
    A[:n, :n] = law.reference.A_m
    A[n : 2 * n, :n] = BL @ theta_c[:, :n]
    A[n:, n:] = model.matrix
    B = np.vstack([law.reference.B_m, BL @ theta_c[:, n : n + l], np.zeros((m, l))])
    Z = np.zeros((n, n))
    C = np.block([
        [Z, np.eye(n), np.zeros((n, m))],
        [Kx, Kx, np.eye(m)],
        [law.nominal.K_x + Kx, law.nominal.K_x + Kx, np.eye(m)],
    ])  # fmt: skip
    D = np.vstack([np.zeros((n, l)), Kr, law.nominal.K_r + Kr])
    names = (*[f"e_{s}" for s in loop.plant.state_names], *[f"delta_ad_{s}" for s in loop.plant.input_names],
             *[f"u_{s}" for s in loop.plant.input_names])  # fmt: skip
    plant = loop.plant
    units = (*plant.state_units, *plant.input_units, *plant.input_units)
    return CommandResponse(ct.ss(A, B, C, D), model, names, tuple(u or NOT_GIVEN for u in units))


def transient_spectrum(
    resp: CommandResponse, step: Array, omega: Array, *, command_bandwidth: float | None = None
) -> Array:
    """``|Y(jw)| = |(G(jw) - G(0)) F(jw) a| / w`` (output units x s) of the transient after a step ``a``.

    ``F = 1 / (1 + jw / command_bandwidth)`` shapes the step (a pilot's or a command filter's
    bandwidth, rad/s); ``None`` keeps the ideal step (``F = 1``). With ``F`` the transient is
    ``y(t) - G(0) a_F(t)``, the response less its quasi-static part (``G(0)`` times the shaped
    step ``a_F``), not ``y(t) - y(inf)`` (whose transform adds the filter's own lag
    ``-G(0) a / (command_bandwidth + jw)``). Rows: outputs; columns:
    ``omega`` (rad/s, all > 0).
    """
    a = np.atleast_1d(np.asarray(step, dtype=float))
    omega = np.asarray(omega, dtype=float)
    if omega.ndim != 1 or omega.size < 2 or not np.all(np.isfinite(omega) & (omega > 0)) or np.any(np.diff(omega) <= 0):
        raise ModelError("omega must be increasing finite frequencies > 0 (rad/s), at least two: the transient's "
                         "spectrum is infinite at 0 rad/s")  # fmt: skip
    if a.shape != (resp.system.ninputs,) or not np.all(np.isfinite(a)):
        raise ModelError(f"step = {a.tolist()} must be {resp.system.ninputs} finite command changes (command units)")
    G = ct.frequency_response(resp.system, omega).complex
    G0 = resp.system.dcgain().reshape(G.shape[0], G.shape[1])
    F = 1.0 if command_bandwidth is None else 1.0 / (1.0 + 1j * omega / command_bandwidth)
    return np.abs(np.einsum("ijw,j->iw", G - G0[:, :, None], a) * F) / omega


def default_grid(resp: CommandResponse, extra: Sequence[float] = (), points: int = 4000) -> Array:
    """Log grid (rad/s) from 1e-3 x the slowest to 1e2 x the fastest RLAS or reference mode or ``extra``."""
    eig = np.abs(np.linalg.eigvals(resp.system.A))
    eig = np.r_[eig[eig > 1e-9], np.asarray(extra, dtype=float)]
    return np.logspace(np.log10(eig.min()) - 3, np.log10(eig.max()) + 2, points)


def content(
    resp: CommandResponse,
    step: Array,
    *,
    actuator_bandwidth: float,
    structural_modes: Sequence[float],
    command_bandwidth: float | None = None,
    omega: Array | None = None,
) -> dict:
    """Predicted content of the transient after a step ``step`` of each output signal, one at a time.

    Per signal (``e_<state>``, ``delta_ad_<input>``, ``u_<input>``: :attr:`CommandResponse.outputs`):
    its ``unit``, the peak frequency of its spectrum (rad/s; NaN for a signal without a transient,
    whose levels are then -inf dB), its energy ``int y^2 dt = (1/pi)
    int |Y|^2 dw`` (Parseval) in ``energy_unit`` (the signal's unit squared times s), the fraction
    of that energy above ``actuator_bandwidth`` (rad/s; dimensionless) and the level at each
    structural-mode frequency (rad/s) relative to the signal's own peak (dB). Each signal is taken
    alone: states of different units (``alpha`` in rad, ``q`` in rad/s) are never summed.

    Returns
    -------
    dict
        Output name -> ``{"group": "e" | "delta_ad" | "u", "unit", "peak_frequency_rad_s", "energy",
        "energy_unit", "energy_fraction_above_bandwidth", "structural_level_db"}``.
    """
    modes = np.asarray(structural_modes, dtype=float).reshape(-1)
    if not (np.isfinite(actuator_bandwidth) and actuator_bandwidth > 0) or not np.all(np.isfinite(modes) & (modes > 0)):
        raise ModelError(f"actuator_bandwidth = {actuator_bandwidth!r} and structural_modes = {modes.tolist()} must "
                         "be finite frequencies > 0 (rad/s)")  # fmt: skip
    omega = default_grid(resp, [actuator_bandwidth, *modes]) if omega is None else np.asarray(omega, dtype=float)
    outside = modes[(modes < omega.min()) | (modes > omega.max())]
    if outside.size:  # np.interp would hold the grid's end value there: a level not computed
        raise ModelError(f"structural mode {outside[0]:g} rad/s lies outside the frequency grid "
                         f"[{omega.min():.4g}, {omega.max():.4g}] rad/s: widen omega, or leave it out for the "
                         "default grid")  # fmt: skip
    Y = transient_spectrum(resp, step, omega, command_bandwidth=command_bandwidth)
    units = resp.units or (NOT_GIVEN,) * len(resp.outputs)
    above = omega >= actuator_bandwidth
    out = {}
    for group in ("e", "delta_ad", "u"):
        for row in resp.rows(group + "_"):
            amp = Y[row]
            power = amp**2
            energy = trapezoid(power, omega) / np.pi
            above_energy = trapezoid(power[above], omega[above]) / np.pi
            quiet = not amp.max() > 0  # no transient at all: no peak, every level -inf dB
            levels = np.zeros(modes.size) if quiet else np.interp(modes, omega, amp) / amp.max()
            unit = units[row]
            out[resp.outputs[row]] = {
                "group": group,
                "unit": unit,
                "peak_frequency_rad_s": math.nan if quiet else float(omega[np.argmax(amp)]),
                "energy": float(energy),
                "energy_unit": _energy_unit(unit),
                "energy_fraction_above_bandwidth": float(above_energy / energy) if energy > 0 else 0.0,
                "structural_level_db": (
                    20 * np.log10(levels, where=levels > 0, out=np.full(modes.size, -np.inf))
                ).tolist(),
            }
    return out


def _energy_unit(unit: str) -> str:
    """The unit of ``int y^2 dt`` for a signal ``y`` in ``unit``."""
    if unit in ("1", "-"):
        return "s"
    return f"({unit})^2 s" if any(c in unit for c in "/* ") else f"{unit}^2 s"


def frequency_check(
    cases: Sequence[CommandResponse],
    step: Array,
    *,
    actuator_bandwidth: float,
    structural_modes: Sequence[float],
    command_bandwidth: float | None = None,
    threshold_db: float = -20.0,
    energy_limit: float = 0.05,
) -> dict:
    """Check a command envelope: one :class:`CommandResponse` per command level, steps up to
    ``step`` shaped by ``command_bandwidth`` (rad/s; :func:`transient_spectrum`).

    The actuator passes when, at every level, every ``u`` and ``delta_ad`` signal peaks below
    ``actuator_bandwidth`` (rad/s) with at most ``energy_limit`` of its transient energy above
    it. A structural mode (rad/s) is excited when an ``e``, ``delta_ad`` or ``u`` signal is within
    ``threshold_db`` of its own peak level there at some level. ``levels`` holds, per command
    level, :func:`content`'s signals under ``signals``.
    """
    rows = []
    for case in cases:
        c = content(case, step, actuator_bandwidth=actuator_bandwidth, structural_modes=structural_modes,
                    command_bandwidth=command_bandwidth)  # fmt: skip
        rows.append({"r_c": case.model.r_c.tolist(), "rlas_modes": [md.as_dict() for md in case.model.modes],
                     "signals": c})  # fmt: skip
    signals = [s for row in rows for s in row["signals"].values()]
    inputs = [s for s in signals if s["group"] in ("delta_ad", "u")]
    actuator_ok = all(not s["peak_frequency_rad_s"] >= actuator_bandwidth and  # NaN: no transient at all
                      s["energy_fraction_above_bandwidth"] <= energy_limit for s in inputs)  # fmt: skip
    structural = []
    for k, ws in enumerate(structural_modes):
        level = max(s["structural_level_db"][k] for s in signals)
        structural.append({"frequency_rad_s": float(ws), "max_level_db": level, "excited": bool(level > threshold_db)})
    return {"actuator_bandwidth_rad_s": float(actuator_bandwidth), "actuator_ok": bool(actuator_ok),
            "command_bandwidth_rad_s": command_bandwidth, "step": np.atleast_1d(step).tolist(),
            "threshold_db": threshold_db, "energy_limit": energy_limit, "structural": structural,
            "levels": rows}  # fmt: skip


def bode(case: CommandResponse, omega: Array, channel: int = 0) -> tuple[Array, Array]:
    """Bode data of every output from command ``channel``: magnitude (dB) and phase (deg), rows: outputs."""
    G = ct.frequency_response(case.system, np.asarray(omega, dtype=float)).complex[:, channel]
    return 20 * np.log10(np.abs(G) + 1e-300), np.degrees(np.unwrap(np.angle(G), axis=-1))
