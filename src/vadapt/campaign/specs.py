"""Named specifications a campaign scenario is judged by, each with a robustness value.

A specification maps one simulated scenario (a :class:`Trace`) to a robustness value:
positive when it is met, negative when it is violated, its size the margin (in the units of
:attr:`Spec.units`). A scenario passes a spec when its robustness is > 0; 0 is the boundary and
counts as a failure. Kinds (TOML ``[specs.NAME] kind = ...``, docs/campaigns.md):

- ``envelope``: ``|signal| < bound`` from ``t_fail + delay`` on (until ``t_fail + until``)
- ``peak_error``: peak of ``||x - x_m||_2`` after the failure below ``bound``
- ``reconverge``: ``|signal|`` back below ``tolerance`` for good within ``within`` s of the failure,
  in the window up to the next command change (:mod:`vadapt.analysis.reconvergence`)
- ``saturation``: fraction of time saturated after the failure at most ``max_fraction``
- ``divergence``: the state stays below the scenario's divergence bound
- ``rlas``: the RLAS (2.15) modes meet a flying-qualities spec (vadapt.analysis.flying_qualities)
- ``margin``: the predicted time-delay margin at the plant input exceeds ``required_s``
  (vadapt.analysis.margins)
- ``stl``: a signal temporal logic formula monitored with rtamt (discrete time)

Signals (sampled every ``run.sample_dt`` s): ``e_<state>`` (= x - x_m), ``x_<state>``,
``xm_<state>``, ``u_<input>``, ``uc_<input>``, ``r_<command>`` and ``e_norm`` (= ||x - x_m||_2).
After a divergence every signal is held at the scenario's divergence bound, so a diverged
scenario violates every bound on a signal.
"""

from __future__ import annotations

import logging
import math
import re
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import xarray as xr

from vadapt.analysis.flying_qualities import get_spec, select_modes, spec_for
from vadapt.analysis.reconvergence import next_command_change, reconvergence
from vadapt.analysis.rlas import choose_theta_xc, estimate_theta_xc_batch, rlas
from vadapt.campaign import CampaignError, Table
from vadapt.errors import VadaptError
from vadapt.scenario import Scenario
from vadapt.strict_json import dumps

if TYPE_CHECKING:
    from vadapt.analysis.margins import LoopMargins


@dataclass(frozen=True)
class Trace:
    """One simulated scenario as the specs see it (times in s)."""

    scenario: Scenario
    time: np.ndarray
    signals: dict[str, np.ndarray]
    t_fail: float
    t_final: float
    t_diverged: float
    error_rms: float
    error_max: float
    error_final: float
    saturated_fraction: float
    peak_state: float
    divergence_bound: float

    @property
    def diverged(self) -> bool:
        """True if the scenario diverged (``t_diverged`` is then its time, s)."""
        return bool(np.isfinite(self.t_diverged))


def _families(scenario: Scenario) -> dict[str, tuple[str, ...]]:
    """Signal prefix -> the names it is followed by."""
    states, inputs = scenario.loop.plant.state_names, scenario.loop.plant.input_names
    return {"e": states, "x": states, "xm": states, "u": inputs, "uc": inputs, "r": scenario.loop.command_names}


def signal_names(scenario: Scenario) -> list[str]:
    """The signal names specs and STL formulas may use for ``scenario``."""
    return [*(f"{p}_{name}" for p, names in _families(scenario).items() for name in names), "e_norm"]


def signal_units(scenario: Scenario) -> dict[str, str]:
    """The unit of each signal of :func:`signal_names` ("" where the scenario gives none)."""
    from vadapt.sim.trajectory import norm_unit

    plant, ref = scenario.loop.plant, scenario.loop.law.reference
    units = {"e": plant.state_units, "x": plant.state_units, "xm": plant.state_units, "u": plant.input_units,
             "uc": plant.input_units, "r": ref.command_units}  # fmt: skip
    out = {f"{p}_{name}": u
           for p, names in _families(scenario).items() for name, u in zip(names, units[p], strict=True)}  # fmt: skip
    return out | {"e_norm": norm_unit(plant.state_names, plant.state_units)}


