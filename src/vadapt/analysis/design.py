"""Automated Gamma/Q synthesis against a modal specification over an uncertainty box (section 2.5).

The thesis designs ``Gamma`` and ``Q`` by hand with root loci of the RLAS (2.15) and iterates
``theta_xc`` by simulation (fig 2-1). Here both steps are automated:

1. every corner (or grid point) of an uncertainty box -- plant parameters, effectiveness
   ``lambda_delta`` and command level ``delta_c`` -- gives one RLAS (2.15);
2. the worst-case spec margin over the corners (:meth:`ModeSpec.margin`) is maximised over
   ``log10`` of the diagonals of ``Gamma_omega`` and ``Q`` by SciPy's differential evolution.
   ``Q = diag(10^q)`` is positive definite by construction and so is ``P`` (``A_m`` Hurwitz);
3. ``theta_xc`` is re-estimated at every corner by simulating the new design
   (:func:`vadapt.analysis.rlas.estimate_theta_xc`) and step 2 is repeated until the margin stops
   changing: fig 2-1's loop, run over the whole box;
4. :func:`verify_design` runs the verification procedure of 2.6 (:func:`~vadapt.analysis.rlas.verify`)
   on the worst corner and measures the dominant mode of the simulated response.

:func:`design_json` is the JSON-ready entry point for ``vadapt design SCENARIO --spec ... --json``.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import differential_evolution

from vadapt import progress
from vadapt.analysis.flying_qualities import FlyingQualitiesSpec, check_applies, select_modes
from vadapt.analysis.modes import Mode, modal_table
from vadapt.analysis.rlas import estimate_theta_xc, rlas, verify
from vadapt.control.law import adaptive_law
from vadapt.errors import ScenarioError
from vadapt.models.validation import Array
from vadapt.plants.failures import ParameterChange
from vadapt.sim.case import FailureCase
from vadapt.sim.closed_loop import ClosedLoop, closed_loop


@dataclass(frozen=True)
class Corner:
    """One point of the uncertainty box: parameter values, the failure they make, a command."""

    values: dict[str, float]
    r_c: tuple[float, ...]
    failure: ParameterChange

    def case(self, loop: ClosedLoop) -> FailureCase:
        """``loop`` under this corner's failure."""
        return FailureCase(loop, (self.failure,))

    def as_dict(self) -> dict:
        """JSON-ready form."""
        return {"values": self.values, "r_c": list(self.r_c), "failure": self.failure.label}


@dataclass(frozen=True)
class UncertaintyBox:
    """Uncertainty ranges ``{name: (lo, hi)}``, command levels and the failure a point makes.

    ``failure(values)`` builds the :class:`ParameterChange` of one point; ``points`` values per
    range (2 = the corners only) are combined with every entry of ``commands`` (constant
    commands ``r_c``, one per level of the command envelope).
    """

    ranges: Mapping[str, tuple[float, float]]
    commands: Sequence[float | Sequence[float]]
    failure: Callable[[Mapping[str, float]], ParameterChange]
    points: int = 2

    def corners(self) -> list[Corner]:
        """Every grid point, commands varying fastest."""
        names = list(self.ranges)
        axes = [np.linspace(lo, hi, self.points) if hi > lo else [lo] for lo, hi in self.ranges.values()]
        out = []
        for combo in itertools.product(*axes):
            values = {k: float(v) for k, v in zip(names, combo, strict=True)}
            failure = self.failure(values)
            for r in self.commands:
                out.append(Corner(values, tuple(np.atleast_1d(np.asarray(r, dtype=float)).tolist()), failure))
        return out


def with_diagonal_gains(loop: ClosedLoop, gamma_diag: Array, q_diag: Array) -> ClosedLoop:
    """``loop`` with ``Gamma_omega = diag(gamma_diag)`` and ``Q = diag(q_diag)`` (``P`` re-solved)."""
    law = loop.law
    gains = replace(law.gains, Gamma_omega=np.diag(gamma_diag * law.gains.adapted), Q=np.diag(q_diag))
    return closed_loop(loop.plant, adaptive_law(law.reference, gains, law.nominal, law.saturation))


def corner_margins(
    loop: ClosedLoop, spec: FlyingQualitiesSpec, corners: Sequence[Corner], theta_xc: Sequence[Array]
) -> Array:
    """Spec margin of the RLAS (2.15) at each corner, with that corner's ``theta_xc``."""
    return np.array([spec.margin(_modes(loop, spec, c, th)) for c, th in zip(corners, theta_xc, strict=True)])


def _modes(loop: ClosedLoop, spec: FlyingQualitiesSpec, corner: Corner, theta_xc: Array) -> list[Mode]:
    """The modes ``spec`` judges of the RLAS (2.15) at ``corner`` (:func:`select_modes`)."""
    model = rlas(corner.case(loop), corner.r_c, theta_xc=theta_xc)
    return select_modes(spec, model.matrix, model.n, loop.plant.state_names, structural_zeros=model.structural_zeros)