def traces(ds: xr.Dataset, scenarios: Sequence[Scenario]) -> list[Trace]:
    """Split a simulation of ``scenarios`` into one :class:`Trace` each.

    The signals are computed for the whole batch at once (NaN samples after a divergence held at
    each scenario's divergence bound); each trace's signals are views of those arrays. A
    ``save="metrics"`` run gives traces without samples (no signal values, ``peak_state`` NaN),
    which only the specs that read metrics (``Spec.samples`` false) take."""
    if "x" in ds:
        time = ds.time.values
        # the arrays once (each ``ds.x`` builds a DataArray: 0.25 ms, eleven times per scenario)
        X, XM, U, UC, R = (ds[k].values for k in ("x", "x_m", "u", "u_c", "r"))
    else:
        b, lay = len(scenarios), scenarios[0].loop.layout
        time = np.zeros(0)
        X = XM = np.zeros((b, 0, lay.n))
        U = UC = np.zeros((b, 0, lay.m))
        R = np.zeros((b, 0, lay.l))
    col = {k: ds[k].values for k in ("t_diverged", "metrics_from", "error_max", "error_rms", "error_final",
                                     "saturated_fraction")}  # fmt: skip
    t_final = float(ds.attrs["t_final_s"])
    bound = np.array([sc.divergence_bound for sc in scenarios], dtype=float)
    t_div, error_max = col["t_diverged"], col["error_max"]
    # x and x_m are strided views of the whole saved state, (scenario, time, state) with few states:
    # x - x_m one state at a time into contiguous (scenario, time) rows, the sums of squares over
    # the states as the outer axis (2x and 5x faster than over the short last axis)
    E = np.empty((X.shape[2], *X.shape[:2]))
    for j in range(X.shape[2]):
        np.subtract(X[..., j], XM[..., j], out=E[j])
    e_norm = np.sqrt(np.einsum("sbt,sbt->bt", E, E))
    Xs = X.transpose(2, 0, 1)
    with np.errstate(invalid="ignore"):
        peak = np.sqrt(np.nanmax(np.einsum("sbt,sbt->bt", Xs, Xs), axis=1, initial=0.0))
    if not time.size:
        peak[:] = np.nan
    held = {"e": E.transpose(1, 2, 0), "x": X, "xm": XM, "u": U, "uc": UC, "r": R, "e_norm": e_norm}
    # the scenarios with NaN samples (after a divergence): a NaN in x or x_m is one in e_norm
    nan_rows = np.isnan(e_norm).any(axis=1)
    for a in (U, UC, R):
        nan_rows |= np.isnan(a).any(axis=(1, 2))
    gone = np.flatnonzero(nan_rows)
    if gone.size:
        for p, a in held.items():
            a = held[p] = np.array(a)
            part = a[gone]
            a[gone] = np.where(np.isnan(part), bound[gone].reshape((-1,) + (1,) * (a.ndim - 1)), part)
    e_norm = held["e_norm"]
    error_max = np.where(np.isfinite(t_div), np.maximum(error_max, bound), error_max)
    saturated = col["saturated_fraction"].max(axis=1, initial=0.0)

    def by_name(scenario: Scenario) -> dict[str, np.ndarray]:  # signal name -> its (scenario, time) array
        return {f"{p}_{name}": held[p][:, :, j] for p, names in _families(scenario).items()
                for j, name in enumerate(names)} | {"e_norm": e_norm}  # fmt: skip

    first = by_name(scenarios[0]) if scenarios else {}
    columns = (col["metrics_from"], t_div, col["error_rms"], error_max, col["error_final"], saturated, peak, bound)
    out = []
    for b, (sc, (t_fail, t_d, rms, e_max, e_final, sat, p, bd)) in enumerate(
        zip(scenarios, zip(*(c.tolist() for c in columns), strict=True), strict=True)
    ):
        arrays = first if sc.loop is scenarios[0].loop else by_name(sc)
        out.append(Trace(scenario=sc, time=time, signals={k: a[b] for k, a in arrays.items()}, t_fail=t_fail,
                         t_final=t_final, t_diverged=t_d, error_rms=rms, error_max=e_max, error_final=e_final,
                         saturated_fraction=sat, peak_state=p, divergence_bound=bd))  # fmt: skip
    return out


def _stacked(traces: Sequence[Trace], signal: str) -> np.ndarray | None:
    """``(traces, samples)`` of ``signal``, or None if the traces' times differ."""
    time = traces[0].time
    if any(t.time is not time and not np.array_equal(t.time, time) for t in traces):
        return None
    return np.stack([t.signals[signal] for t in traces])


@dataclass(frozen=True)
class Evaluation:
    """A spec's robustness for one scenario and a one-line detail (JSON for ``rlas``)."""

    robustness: float
    detail: str = ""


@dataclass(frozen=True)
class Spec:
    """Base of the specifications: a name, a kind, a unit of robustness."""

    name: str
    kind: ClassVar[str] = ""
    units: ClassVar[str] = ""
    samples: ClassVar[bool] = True  # reads the trace's sampled signals (or peak_state), not only its metrics

    def evaluate(self, trace: Trace) -> Evaluation:
        """Robustness of ``trace`` (> 0: met)."""
        raise NotImplementedError

    def evaluate_many(self, traces: Sequence[Trace]) -> list[Evaluation]:
        """:meth:`evaluate` of each trace (a spec may do the whole batch at once)."""
        return [self.evaluate(t) for t in traces]

    def describe(self) -> str:
        """One line saying what the spec requires, with units."""
        raise NotImplementedError

    def units_for(self, signal_units: dict[str, str]) -> str:
        """The unit of the robustness, given the campaign's :func:`signal_units`."""
        return self.units


def _signal(t: Table, signals: Sequence[str]) -> str:
    name = t.get("signal", "e_norm", kind=str)
    if name not in signals:
        raise CampaignError(f"key '{t.key('signal')}' = {name!r} is not a signal; use one of {', '.join(signals)}")
    return name


def _positive(t: Table, key: str, default: float | None = None) -> float:
    value = t.get(key, default, kind=float)
    if value is None:
        raise CampaignError(f"key '{t.key(key)}' is required (a number)")
    if not (math.isfinite(value) and value > 0):
        raise CampaignError(f"key '{t.key(key)}' = {value!r} must be a finite number > 0")
    return value


@dataclass(frozen=True)
class Envelope(Spec):
    """``|signal| < bound`` on ``[t_fail + delay, t_fail + until]`` (``until`` default: the horizon)."""

    signal: str = "e_norm"
    bound: float = 0.05
    delay: float = 0.0
    until: float = math.inf
    kind: ClassVar[str] = "envelope"
    units: ClassVar[str] = "units of the signal"

    def units_for(self, signal_units: dict[str, str]) -> str:
        """The signal's unit."""
        return signal_units.get(self.signal) or f"units of {self.signal}"

    @classmethod
    def from_table(cls, name: str, t: Table, signals: Sequence[str]) -> Envelope:
        """Read ``signal``, ``bound``, ``delay`` (s), ``until`` (s)."""
        spec = cls(name, _signal(t, signals), _positive(t, "bound"), t.get("delay", 0.0, kind=float),
                   t.get("until", math.inf, kind=float))  # fmt: skip
        if spec.delay < 0 or not spec.until > spec.delay:
            raise CampaignError(
                f"key '{t.key('until')}' = {spec.until:g} s must be after '{t.key('delay')}' = {spec.delay:g} s >= 0"
            )
        return spec

    def _cut(self, trace: Trace, e: Evaluation) -> Evaluation:
        """``e`` judged on the simulated part of a window that a finite ``until`` ends after the
        horizon: a violation there is a violation (``e``, with the cut said), a pass is not
        verified (NaN: the rest of the window was not simulated)."""
        end = trace.t_fail + self.until
        if not (math.isfinite(end) and end > trace.t_final + 1e-9):
            return e
        cut = f"the window ends at t = {end:g} s, after the horizon {trace.t_final:g} s"
        if e.robustness < 0:
            return Evaluation(e.robustness, f"{e.detail} (violated before the horizon; {cut})")
        return Evaluation(math.nan, f"not verified: {cut}: raise simulation.t_final or lower until")

    def evaluate(self, trace: Trace) -> Evaluation:
        """``bound - max |signal|`` over the window (where it ends after the horizon: over its simulated
        part if that violates the bound, else NaN, not verified)."""
        t = trace.time - trace.t_fail
        window = (t >= self.delay - 1e-9) & (t <= self.until + 1e-9)
        if not window.any():
            return Evaluation(math.nan, f"window starts after the horizon {trace.t_final:g} s")
        s = np.abs(trace.signals[self.signal][window])
        k = int(np.argmax(s))
        e = Evaluation(
            self.bound - float(s[k]), f"max |{self.signal}| = {s[k]:.4g} at t = {trace.time[window][k]:.2f} s"
        )
        return self._cut(trace, e)

    def evaluate_many(self, traces: Sequence[Trace]) -> list[Evaluation]:
        """:meth:`evaluate` of every trace at once (one masked maximum over the stacked signals)."""
        sig = _stacked(traces, self.signal) if traces else None
        if sig is None:
            return [self.evaluate(t) for t in traces]
        time = traces[0].time
        t = time[None, :] - np.array([tr.t_fail for tr in traces])[:, None]
        window = (t >= self.delay - 1e-9) & (t <= self.until + 1e-9)
        s = np.where(window, np.abs(sig), -np.inf)
        k = np.argmax(s, axis=1)
        peak, at, inside = s[np.arange(len(traces)), k].tolist(), time[k].tolist(), window.any(axis=1).tolist()
        out = [Evaluation(self.bound - v, f"max |{self.signal}| = {v:.4g} at t = {t:.2f} s")
               if w else Evaluation(math.nan, f"window starts after the horizon {tr.t_final:g} s")
               for v, t, w, tr in zip(peak, at, inside, traces, strict=True)]  # fmt: skip
        return [self._cut(tr, e) for tr, e in zip(traces, out, strict=True)]

    def describe(self) -> str:
        """One line."""
        end = "" if math.isinf(self.until) else f" until t_fail + {self.until:g} s"
        return f"|{self.signal}| < {self.bound:g} from t_fail + {self.delay:g} s{end}"


@dataclass(frozen=True)
class PeakError(Spec):
    """Peak of ``||x - x_m||_2`` after the failure (every step, not only samples) below ``bound``."""

    bound: float = 1.0
    kind: ClassVar[str] = "peak_error"
    samples: ClassVar[bool] = False
    units: ClassVar[str] = "units of x"

    def units_for(self, signal_units: dict[str, str]) -> str:
        """The unit of ``||x - x_m||_2``."""
        return signal_units["e_norm"]

    @classmethod
    def from_table(cls, name: str, t: Table, signals: Sequence[str]) -> PeakError:
        """Read ``bound``."""
        return cls(name, _positive(t, "bound"))

    def evaluate(self, trace: Trace) -> Evaluation:
        """``bound - peak ||e||``."""
        return Evaluation(self.bound - trace.error_max, f"peak ||e|| = {trace.error_max:.4g}")

    def describe(self) -> str:
        """One line."""
        return f"peak ||x - x_m||_2 after the failure < {self.bound:g}"


@dataclass(frozen=True)
class Reconverge(Spec):
    """``|signal|`` below ``tolerance`` for good within ``within`` s of the failure, judged in the
    window from the failure to the next command change (:mod:`vadapt.analysis.reconvergence`)."""

    signal: str = "e_norm"
    tolerance: float = 0.05
    within: float = 10.0
    kind: ClassVar[str] = "reconverge"
    units: ClassVar[str] = "s"

    @classmethod
    def from_table(cls, name: str, t: Table, signals: Sequence[str]) -> Reconverge:
        """Read ``signal``, ``tolerance``, ``within`` (s)."""
        return cls(name, _signal(t, signals), _positive(t, "tolerance"), _positive(t, "within"))

    def evaluate(self, trace: Trace) -> Evaluation:
        """``within - t_reconverge``; not back before the window ends: ``within - window`` (<= 0),
        or, where the window is shorter than ``within``, not verified (NaN: it may yet be back in
        time; the detail says so).

        The window runs from the failure to the first later change of the scenario's command
        (the horizon if none), so the transients of later command steps do not count.
        """
        sc = trace.scenario
        schedule = sc.command.to_schedule(trace.t_final, sc.loop.law.l)
        t_next = next_command_change(schedule, trace.t_fail, trace.t_final)
        rc = reconvergence(trace.time, trace.signals[self.signal], trace.t_fail, self.tolerance, t_next)
        window = f"window {trace.t_fail:g}-{t_next:g} s, to the next command change"
        if np.isinf(rc.time):
            if t_next - trace.t_fail < self.within - 1e-9:  # it may yet be back in time: undecided
                return Evaluation(math.nan, f"not verified: not back within tolerance by t = {t_next:g} s, "
                                  f"{t_next - trace.t_fail:g} s after the failure, before within = {self.within:g} s "
                                  f"ends ({window}): lower within or move the next command change")  # fmt: skip
            return Evaluation(self.within - (t_next - trace.t_fail),
                              f"not back within tolerance by t = {t_next:g} s ({window})")  # fmt: skip
        return Evaluation(self.within - rc.time, f"t_reconverge = {rc.time:.2f} s ({window})")

    def describe(self) -> str:
        """One line."""
        return (f"|{self.signal}| < {self.tolerance:g} for good within {self.within:g} s of the failure "
                "(before the next command change)")  # fmt: skip