def corner_theta_xc(loop: ClosedLoop, corners: Sequence[Corner], dt: float) -> list[Array]:
    """``theta_xc`` of each corner by the fig 2-1 iteration (:func:`estimate_theta_xc`, step ``dt`` s)."""
    return [estimate_theta_xc(c.case(loop), c.r_c, dt=dt, max_iter=3).theta_xc for c in corners]


@dataclass
class Design:
    """A synthesised design: the gains, the worst-case margin and where it occurs."""

    loop: ClosedLoop
    spec: FlyingQualitiesSpec
    corners: list[Corner]
    theta_xc: list[Array]
    margins: Array
    iterations: list[dict] = field(default_factory=list)
    chosen_pass: int = 0  # the pass (1-based, in ``iterations``) these gains come from

    @property
    def worst(self) -> int:
        """Index of the worst corner."""
        return int(np.argmin(self.margins))

    @property
    def margin(self) -> float:
        """Worst-case spec margin over the box (relative; > 0 means every corner meets the spec)."""
        return float(self.margins.min())

    @property
    def self_consistent(self) -> bool:
        """Whether the chosen pass's ``theta_xc`` update left the optimised margin unchanged (1e-3)."""
        k = self.chosen_pass
        if not k:
            return False
        it = self.iterations[k - 1]
        return bool(abs(it["margin"] - it["margin_optimised"]) < 1e-3)

    def as_dict(self) -> dict:
        """JSON-ready summary (units in the keys' descriptions: see ``units``)."""
        g = self.loop.law.gains
        k = self.worst
        c = self.corners[k]
        modes = _modes(self.loop, self.spec, c, self.theta_xc[k])
        return {
            "spec": self.spec.name,
            "Gamma_omega_diag": np.diag(g.Gamma_omega).tolist(),
            "Q_diag": np.diag(g.Q).tolist(),
            "P": self.loop.law.P.tolist(),
            "margin": self.margin,
            "worst_corner": c.as_dict() | {"index": k, "theta_xc": self.theta_xc[k].tolist()},
            "worst_modes": [md.as_dict() for md in modes],
            "binding_constraints": [
                f"mode {m.mode}: {m.limit}" for m in self.spec.margins(modes) if m.value <= self.margin + 1e-9
            ],
            "corners": [c.as_dict() | {"margin": float(m)} for c, m in zip(self.corners, self.margins, strict=True)],
            "iterations": self.iterations,
            "chosen_pass": self.chosen_pass,
            "theta_xc_self_consistent": self.self_consistent,
            "units": {
                "margin": "relative (dimensionless)",
                "omega_n": "rad/s",
                "tau": "s",
                "eigenvalue": "1/s",
                "r_c": "command units (rad)",
            },
        }