@dataclass(frozen=True)
class SaturationTime(Spec):
    """Fraction of steps saturated after the failure (worst input) at most ``max_fraction``."""

    max_fraction: float = 0.2
    kind: ClassVar[str] = "saturation"
    samples: ClassVar[bool] = False
    units: ClassVar[str] = "fraction of the time (0-1)"

    @classmethod
    def from_table(cls, name: str, t: Table, signals: Sequence[str]) -> SaturationTime:
        """Read ``max_fraction`` (0 to 1)."""
        value = t.require("max_fraction", kind=float)
        if not 0 <= value < 1:
            raise CampaignError(f"key '{t.key('max_fraction')}' = {value!r} must be in [0, 1)")
        return cls(name, value)

    def evaluate(self, trace: Trace) -> Evaluation:
        """``max_fraction - saturated fraction``."""
        return Evaluation(self.max_fraction - trace.saturated_fraction,
                          f"saturated {100 * trace.saturated_fraction:.1f} % of the time")  # fmt: skip

    def describe(self) -> str:
        """One line."""
        return f"saturated at most {100 * self.max_fraction:g} % of the time after the failure"


@dataclass(frozen=True)
class Divergence(Spec):
    """No divergence: ``log10(bound / max ||x||)`` decades of margin, or minus the horizon lost."""

    kind: ClassVar[str] = "divergence"
    units: ClassVar[str] = "decades (log10 bound / peak ||x||; < 0: horizon fraction lost)"

    @classmethod
    def from_table(cls, name: str, t: Table, signals: Sequence[str]) -> Divergence:
        """No keys."""
        return cls(name)

    def evaluate(self, trace: Trace) -> Evaluation:
        """> 0: decades between the peak ||x|| and the bound; < 0: -(t_final - t_diverged) / t_final."""
        if trace.diverged:
            return Evaluation(-(trace.t_final - trace.t_diverged) / trace.t_final,
                              f"diverged at t = {trace.t_diverged:.2f} s")  # fmt: skip
        margin = math.log10(trace.divergence_bound / max(trace.peak_state, 1e-300))
        return Evaluation(margin, f"peak ||x|| = {trace.peak_state:.4g}")

    def describe(self) -> str:
        """One line."""
        return "no divergence (||x|| stays below the scenario's divergence bound)"


class AtOperatingPoint(Spec):
    """Base of the specs judged at the RLAS operating point of each scenario (``rlas``, ``margin``;
    fields ``delta_c`` and ``theta_xc``): the operating points of a batch of traces are found
    together (:func:`_operating_points`), then each trace is judged at its own."""

    delta_c: float | None
    theta_xc: str

    def evaluate_many(self, traces: Sequence[Trace]) -> list[Evaluation]:
        """:meth:`evaluate` of every trace, the operating points iterated together."""
        points = _operating_points([t.scenario for t in traces], self.delta_c, self.theta_xc)
        return [self._judge(t.scenario, point) for t, point in zip(traces, points, strict=True)]

    def _judge(self, sc: Scenario, point: OperatingPoint | VadaptError) -> Evaluation:
        """The evaluation of scenario ``sc`` at its operating ``point`` (or the error finding it raised)."""
        raise NotImplementedError