def synthesise(
    loop: ClosedLoop,
    spec: FlyingQualitiesSpec,
    box: UncertaintyBox,
    *,
    dt: float,
    log10_gamma: tuple[float, float] = (-1.0, 4.0),
    log10_q: tuple[float, float] = (-2.0, 2.0),
    iterate_theta_xc: bool = True,
    outer: int = 4,
    maxiter: int = 30,
    popsize: int = 8,
    seed: int = 0,
) -> Design:
    """Maximise the worst-case RLAS spec margin over ``box`` with diagonal ``Gamma_omega`` and ``Q``.

    ``log10_gamma`` and ``log10_q`` bound the decades searched. With ``iterate_theta_xc`` (fig
    2-1 over the box) the first pass uses the ``theta_xc`` of ``loop``'s own gains; after each
    pass ``theta_xc`` is re-estimated at every corner by simulation (step ``dt`` s) and the next
    pass starts from the previous best, until ``theta_xc`` is self-consistent (the margin with
    the re-estimated values within 1e-3 of the optimised one) or ``outer`` passes are done.
    Without it, ``theta_xc = 0`` (the first step of fig 2-1).

    The passes need not improve monotonically (the re-estimated ``theta_xc`` can move the
    margin either way), so the pass returned is the best *verified* one: the largest margin
    computed with the ``theta_xc`` re-estimated for that pass's gains, not the last pass.
    ``Design.iterations`` lists every pass and ``Design.chosen_pass`` says which was kept.
    """
    corners = box.corners()
    n, p = loop.law.n, loop.law.p
    bounds = [log10_gamma] * p + [log10_q] * n
    best = np.r_[np.log10(np.diag(loop.law.gains.Gamma_omega)), np.log10(np.diag(loop.law.gains.Q))]
    best = np.clip(best, [b[0] for b in bounds], [b[1] for b in bounds])
    theta = [np.zeros((loop.law.m, n)) for _ in corners]
    if iterate_theta_xc:
        theta = corner_theta_xc(loop, corners, dt)
    iterations: list[dict] = []
    chosen: Design | None = None
    passes = outer if iterate_theta_xc else 1
    bar = progress.start("design: differential evolution", total=passes * (maxiter + 1), unit="generations")
    for k in range(passes):

        def cost(x: Array, th: list[Array] = theta) -> float:
            trial = with_diagonal_gains(loop, 10.0 ** x[:p], 10.0 ** x[p:])
            margin = float(corner_margins(trial, spec, corners, th).min())
            return -margin if np.isfinite(margin) else 1e6  # an unusable design ranks last

        # the worst-case margin is a non-smooth max-min: no gradient polish after the search
        res = differential_evolution(cost, bounds, x0=best, seed=seed + k, maxiter=maxiter, popsize=popsize,
                                     tol=1e-6, polish=False, callback=bar.callback(f"pass {k + 1}"))  # fmt: skip
        best = res.x
        trial = with_diagonal_gains(loop, 10.0 ** best[:p], 10.0 ** best[p:])
        if iterate_theta_xc:
            theta = corner_theta_xc(trial, corners, dt)
        design = Design(trial, spec, corners, theta, corner_margins(trial, spec, corners, theta), chosen_pass=k + 1)
        iterations.append({"pass": k + 1, "margin_optimised": -float(res.fun), "margin": design.margin,
                           "evaluations": int(res.nfev), "log10_Gamma_omega": best[:p].tolist(),
                           "log10_Q": best[p:].tolist()})  # fmt: skip
        if chosen is None or design.margin > chosen.margin:
            chosen = design
        if abs(iterations[-1]["margin"] - iterations[-1]["margin_optimised"]) < 1e-3:
            break
    bar.close()
    chosen.iterations = iterations
    return chosen


def dominant_mode(e: Array, delta: Array, dt: float, near: complex) -> Mode | None:
    """Mode measured from sampled ``e`` and ``delta_a`` (rows: samples ``dt`` s apart).

    Fits ``z_{k+1} = F z_k`` to ``z = [e; delta_a]`` by least squares and returns the mode whose
    continuous eigenvalue ``log(eig F)/dt`` lies nearest ``near`` (the RLAS's slowest-decaying
    root): modes that have decayed out of the window cannot be measured, the slowest one can.
    Returns ``None`` when no mode can be measured (the response has decayed to zero or below
    rounding in the window, so the fit gives no finite non-zero eigenvalue).
    """
    z = np.hstack([e, delta])
    with np.errstate(divide="ignore", invalid="ignore"):
        F = np.linalg.lstsq(z[:-1], z[1:], rcond=None)[0].T
        lam = np.log(np.linalg.eigvals(F).astype(complex)) / dt
    lam = lam[np.isfinite(lam)]
    if lam.size == 0:
        return None
    lam = lam[np.argmin(np.abs(lam - complex(near.real, abs(near.imag))))]
    modes = modal_table(np.array([lam, np.conj(lam)]))
    return modes[0] if modes else None


def verify_design(design: Design, *, dt: float, t1: Sequence[float], window: float, fit: tuple[float, float]) -> dict:
    """Verification procedure (2.6) on the worst corner, plus the dominant mode measured in simulation.

    Returns the RLAS mismatch at each window start ``t1`` (s), the RLAS's slowest-decaying mode
    (the one still present late in the response), the mode measured from the simulated
    ``[e; delta_a]`` over ``fit = (t_a, t_b)`` s by :func:`dominant_mode` and the spec margin of each
    (``None`` for the measured mode when the response has decayed beyond measurement).
    """
    k = design.worst
    c = design.corners[k]
    case = c.case(design.loop)
    res = verify(case, c.r_c, t1=t1, window=window, dt=dt, theta_xc=design.theta_xc[k])
    model = res.rlas
    ds = res.trajectory
    theta_star = case.theta_star
    time = ds.time.values
    rows = (time >= fit[0]) & (time <= fit[1])
    e = (ds.x - ds.x_m).isel(scenario=0).values[rows]
    delta = np.einsum("tij,j->ti", ds.theta.isel(scenario=0).values[rows] - theta_star, model.omega_mc)
    predicted = min(model.modes, key=lambda md: -md.eigenvalue.real)
    measured = dominant_mode(e, delta, float(time[1] - time[0]), predicted.eigenvalue)
    return {
        "corner": c.as_dict(),
        "windows": res.as_dict()["windows"],
        "window_s": window,
        "predicted_dominant": predicted.as_dict(),
        "measured_dominant": None if measured is None else measured.as_dict(),
        "fit_window_s": list(fit),
        "predicted_margin": design.spec.margin([predicted]),
        "measured_margin": None if measured is None else design.spec.margin([measured]),
        "diverged": bool(ds.diverged[0]),
    }