@dataclass(frozen=True)
class RlasModes(AtOperatingPoint):
    """The RLAS (2.15) of the failed plant meets a flying-qualities spec.

    ``spec``, ``delta_c`` default to the scenario's ``[rlas]``; ``theta_xc = "auto"`` takes the
    scenario's ``rlas.theta_xc`` or else iterates it (fig 2-1), as ``vadapt rlas`` does;
    ``"zero"`` uses ``theta_xc = 0`` (fast).
    """

    spec: str | None = None
    delta_c: float | None = None
    theta_xc: str = "auto"
    kind: ClassVar[str] = "rlas"
    samples: ClassVar[bool] = False
    units: ClassVar[str] = "relative spec margin (dimensionless)"

    @classmethod
    def from_table(cls, name: str, t: Table, signals: Sequence[str]) -> RlasModes:
        """Read ``spec``, ``delta_c`` (rad), ``theta_xc``."""
        spec = cls(name, t.get("spec", None, kind=str), t.get("delta_c", None, kind=float),
                   t.get("theta_xc", "auto", kind=str))  # fmt: skip
        if spec.theta_xc not in ("auto", "zero"):
            raise CampaignError(f"key '{t.key('theta_xc')}' = {spec.theta_xc!r}; use 'auto' or 'zero'")
        if spec.spec is not None:
            try:
                get_spec(spec.spec, n_alpha=1.0)
            except VadaptError as exc:
                raise CampaignError(f"key '{t.key('spec')}': {exc}") from None
        return spec

    def evaluate(self, trace: Trace) -> Evaluation:
        """Smallest RLAS margin (:meth:`~vadapt.analysis.flying_qualities.ModeSpec.margins`, -); detail: JSON.

        An iterated ``theta_xc`` that did not converge, or whose run ends with an input saturated
        (the RLAS assumes inactive limits), leaves the spec not verified: robustness NaN, a failing
        verdict, and ``not_verified`` in the detail says why (the modes are those of a point the
        loop does not sit at). A run that diverged
        is a definite failure instead: the margin is capped at -1, as an unstable mode (a NaN
        would hide the scenario from a worst-case search, which ranks NaN best).

        The detail is the modal table; each mode's row carries its smallest margin (``None``: no
        limit of the spec applies to it).
        """
        return self.evaluate_many([trace])[0]

    def _judge(self, sc: Scenario, point: OperatingPoint | VadaptError) -> Evaluation:
        if isinstance(point, VadaptError):
            raise point
        dc, theta, info = point
        try:
            limits = spec_for(self.spec or sc.rlas.spec, sc.loop.plant.state_names, n_alpha=sc.rlas.n_alpha,
                              tau_max=sc.rlas.tau_max)  # fmt: skip
        except VadaptError as exc:
            raise CampaignError(f"spec {self.name!r}: {exc}") from None
        if limits is None:
            raise CampaignError(
                f"spec {self.name!r}: no flying-qualities spec applies to a loop with states "
                f"{', '.join(sc.loop.plant.state_names)}; set the spec's 'spec' key"
            )
        model = rlas(sc.case, dc, theta_xc=theta)
        modes = select_modes(limits, model.matrix, model.n, sc.loop.plant.state_names,
                             structural_zeros=model.structural_zeros)  # fmt: skip
        verdict = limits.check(modes)
        rows = [{k: v for k, v in md.as_dict().items() if k != "eigenvalue"} | {"margin": row["margin"]}
                for md, row in zip(modes, verdict["modes"], strict=True)]  # fmt: skip
        margin, extra = limits.margin(modes), {}
        if info.get("converged") is False:  # the modes of an unconverged theta_xc prove nothing: not verified
            extra = {"theta_xc_converged": False, "diverged": info["diverged"], "reason": info["reason"]}
        if info.get("saturated_inputs"):  # nor do those of a saturated operating point (the RLAS has no limits)
            extra["saturated_inputs"] = info["saturated_inputs"]
        if info.get("diverged"):  # a loop that does not hold the operating point fails: as an unstable mode
            margin = min(margin, -1.0)
        elif extra:
            extra["not_verified"] = _rlas_unverified(info)
            margin = math.nan
        detail = dumps({"spec": limits.name, "delta_c": dc, "modes": rows} | extra)
        return Evaluation(margin, detail)

    def describe(self) -> str:
        """One line."""
        return f"RLAS modes meet {self.spec or 'the scenario spec'} (theta_xc: {self.theta_xc})"


def _rlas_unverified(info: dict) -> str:
    """Why the RLAS modes at the operating point of ``info`` (:func:`choose_theta_xc`'s) verify nothing."""
    why = []
    if info.get("converged") is False:
        why.append("the theta_xc estimate (fig 2-1) did not converge")
    if info.get("saturated_inputs"):
        why.append(f"the run of the constant command ends with {', '.join(info['saturated_inputs'])} saturated "
                   "(the RLAS (2.15) assumes inactive limits: lower delta_c)")  # fmt: skip
    return "not verified: " + "; ".join(why)


OperatingPoint = tuple[list[float], np.ndarray, dict]  # delta_c (command units), theta_xc (m x n), information


def _operating_points(scenarios: Sequence[Scenario], delta_c: float | None,
                      theta_xc: str) -> list[OperatingPoint | VadaptError]:  # fmt: skip
    """The RLAS operating point of the ``rlas`` and ``margin`` specs for each scenario, or the
    error that finding it raised: the constant command (one value per channel; a single
    ``delta_c`` for one channel, else the scenario's) and theta_xc (``"zero"``, or the scenario's
    ``rlas.theta_xc`` else iterated, fig 2-1), with :func:`~vadapt.analysis.rlas.choose_theta_xc`'s
    information. The iterated ones run fig 2-1 together (one batched simulation per run:
    :func:`~vadapt.analysis.rlas.estimate_theta_xc_batch`, without the mode sensitivities, which
    no spec reads). The points of the last batch are kept (per thread) for the next spec that asks
    for the same scenarios (the same objects, held meanwhile), ``delta_c``, ``theta_xc`` and limits: a
    chunk with both an ``rlas`` and a ``margin`` spec iterates once."""
    from vadapt.limits import current

    key = (tuple(map(id, scenarios)), delta_c, theta_xc, current())
    last = getattr(_last_points, "value", None)
    if last is not None and last[0] == key:
        return last[2]
    out: list[OperatingPoint | VadaptError] = []
    iterate: list[int] = []
    for i, sc in enumerate(scenarios):
        dc = [delta_c] if delta_c is not None else list(sc.rlas.delta_c)
        if theta_xc == "zero":
            given, source = np.zeros((sc.loop.law.m, sc.loop.law.n)), "zero"
        else:
            given, source = sc.rlas.theta_xc, "scenario file"
        if given is None:
            iterate.append(i)
            out.append((dc, np.zeros(0), {}))
            continue
        try:
            out.append((dc, *choose_theta_xc(sc.case, dc, dt=sc.dt, given=given, source=source)))
        except VadaptError as exc:
            out.append(exc)
    estimates = estimate_theta_xc_batch([scenarios[i].case for i in iterate], [out[i][0] for i in iterate],
                                        dt=[scenarios[i].dt for i in iterate], sensitivity=False)  # fmt: skip
    for i, est in zip(iterate, estimates, strict=True):
        out[i] = est if isinstance(est, VadaptError) else (out[i][0], est.theta_xc, est.info())
    _last_points.value = (key, list(scenarios), out)  # the scenarios held: their ids stay theirs
    return out


_last_points = threading.local()  # _operating_points' last batch, per thread (a Dask worker may run several)


@dataclass(frozen=True)
class DelayMargin(AtOperatingPoint):
    """The predicted time-delay margin of the adaptive loop at the plant input is at least ``required_s``.

    Robustness: ``delay margin - required_s`` (s), the margin of the same delay at every input
    (``delay_margin_all_inputs_s``, :func:`~vadapt.analysis.margins.uniform_delay_margin`; a
    computational delay delays every input; for one input the loop's margin) of
    :func:`~vadapt.analysis.margins.predicted_margins` at the RLAS operating point of ``delta_c``
    (default: the scenario's ``[rlas] delta_c``); an undelayed loop that is unstable counts as a
    margin of 0 s. ``theta_xc`` as for ``rlas``. An operating point that saturates an input has
    no linear margin: robustness NaN, the reason in the detail. Where ``rank(B Lambda) < m`` leaves
    inputs free and the gains the loop converges to are not known (the fig 2-1 run for them did
    not converge), those inputs' limits are unchecked and the margin may be that of a loop whose
    limits are active: the spec is not verified (robustness NaN, a failing verdict; the detail
    starts with ``not verified:``, says why and gives the unchecked margin).
    """

    required_s: float = 0.0
    delta_c: float | None = None
    theta_xc: str = "auto"
    kind: ClassVar[str] = "margin"
    samples: ClassVar[bool] = False
    units: ClassVar[str] = "s"

    @classmethod
    def from_table(cls, name: str, t: Table, signals: Sequence[str]) -> DelayMargin:
        """Read ``required_s`` (s, >= 0), ``delta_c`` (command units), ``theta_xc``."""
        required = t.require("required_s", kind=float)
        if not (math.isfinite(required) and required >= 0):
            raise CampaignError(f"key '{t.key('required_s')}' = {required!r} must be a finite delay >= 0 s")
        spec = cls(name, required, t.get("delta_c", None, kind=float), t.get("theta_xc", "auto", kind=str))
        if spec.theta_xc not in ("auto", "zero"):
            raise CampaignError(f"key '{t.key('theta_xc')}' = {spec.theta_xc!r}; use 'auto' or 'zero'")
        return spec

    def evaluate(self, trace: Trace) -> Evaluation:
        """``delay margin - required_s`` (s); detail: the margin, its crossover and the phase margin.

        Where ``rank(B Lambda) < m`` leaves inputs free, their limits are checked at the gains
        the loop converges to (:func:`~vadapt.analysis.margins.converged_gains`), as ``vadapt
        margins`` does: those of the iteration when ``theta_xc`` is iterated, else (``"zero"``,
        or the scenario's ``rlas.theta_xc``) of a fig 2-1 run for them alone."""
        return self.evaluate_many([trace])[0]

    def evaluate_many(self, traces: Sequence[Trace]) -> list[Evaluation]:
        """:meth:`evaluate` of every trace, the operating points iterated together, and the fig
        2-1 runs for the converged gains where ``theta_xc`` is not iterated in one batch."""
        from vadapt.analysis.margins import converged_gains_batch

        scenarios = [t.scenario for t in traces]
        points = _operating_points(scenarios, self.delta_c, self.theta_xc)
        todo = [i for i, p in enumerate(points) if not isinstance(p, VadaptError) and "theta_end" not in p[2]]
        gains = converged_gains_batch([scenarios[i].case for i in todo], [points[i][0] for i in todo],
                                      dt=[scenarios[i].dt for i in todo])  # fmt: skip
        eq = dict(zip(todo, gains, strict=True))
        return [self._judge(sc, point, eq.get(i)) for i, (sc, point) in enumerate(zip(scenarios, points, strict=True))]

    def _judge(self, sc: Scenario, point: OperatingPoint | VadaptError,
               gains: tuple[np.ndarray | None, str] | VadaptError | None = None) -> Evaluation:  # fmt: skip
        """``point``'s evaluation; ``gains``: :func:`~vadapt.analysis.margins.converged_gains` where
        the point does not carry the iteration's ``theta_end``."""
        from vadapt.analysis.margins import predicted_margins

        try:
            if isinstance(point, VadaptError):
                raise point
            dc, theta, info = point
            if info.get("converged") is False:  # a margin about an unconverged theta_xc proves nothing
                return Evaluation(math.nan, "no predicted margin: the theta_xc estimate (fig 2-1) did not converge"
                                  + (" (the simulation diverged)" if info["diverged"] else ""))  # fmt: skip
            th_end, why = info.get("theta_end"), ""  # the fig 2-1 run's gains: the asymptote's commands
            if th_end is None and gains is not None:  # theta_xc not iterated: a run for the gains alone
                if isinstance(gains, VadaptError):
                    raise gains
                th_end, why = gains
            pred = predicted_margins(sc.case, dc, theta, theta_eq=None if th_end is None else np.array(th_end))
        except VadaptError as exc:
            return Evaluation(math.nan, f"no predicted margin: {exc}")
        mg = pred.adaptive
        found = _delay_detail(mg) if mg.stable else "undelayed loop unstable (margin 0 s)"
        if pred.saturation_note:  # free inputs whose limits were not checked: the margin may be of a clipped loop
            because = "; ".join(part for part in (why, pred.saturation_note) if part)
            return Evaluation(math.nan, f"not verified: {because} (unchecked: {found})")
        if not mg.stable:
            return Evaluation(-self.required_s, found)
        return Evaluation(float(mg.delay_margin_all_inputs_s) - self.required_s, found)

    def describe(self) -> str:
        """One line."""
        return f"predicted time-delay margin at the plant input >= {self.required_s:g} s (theta_xc: {self.theta_xc})"