_A_ENTRY = re.compile(r"^A\[(\d+),(\d+)\]$")


def failure_family(case: FailureCase) -> Callable[[Mapping[str, float]], ParameterChange]:
    """Uncertain versions of the case's final plant, for :class:`UncertaintyBox`.

    Parameter names: ``lambda_scale`` multiplies the failed ``Lambda``; ``A[i,j]`` (0-based) sets
    that entry of the failed ``A``. The failure happens at the last failure time (0 s if none).
    """
    base = case.final_plant
    time = case.t_last

    def failure(values: Mapping[str, float]) -> ParameterChange:
        A = base.A.copy()
        Lambda = base.Lambda * values.get("lambda_scale", 1.0)
        for name, v in values.items():
            hit = _A_ENTRY.match(name)
            if hit:
                A[int(hit[1]), int(hit[2])] = v
            elif name != "lambda_scale":
                raise ScenarioError(f"unknown uncertain parameter {name!r}; use 'lambda_scale' or 'A[i,j]'")
        label = ", ".join(f"{k}={v:g}" for k, v in values.items())
        return ParameterChange(time, A=A, Lambda=Lambda, f=base.f, d=base.d, label=label)

    return failure


def design_json(
    case: FailureCase,
    spec: FlyingQualitiesSpec,
    *,
    commands: Sequence[float | Sequence[float]],
    verify_t1: Sequence[float],
    verify_window: float,
    dt: float,
    name: str,
    ranges: Mapping[str, tuple[float, float]] | None = None,
    seed: int = 0,
    maxiter: int = 30,
) -> dict:
    """``vadapt design SCENARIO --spec ... --json``: synthesise, verify on the worst corner, as a dict.

    ``case`` is the scenario's closed loop under its failures; ``commands`` the
    constant command levels of the envelope (command units, e.g. ``[rlas] delta_c``);
    ``ranges`` (default: none) uses the names of :func:`failure_family`. The verification
    procedure (2.6) starts its windows of ``verify_window`` s at ``verify_t1`` (s), with the
    integration step ``dt`` (s); the dominant mode is fitted over the last window. ``name``
    labels the result (``"scenario"``).
    """
    check_applies(spec, case.loop.plant.state_names)
    box = UncertaintyBox(dict(ranges or {"lambda_scale": (1.0, 1.0)}), list(commands),
                         failure_family(case))  # fmt: skip
    design = synthesise(case.loop, spec, box, dt=dt, seed=seed, maxiter=maxiter)
    t1 = list(verify_t1)
    w = float(verify_window)
    check = verify_design(design, dt=dt, t1=t1, window=w, fit=(max(t1), max(t1) + w))
    return {"scenario": name, "design": design.as_dict(), "verification": check,
            "verdict": design_verdict(design, check)}  # fmt: skip


def design_verdict(design: Design, check: dict) -> dict:
    """PASS when every corner's RLAS meets the spec and the simulated worst corner confirms it.

    ``check`` is :func:`verify_design`'s result. Returns ``{"pass": bool, "reason": str}``; the
    reason names the first requirement that fails: a negative worst-case RLAS margin (with its
    binding constraint), a diverged simulation, or a negative margin of the mode measured in
    simulation.
    """
    if design.margin < 0:
        c = design.corners[design.worst]
        modes = _modes(design.loop, design.spec, c, design.theta_xc[design.worst])
        binding = min(design.spec.margins(modes), key=lambda m: m.value)
        return {"pass": False, "reason": (
            f"no design found meets {design.spec.name}: best worst-case margin {design.margin:+.3f} (-) "
            f"at corner {c.failure.label}, r_c = {list(c.r_c)}, binding '{binding.limit}'"
        )}  # fmt: skip
    if check["diverged"]:
        return {"pass": False, "reason": "the simulation of the worst corner diverged"}
    measured = check["measured_margin"]
    if measured is None:
        return {"pass": True, "reason": (
            f"every corner meets {design.spec.name}: worst-case margin {design.margin:+.3f} (-); the response "
            f"had decayed below measurement in the fit window {check['fit_window_s']} s, so no mode was measured"
        )}  # fmt: skip
    if measured < 0:
        return {"pass": False, "reason": (
            f"the RLAS meets {design.spec.name} (margin {design.margin:+.3f}) but the mode measured in "
            f"simulation does not (margin {check['measured_margin']:+.3f})"
        )}  # fmt: skip
    return {"pass": True, "reason": (
        f"every corner meets {design.spec.name}: worst-case margin {design.margin:+.3f} (-), "
        f"measured in simulation {measured:+.3f} (-)"
    )}  # fmt: skip