def _delay_detail(mg: LoopMargins) -> str:
    """The delay margin the ``margin`` spec judges (the same delay at every input) and the loop-at-a-time
    one with the gain crossover that sets it (channel, rad/s, its phase margin in deg), with units."""

    def text(v: float) -> str:
        return f"{v:.4g} s" if np.isfinite(v) else "unbounded (no gain crossover)"

    worst = min(mg.crossovers, key=lambda c: c.delay_margin_s, default=None)
    at = "" if worst is None else (f" at {worst.channel}'s gain crossover {worst.frequency_rad_s:.4g} rad/s "
                                   f"(phase margin {worst.phase_margin_deg:.4g} deg there)")  # fmt: skip
    if mg.disk is None:  # one input: the same-delay margin is the loop's
        return f"delay margin {text(mg.delay_margin_s)}{at}"
    return (f"delay margin, same delay at every input {text(mg.delay_margin_all_inputs_s)}; loop at a time "
            f"{text(mg.delay_margin_s)}{at}")  # fmt: skip


class _QuietRtamt(logging.Filter):
    """Drops rtamt's warning about implicitly declared variables (checked here instead)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "implicitely declared" not in record.getMessage()


logging.getLogger().addFilter(_QuietRtamt())
_rtamt_cache = threading.local()  # parsed monitors, per thread (a Dask worker may run several)


@dataclass(frozen=True)
class Stl(Spec):
    """An STL formula over the signals, monitored offline by rtamt (discrete time).

    ``origin = "failure"`` (default) puts the formula's time 0 at the first failure (samples
    before it are dropped); ``"start"`` at the start of the simulation.
    """

    formula: str = ""
    origin: str = "failure"
    signals: tuple[str, ...] = field(default=(), repr=False)
    kind: ClassVar[str] = "stl"
    units: ClassVar[str] = "units of the formula's signals"

    def used_signals(self) -> list[str]:
        """The signals the formula names."""
        return [name for name in self.signals if re.search(rf"\b{re.escape(name)}\b", self.formula)]

    def units_for(self, signal_units: dict[str, str]) -> str:
        """The common unit of the signals the formula compares (rtamt's robustness is a signal minus
        a bound), else each signal's."""
        used = self.used_signals()
        units = {signal_units.get(name, "") for name in used}
        if len(units) == 1 and "" not in units:
            return units.pop()
        return "units of " + ", ".join(f"{n} ({signal_units.get(n) or '?'})" for n in used)

    @classmethod
    def from_table(cls, name: str, t: Table, signals: Sequence[str]) -> Stl:
        """Read ``formula``, ``origin``; parse the formula now."""
        spec = cls(name, t.require("formula", kind=str), t.get("origin", "failure", kind=str), tuple(signals))
        if spec.origin not in ("failure", "start"):
            raise CampaignError(f"key '{t.key('origin')}' = {spec.origin!r}; use 'failure' or 'start'")
        try:
            monitor = spec._monitor(1.0)
        except Exception as exc:  # rtamt raises plain exceptions for syntax errors
            message = " ".join(str(exc).split())
            raise CampaignError(f"key '{t.key('formula')}' is not valid STL: {message}") from None
        unknown = sorted(set(monitor.ast.vars) - set(signals) - {monitor.ast.out_var})
        if unknown:
            raise CampaignError(
                f"key '{t.key('formula')}' uses unknown signal {unknown[0]!r}; signals: {', '.join(signals)}"
            )
        return spec

    def _monitor(self, sample_dt: float):
        import rtamt

        monitor = rtamt.StlDiscreteTimeSpecification()
        for name in self.signals:
            monitor.declare_var(name, "float")
        monitor.spec = self.formula
        monitor.set_sampling_period(sample_dt, "s", 0.1)
        monitor.parse()
        return monitor

    def evaluate(self, trace: Trace) -> Evaluation:
        """rtamt's robustness at the origin."""
        dt = round(float(trace.time[1] - trace.time[0]), 12)
        monitors = _rtamt_cache.__dict__.setdefault("monitors", {})
        key = (self.formula, self.signals, dt)
        if key not in monitors:
            monitors[key] = self._monitor(dt)
        start = trace.t_fail if self.origin == "failure" else 0.0
        keep = trace.time >= start - 1e-9
        time = np.round(trace.time[keep] - trace.time[keep][0], 9)
        data = {"time": time.tolist()} | {k: v[keep].tolist() for k, v in trace.signals.items()}
        rob = float(monitors[key].evaluate(data)[0][1])
        return Evaluation(rob, f"robustness at t = {start:g} s")

    def evaluate_many(self, traces: Sequence[Trace]) -> list[Evaluation]:
        """The robustness of every trace: the formula evaluated on all of them at once, in NumPy,
        by rtamt's discrete-time semantics on rtamt's own parse of it (:func:`_stl_robustness`);
        the same numbers as :meth:`evaluate`, which takes about 4 ms per trace. Traces whose
        samples do not line up (other times, other lengths after the origin) go in groups; a
        formula with an operator :func:`_stl_robustness` does not cover goes trace by trace."""
        out: list[Evaluation | None] = [None] * len(traces)
        groups: dict[tuple, list[int]] = {}
        for i, tr in enumerate(traces):
            start = tr.t_fail if self.origin == "failure" else 0.0
            first = int(np.searchsorted(tr.time, start - 1e-9))
            dt = round(float(tr.time[1] - tr.time[0]), 12)
            groups.setdefault((first, tr.time.size, dt, start), []).append(i)
        for (first, _, dt, start), idx in groups.items():
            monitors = _rtamt_cache.__dict__.setdefault("monitors", {})
            key = (self.formula, self.signals, dt)
            if key not in monitors:
                monitors[key] = self._monitor(dt)
            used = set(monitors[key].ast.vars) & set(traces[idx[0]].signals)
            signals = {k: np.stack([traces[i].signals[k][first:] for i in idx]) for k in used}
            try:
                specs = monitors[key].ast.specs
                if len(specs) != 1:
                    raise _NotBatchedError
                rob = _stl_robustness(specs[0], signals, dt)
            except _NotBatchedError:
                for i in idx:
                    out[i] = self.evaluate(traces[i])
                continue
            for i, r in zip(idx, rob, strict=True):
                out[i] = Evaluation(float(r), f"robustness at t = {start:g} s")
        return out  # type: ignore[return-value]

    def describe(self) -> str:
        """One line."""
        return f"STL: {self.formula} (time 0 at the {'first failure' if self.origin == 'failure' else 'start'})"


class _NotBatchedError(Exception):
    """An STL operator :func:`_stl_robustness` does not evaluate (rtamt does, trace by trace)."""


def _stl_robustness(root, signals: dict[str, np.ndarray], dt: float) -> np.ndarray:
    """Robustness at time 0 of the formula ``root`` (rtamt's parsed AST) over a batch of traces
    ``signals`` (name -> (B, T) samples every ``dt`` s): rtamt's discrete-time offline semantics
    (rtamt.semantics.stl.discrete_time.offline), in NumPy. Predicates ``a < b`` give ``b - a``
    (``<=`` the same, ``>``/``>=`` ``a - b``; ``==``, ``!=`` are left to rtamt); ``not`` negates; ``and``/``or``
    are min/max; ``always``/``eventually`` without bounds the min/max over the rest of the
    trace; with bounds ``[a, b]`` the min/max over samples ``k + a .. k + b`` that exist (none:
    +inf/-inf). Each node is evaluated only on the samples its parent needs (time 0 for the root).
    """
    T = next(iter(signals.values())).shape[1]

    def steps(x) -> int:
        k = float(x) / dt
        if abs(k - round(k)) > 1e-9 * max(1.0, abs(k)):
            raise _NotBatchedError  # a bound not on the sampling grid: rtamt refuses it, so let it say why
        return round(k)

    def bounds(node) -> tuple[int, int]:
        if getattr(node, "begin_unit", "") or getattr(node, "end_unit", ""):
            raise _NotBatchedError  # explicit time units: left to rtamt
        return steps(node.begin), steps(node.end)

    def ev(node, lo: int, hi: int) -> np.ndarray:
        """Robustness at samples lo..hi (hi <= T - 1), shape (B, hi - lo + 1)."""
        kind = type(node).__name__
        ch = getattr(node, "children", [])
        if kind == "Variable":
            if getattr(node, "field", None) or node.var not in signals:
                raise _NotBatchedError
            return signals[node.var][:, lo : hi + 1]
        if kind == "Constant":
            return np.full((B, hi - lo + 1), float(node.val))
        if kind in _UNARY:  # (rtamt's unary nodes may list their operand twice)
            return _UNARY[kind](ev(ch[0], lo, hi))
        if kind in _BINARY:
            return _BINARY[kind](ev(ch[0], lo, hi), ev(ch[1], lo, hi))
        if kind == "Predicate":
            a, b = ev(ch[0], lo, hi), ev(ch[1], lo, hi)
            op = str(node.operator)
            if op in ("<", "<="):
                return b - a
            if op in (">", ">="):
                return a - b
            raise _NotBatchedError  # == and !=: rtamt's own semantics, trace by trace
        if kind in ("Always", "Eventually"):
            x = ev(ch[0], lo, T - 1)
            acc = (np.minimum if kind == "Always" else np.maximum).accumulate(x[:, ::-1], axis=1)[:, ::-1]
            return acc[:, : hi - lo + 1]
        if kind in ("TimedAlways", "TimedEventually"):
            a, b = bounds(node)
            fill = np.inf if kind == "TimedAlways" else -np.inf
            reduce = np.min if kind == "TimedAlways" else np.max
            start, stop = lo + a, min(hi + b, T - 1)
            out = np.full((B, hi - lo + 1), fill)
            if start > stop:
                return out
            x = ev(ch[0], start, stop)
            width = b - a + 1
            padded = np.concatenate([x, np.full((B, width - 1), fill)], axis=1)
            windows = np.lib.stride_tricks.sliding_window_view(padded, width, axis=1)
            got = reduce(windows, axis=2)[:, : hi - lo + 1]
            out[:, : got.shape[1]] = got
            return out
        raise _NotBatchedError

    B = next(iter(signals.values())).shape[0]
    return ev(root, 0, 0)[:, 0]


_UNARY = {"Abs": np.abs, "Sqrt": np.sqrt, "Exp": np.exp, "Neg": np.negative}
_BINARY = {
    "Pow": np.power, "Addition": np.add, "Subtraction": np.subtract, "Multiplication": np.multiply,
    "Division": np.divide, "Conjunction": np.minimum, "Disjunction": np.maximum,
    "Implies": lambda a, b: np.maximum(-a, b), "Iff": lambda a, b: -np.abs(a - b), "Xor": lambda a, b: np.abs(a - b),
}  # fmt: skip


KINDS: dict[str, type[Spec]] = {
    cls.kind: cls for cls in (Envelope, PeakError, Reconverge, SaturationTime, Divergence, RlasModes, DelayMargin, Stl)
}


def parse_specs(data: Any, signals: Sequence[str]) -> tuple[Spec, ...]:
    """Read the ``[specs]`` table (``[specs.NAME] kind = ...``); default: a ``divergence`` spec."""
    if data is None:
        return (Divergence("divergence"),)
    top = Table(data, "specs")
    if not top.data:
        raise CampaignError("key 'specs' is empty: give at least one [specs.NAME] table, or leave it out")
    out = []
    for name in top.data:
        if not name.replace("_", "").replace("-", "").isalnum():
            raise CampaignError(f"key 'specs.{name}': a spec name may use letters, digits, '_' and '-' only")
        t = Table(top.get(name, kind=dict), f"specs.{name}")
        kind = t.require("kind", kind=str)
        if kind not in KINDS:
            raise CampaignError(f"key '{t.key('kind')}' = {kind!r} is unknown; use one of {', '.join(KINDS)}")
        out.append(KINDS[kind].from_table(name, t, signals))
        t.done()
    return tuple(out)
