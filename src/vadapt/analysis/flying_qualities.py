"""Flying-qualities specifications for RLAS modes: MIL-F-8785C short period and lateral-directional.

Sources:

- ``thesis-3.10``: the thesis's (3.10), quoted as MIL-F-8785C Category A, Level 1:
  ``0.35 <= zeta <= 1.35``, ``0.653 <= omega_n <= 8.39 rad/s`` (the default).
- ``mil-f-8785c-{A,B,C}{1,2,3}`` and ``mil-f-8785c-<class>-{A,B,C}{1,2,3}``: short-period
  damping ratio limits of MIL-F-8785C Table IV (3.2.2.1.2) and frequency limits from the control
  anticipation parameter bounds of 3.2.2.1.1 (figs 1-3), ``omega_n^2 = CAP * n/alpha``, for a
  given load factor per radian ``n_alpha`` (g/rad), raised to the minimum frequencies the figures
  draw: Category A (fig 1) ``omega_n >= 1.0`` rad/s at Level 1 and 0.6 at Level 2, Category C
  (fig 3) 0.87 and 0.6 rad/s for classes I, II-C and IV, 0.7 and 0.4 for II-L and III; Category B
  (fig 2) has none. Without a class the higher (class I, II-C, IV) floor is held.
- ``mil-f-8785c-lat-<class>-{A,B,C}{1,2,3}`` (class ``I``, ``II-C``, ``II-L``, ``III`` or
  ``IV``): the lateral-directional requirements of MIL-F-8785C 3.3.1 (:class:`LateralSpec`):
  Dutch roll minimum ``zeta_d``, ``zeta_d omega_nd`` and ``omega_nd`` (3.3.1.1, Table VI),
  maximum roll-mode time constant ``tau_R`` (3.3.1.2, Table VII) and the minimum time to double
  amplitude of an unstable spiral (3.3.1.3, Table VIII). Table VI's raised damping floor when
  ``omega_nd^2 |phi/beta|_d > 20 (rad/s)^2`` and its carrier-approach row are not modelled.

Each named spec belongs to one axis and says which plant states it needs (``states``): the
short-period specs need ``alpha`` and ``q``, the lateral ones ``beta``, ``p`` and ``r``.
:func:`select_modes` refuses a spec whose states the loop does not have and, on a loop with
states of both axes (the chapter-5 transport), picks the modes of the spec's axis by their
eigenvectors: a mode belongs to the axis that holds more than half of the squared magnitude of
its eigenvector's plant-state part.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from vadapt.analysis.modes import ZERO_TOL, Mode, modal_table
from vadapt.errors import ScenarioError
from vadapt.models.validation import Array

# MIL-F-8785C Table IV: short-period damping ratio (min, max) by category and level.
_ZETA = {
    ("A", 1): (0.35, 1.30), ("B", 1): (0.30, 2.00), ("C", 1): (0.35, 1.30),
    ("A", 2): (0.25, 2.00), ("B", 2): (0.20, 2.00), ("C", 2): (0.25, 2.00),
    ("A", 3): (0.15, np.inf), ("B", 3): (0.15, np.inf), ("C", 3): (0.15, np.inf),
}  # fmt: skip
# MIL-F-8785C 3.2.2.1.1, figs 1-3: CAP = omega_n^2 / (n/alpha) bounds, 1/(s^2 g).
_CAP = {
    ("A", 1): (0.28, 3.6), ("B", 1): (0.085, 3.6), ("C", 1): (0.16, 3.6),
    ("A", 2): (0.16, 10.0), ("B", 2): (0.038, 10.0), ("C", 2): (0.096, 10.0),
    ("A", 3): (0.16, np.inf), ("B", 3): (0.038, np.inf), ("C", 3): (0.096, np.inf),
}  # fmt: skip
# MIL-F-8785C 3.2.2.1.1, figs 1 and 3: minimum short-period omega_n (rad/s) by category and level,
# (classes I, II-C, IV; classes II-L, III); fig 2 (Category B) and Level 3 have none.
_OMEGA_FLOOR = {("A", 1): (1.0, 1.0), ("A", 2): (0.6, 0.6), ("C", 1): (0.87, 0.7), ("C", 2): (0.6, 0.4)}
_FIGURE = {"A": "fig 1", "B": "fig 2", "C": "fig 3"}


SHORT_PERIOD_STATES = ("alpha", "q")
LATERAL_STATES = ("beta", "p", "r")
_AXIS_STATES = {SHORT_PERIOD_STATES: SHORT_PERIOD_STATES, LATERAL_STATES: (*LATERAL_STATES, "phi")}

# MIL-F-8785C Table VI (3.3.1.1): Dutch roll minima (zeta_d, zeta_d omega_nd [rad/s], omega_nd
# [rad/s]) by level, category and class; Level 3 has no zeta_d omega_nd floor.
_DUTCH_ROLL = {
    (1, "A", "I"): (0.19, 0.35, 1.0), (1, "A", "IV"): (0.19, 0.35, 1.0),
    (1, "A", "II-C"): (0.19, 0.35, 0.4), (1, "A", "II-L"): (0.19, 0.35, 0.4), (1, "A", "III"): (0.19, 0.35, 0.4),
    **{(1, "B", c): (0.08, 0.15, 0.4) for c in ("I", "II-C", "II-L", "III", "IV")},
    (1, "C", "I"): (0.08, 0.15, 1.0), (1, "C", "II-C"): (0.08, 0.15, 1.0), (1, "C", "IV"): (0.08, 0.15, 1.0),
    (1, "C", "II-L"): (0.08, 0.10, 0.4), (1, "C", "III"): (0.08, 0.10, 0.4),
    **{(2, k, c): (0.02, 0.05, 0.4) for k in "ABC" for c in ("I", "II-C", "II-L", "III", "IV")},
    **{(3, k, c): (0.0, 0.0, 0.4) for k in "ABC" for c in ("I", "II-C", "II-L", "III", "IV")},
}  # fmt: skip
# MIL-F-8785C Table VII (3.3.1.2): maximum roll-mode time constant tau_R [s], levels 1-3.
_ROLL_TAU = {
    ("A", "I"): (1.0, 1.4, 10.0), ("A", "IV"): (1.0, 1.4, 10.0),
    ("A", "II-C"): (1.4, 3.0, 10.0), ("A", "II-L"): (1.4, 3.0, 10.0), ("A", "III"): (1.4, 3.0, 10.0),
    **{("B", c): (1.4, 3.0, 10.0) for c in ("I", "II-C", "II-L", "III", "IV")},
    ("C", "I"): (1.0, 1.4, 10.0), ("C", "II-C"): (1.0, 1.4, 10.0), ("C", "IV"): (1.0, 1.4, 10.0),
    ("C", "II-L"): (1.4, 3.0, 10.0), ("C", "III"): (1.4, 3.0, 10.0),
}  # fmt: skip
# MIL-F-8785C Table VIII (3.3.1.3): minimum time to double amplitude of the spiral [s], levels 1-3.
_SPIRAL_T2 = {"A": (12.0, 8.0, 4.0), "B": (20.0, 8.0, 4.0), "C": (12.0, 8.0, 4.0)}
AIRPLANE_CLASSES = ("I", "II-C", "II-L", "III", "IV")


_DECAYS = f"decays (|lambda| >= {ZERO_TOL:g} 1/s)"


def _zero_reason(md: Mode) -> str:
    """Why a ``zero`` mode fails every spec, with units."""
    return (f"zero eigenvalue, |lambda| = {abs(md.eigenvalue):.3g} 1/s < {ZERO_TOL:g} 1/s, beyond the structural "
            "zero modes (m - rank(B Lambda)): a mode that does not decay")  # fmt: skip


class Margin(NamedTuple):
    """One constraint of a :class:`ModeSpec` on one mode and its relative margin (-, >= 0: met)."""

    mode: int  # index in the list of modes
    quantity: str  # "zeta", "omega_n", "tau", "stable"; lateral: also "zeta_omega_n", "t_double"
    limit: str  # the constraint in words, e.g. "zeta >= 0.35"
    value: float


@dataclass(frozen=True)
class ModeSpec:
    """Limits on oscillatory modes (``zeta``, ``omega_n`` rad/s) and first-order modes (``tau`` s).

    Lower limits are >= 0 (0: no lower limit), upper limits at least the lower ones and possibly
    ``inf`` (no upper limit, as in MIL-F-8785C level 3), ``tau_max`` > 0 or ``inf``.
    ``omega_min_why`` says where ``omega_min`` comes from (for MIL-F-8785C: the CAP bound or the
    figure's minimum frequency, whichever is higher); :meth:`check`'s reasons repeat it.
    """

    name: str
    zeta_min: float
    zeta_max: float
    omega_min: float
    omega_max: float
    tau_max: float = np.inf
    source: str = ""
    states: tuple[str, ...] = ()  # plant states the spec needs (empty: any loop, every mode)
    axis: str = ""  # the axis the states define, in words
    omega_min_why: str = ""  # where omega_min comes from, in words, when it is not plain

    def __post_init__(self) -> None:
        for lo, hi, what in ((self.zeta_min, self.zeta_max, "zeta"), (self.omega_min, self.omega_max, "omega_n")):
            if not (0 <= lo <= hi and np.isfinite(lo)):
                raise ScenarioError(f"spec {self.name!r}: {what} limits [{lo}, {hi}] need 0 <= min <= max (min finite)")
        if not self.tau_max > 0:
            raise ScenarioError(f"spec {self.name!r}: tau_max = {self.tau_max} s must be > 0 (inf: no limit)")

    def margins(self, modes: Sequence[Mode]) -> list[Margin]:
        """The relative margin of every constraint on every mode (dimensionless; >= 0: met).

        An oscillatory mode gives ``zeta / zeta_min - 1`` and ``1 - zeta / zeta_max``, and the
        same for ``omega_n``; ``zeta = -Re(lambda)/|lambda|`` keeps its sign for an unstable pair,
        so instability is a margin below -1. A first-order mode gives ``sigma tau_max - 1``, the
        margin of its decay rate ``sigma = -Re(lambda) = 1/tau`` to ``1/tau_max`` (an unstable
        root is below -1). An infinite upper limit or a zero lower limit is no constraint and
        gives no margin. A mode that no constraint keeps stable (a first-order mode with
        ``tau_max = inf``, an oscillatory one with ``zeta_min = 0``) gets the constraint
        ``stable`` with margin -1 when it is unstable (``Re(lambda) >= 0``) and none otherwise. A
        ``zero`` mode (:func:`select_modes`: a zero eigenvalue beyond the structural ones) gets
        ``stable`` with margin -1: it does not decay.
        """
        out: list[Margin] = []
        for k, md in enumerate(modes):
            if md.kind == "zero":
                out.append(Margin(k, "stable", _DECAYS, -1.0))
                continue
            if md.kind == "oscillatory":
                limits = (("zeta", md.zeta, self.zeta_min, self.zeta_max, ""),
                          ("omega_n", md.omega_n, self.omega_min, self.omega_max, " rad/s"))  # fmt: skip
                for what, value, lo, hi, unit in limits:
                    if lo > 0:
                        out.append(Margin(k, what, f"{what} >= {lo:.4g}{unit}", value / lo - 1.0))
                    if np.isfinite(hi):
                        out.append(Margin(k, what, f"{what} <= {hi:.4g}{unit}", 1.0 - value / hi))
                kept_stable = self.zeta_min > 0
            else:
                kept_stable = bool(np.isfinite(self.tau_max))
                if kept_stable:
                    sigma = -md.eigenvalue.real
                    out.append(Margin(k, "tau", f"tau <= {self.tau_max:g} s", sigma * self.tau_max - 1.0))
            if not (kept_stable or md.stable):
                out.append(Margin(k, "stable", "stable", -1.0))
        return out

    def margin(self, modes: Sequence[Mode]) -> float:
        """The smallest of :meth:`margins` (``inf`` if no constraint applies)."""
        return min((m.value for m in self.margins(modes)), default=np.inf)

    def check(self, modes: Sequence[Mode]) -> dict:
        """Verdict per mode and overall: ``{"name", "pass", "modes": [...]}``.

        A mode passes when all its :meth:`margins` are >= 0; each row also gives its smallest
        margin (``None`` if no constraint applies to it) and the reason in words.
        """
        margins = self.margins(modes)
        rows = []
        for k, md in enumerate(modes):
            mine = [m for m in margins if m.mode == k]
            met = {q: all(m.value >= 0 for m in mine if m.quantity == q) for q in ("zeta", "omega_n", "tau")}
            if md.kind == "zero":
                why = _zero_reason(md)
            elif not md.stable:
                why = "unstable"
            elif md.kind == "oscillatory":
                why = (
                    f"zeta {md.zeta:.3f} in [{self.zeta_min}, {self.zeta_max}]: {met['zeta']}; "
                    f"omega_n {md.omega_n:.3f} rad/s in [{self.omega_min:.3g}, "
                    f"{self.omega_max:.3g}]: {met['omega_n']}"
                    + (f" (lower limit: {self.omega_min_why})" if self.omega_min_why else "")
                )
            else:
                why = f"tau {md.tau:.3f} s <= {self.tau_max:g} s: {met['tau']}"
            ok = all(m.value >= 0 for m in mine)
            rows.append({"mode": md.as_dict(), "pass": ok, "margin": min((m.value for m in mine), default=None),
                         "reason": why})  # fmt: skip
        return {"name": self.name, "pass": all(r["pass"] for r in rows), "modes": rows}


def mil_f_8785c(category: str, level: int, n_alpha: float, airplane_class: str | None = None) -> ModeSpec:
    """MIL-F-8785C short-period limits for flight-phase ``category`` (A/B/C) and ``level`` (1-3).

    ``n_alpha`` is the steady normal load factor per unit angle of attack (g/rad). The lower
    frequency limit is the higher of the CAP bound ``sqrt(CAP_min n_alpha)`` (3.2.2.1.1) and the
    minimum frequency of figs 1 and 3 (Category A: 1.0 rad/s at Level 1, 0.6 at Level 2; Category
    C: 0.87 and 0.6 rad/s for ``airplane_class`` I, II-C and IV, 0.7 and 0.4 for II-L and III; none
    for Category B or Level 3). Without ``airplane_class`` the higher (class I, II-C, IV) floor is
    held, the conservative reading; a transport is class III.
    """
    key = (category.upper(), int(level))
    if key not in _ZETA:
        raise ScenarioError(f"no MIL-F-8785C limits for category {category!r}, level {level}")
    cls = None if airplane_class is None else airplane_class.upper()
    if cls is not None and cls not in AIRPLANE_CLASSES:
        raise ScenarioError(f"unknown airplane class {airplane_class!r}; use one of {', '.join(AIRPLANE_CLASSES)}")
    if not n_alpha > 0:
        raise ScenarioError(f"n_alpha = {n_alpha} g/rad must be > 0")
    z0, z1 = _ZETA[key]
    c0, c1 = _CAP[key]
    cap_omega = float(np.sqrt(c0 * n_alpha))
    floors = _OMEGA_FLOOR.get(key, (0.0, 0.0))
    floor = floors[1] if cls in ("II-L", "III") else floors[0]
    classes = ("every class" if floors[0] == floors[1] else f"class {cls}" if cls is not None
               else "classes I, II-C, IV; the higher floor, no class given")  # fmt: skip
    fig = _FIGURE[key[0]]
    if floor > cap_omega:
        why = (f"the Level {key[1]} minimum frequency {floor:g} rad/s of MIL-F-8785C {fig} ({classes}), "
               f"above the CAP bound {cap_omega:.4g} rad/s (CAP >= {c0:g} 1/(s^2 g) "
               f"at n/alpha = {n_alpha:g} g/rad)")  # fmt: skip
    else:
        why = (f"the CAP bound of MIL-F-8785C {fig}, CAP >= {c0:g} 1/(s^2 g) at n/alpha = {n_alpha:g} g/rad"
               + (f", above the minimum frequency {floor:g} rad/s ({classes})" if floor > 0 else ""))  # fmt: skip
    return ModeSpec(
        name=f"mil-f-8785c-{'' if cls is None else cls + '-'}{key[0]}{key[1]}",
        zeta_min=z0,
        zeta_max=z1,
        omega_min=max(cap_omega, floor),
        omega_max=float(np.sqrt(c1 * n_alpha)),
        source=f"MIL-F-8785C Table IV and 3.2.2.1.1 ({fig}), n/alpha = {n_alpha:g} g/rad"
        + ("" if cls is None else f", class {cls}"),
        states=SHORT_PERIOD_STATES,
        axis="short period",
        omega_min_why=why,
    )


THESIS_3_10 = ModeSpec(
    name="thesis-3.10",
    zeta_min=0.35,
    zeta_max=1.35,
    omega_min=0.653,
    omega_max=8.39,
    source="thesis (3.10): MIL-F-8785C Category A, Level 1, as printed",
    states=SHORT_PERIOD_STATES,
    axis="short period",
)


@dataclass(frozen=True)
class LateralSpec:
    """MIL-F-8785C lateral-directional requirements (3.3.1) on the lateral modes of a loop.

    The modes given to :meth:`margins` are those of the lateral axis (:func:`select_modes`).
    Each oscillatory mode is held to the Dutch roll minima (3.3.1.1, Table VI): ``zeta >=
    zeta_min``, ``zeta omega_n >= zeta_omega_min`` (rad/s), ``omega_n >= omega_min`` (rad/s).
    Of the first-order modes the fastest is the roll mode, held to ``tau <= tau_roll_max`` (s;
    3.3.1.2, Table VII), and the slowest (when there are two or more) the spiral, which may be
    stable or diverge with a time to double amplitude ``ln 2 / Re(lambda) >= t_double_min`` (s;
    3.3.1.3, Table VIII). Any other first-order mode must be stable.
    """

    name: str
    zeta_min: float
    zeta_omega_min: float
    omega_min: float
    tau_roll_max: float
    t_double_min: float
    source: str = ""
    states: tuple[str, ...] = LATERAL_STATES
    axis: str = "lateral-directional"

    def _roles(self, modes: Sequence[Mode]) -> dict[int, str]:
        """Mode index -> "dutch roll", "roll", "spiral", "other first-order" or "zero" (does not decay)."""
        roles = {k: "dutch roll" if md.kind == "oscillatory" else "zero" for k, md in enumerate(modes)
                 if md.kind in ("oscillatory", "zero")}  # fmt: skip
        real = sorted((k for k, md in enumerate(modes) if md.kind == "first_order"),
                      key=lambda k: -abs(modes[k].eigenvalue))  # fmt: skip
        for j, k in enumerate(real):
            roles[k] = "roll" if j == 0 else "spiral" if j == len(real) - 1 else "other first-order"
        return roles

    def margins(self, modes: Sequence[Mode]) -> list[Margin]:
        """Relative margin of every requirement on every lateral mode (dimensionless; >= 0: met)."""
        out: list[Margin] = []
        for k, role in sorted(self._roles(modes).items()):
            md = modes[k]
            sigma = -md.eigenvalue.real
            if role == "zero":
                out.append(Margin(k, "stable", _DECAYS, -1.0))
            elif role == "dutch roll":
                for what, value, lo, unit in (("zeta", md.zeta, self.zeta_min, ""),
                                              ("zeta_omega_n", md.zeta * md.omega_n, self.zeta_omega_min, " rad/s"),
                                              ("omega_n", md.omega_n, self.omega_min, " rad/s")):  # fmt: skip
                    if lo > 0:
                        out.append(Margin(k, what, f"Dutch roll {what} >= {lo:g}{unit}", value / lo - 1.0))
                if md.zeta < 0 and self.zeta_min == 0:
                    out.append(Margin(k, "stable", "Dutch roll stable", -1.0))
            elif role == "roll":
                out.append(Margin(k, "tau", f"roll mode tau <= {self.tau_roll_max:g} s",
                                  sigma * self.tau_roll_max - 1.0))  # fmt: skip
            elif role == "spiral":
                if sigma < 0:  # divergent spiral: time to double ln2/|sigma| against the minimum
                    out.append(Margin(k, "t_double", f"spiral time to double >= {self.t_double_min:g} s",
                                      np.log(2.0) / -sigma / self.t_double_min - 1.0))  # fmt: skip
            elif not md.stable:
                out.append(Margin(k, "stable", "stable", -1.0))
        return out

    def margin(self, modes: Sequence[Mode]) -> float:
        """The smallest of :meth:`margins` (``inf`` if no requirement applies)."""
        return min((m.value for m in self.margins(modes)), default=np.inf)

    def check(self, modes: Sequence[Mode]) -> dict:
        """Verdict per mode and overall, as :meth:`ModeSpec.check`; each row names the mode's role."""
        margins = self.margins(modes)
        roles = self._roles(modes)
        rows = []
        for k, md in enumerate(modes):
            mine = [m for m in margins if m.mode == k]
            ok = all(m.value >= 0 for m in mine)
            role = roles[k]
            if role == "zero":
                why = _zero_reason(md)
            elif role == "dutch roll":
                why = (f"Dutch roll: zeta {md.zeta:.3f} (>= {self.zeta_min:g}), zeta omega_n "
                       f"{md.zeta * md.omega_n:.3f} rad/s (>= {self.zeta_omega_min:g}), omega_n "
                       f"{md.omega_n:.3f} rad/s (>= {self.omega_min:g}): {ok}")  # fmt: skip
            elif role == "roll":
                why = f"roll mode: tau {md.tau:.3f} s (<= {self.tau_roll_max:g} s): {ok}"
            elif role == "spiral":
                why = ("spiral: stable" if md.stable else
                       f"spiral: time to double {np.log(2.0) / md.eigenvalue.real:.2f} s "
                       f"(>= {self.t_double_min:g} s): {ok}")  # fmt: skip
            else:
                why = "other first-order mode: " + ("stable" if md.stable else "unstable")
            rows.append({"mode": md.as_dict(), "pass": ok, "margin": min((m.value for m in mine), default=None),
                         "reason": why, "role": role})  # fmt: skip
        return {"name": self.name, "pass": all(r["pass"] for r in rows), "modes": rows}


def mil_f_8785c_lateral(airplane_class: str, category: str, level: int) -> LateralSpec:
    """MIL-F-8785C 3.3.1 lateral-directional limits for ``airplane_class`` (3.1.1: I, II-C, II-L,
    III, IV; II-C carrier-based, II-L land-based), flight-phase ``category`` (A/B/C) and
    ``level`` (1-3): Table VI (Dutch roll), Table VII (roll mode), Table VIII (spiral)."""
    cls, cat, lvl = airplane_class.upper(), category.upper(), int(level)
    if cls not in AIRPLANE_CLASSES or cat not in _SPIRAL_T2 or lvl not in (1, 2, 3):
        raise ScenarioError(
            f"no MIL-F-8785C lateral limits for class {airplane_class!r}, category {category!r}, level {level}; "
            f"use a class of {', '.join(AIRPLANE_CLASSES)}, category A, B or C and level 1, 2 or 3"
        )
    z, zw, w = _DUTCH_ROLL[(lvl, cat, cls)]
    return LateralSpec(
        name=f"mil-f-8785c-lat-{cls}-{cat}{lvl}",
        zeta_min=z, zeta_omega_min=zw, omega_min=w,
        tau_roll_max=_ROLL_TAU[(cat, cls)][lvl - 1],
        t_double_min=_SPIRAL_T2[cat][lvl - 1],
        source=f"MIL-F-8785C 3.3.1.1-3.3.1.3 (Tables VI-VIII), class {cls}, category {cat}, level {lvl}",
    )  # fmt: skip


FlyingQualitiesSpec = ModeSpec | LateralSpec


def select_modes(
    spec: FlyingQualitiesSpec, matrix: Array, n: int, state_names: Sequence[str], *, structural_zeros: int = 0
) -> list[Mode]:
    """The modes of ``matrix`` (an RLAS (2.15) or any linear system) that ``spec`` judges.

    ``n`` is the number of plant states, the first ``n`` rows of ``matrix``'s state, named
    ``state_names``. A spec without ``states`` judges every mode. Otherwise the loop must have
    the spec's states, or the spec is refused (:class:`~vadapt.errors.ScenarioError`); on a loop
    whose states all belong to the spec's axis every mode is judged, and on a loop with other
    states too only the modes whose eigenvector puts more than half of the squared magnitude of
    its plant-state part on the axis's states.

    ``structural_zeros`` of the zero eigenvalues (``|lambda| <`` :data:`~vadapt.analysis.modes.ZERO_TOL`)
    are left out: those ``matrix`` has by its structure (an RLAS: ``m - rank(B Lambda)``,
    :attr:`~vadapt.analysis.rlas.RLAS.structural_zeros`). Any further zero eigenvalue is a mode
    that does not decay; it is judged by every spec, whatever its axis, as a ``zero`` mode that
    fails it (:func:`~vadapt.analysis.modes.modal_table`).
    """
    eig, vec = np.linalg.eig(matrix)
    zeros = np.flatnonzero(np.abs(eig) < ZERO_TOL)
    extra = zeros[np.argsort(np.abs(eig[zeros]))][structural_zeros:]
    keep = np.abs(eig) >= ZERO_TOL
    if spec.states:
        names = list(state_names)
        check_applies(spec, names)
        axis = _AXIS_STATES.get(spec.states, spec.states)
        if not all(s in axis for s in names):
            on_axis = np.array([s in axis for s in names])
            part = np.abs(vec[:n]) ** 2
            keep &= part[on_axis].sum(axis=0) / np.maximum(part.sum(axis=0), np.finfo(float).tiny) > 0.5
    return modal_table(np.r_[eig[keep], eig[extra]], structural_zeros=0)


def check_applies(spec: FlyingQualitiesSpec, state_names: Sequence[str]) -> None:
    """Refuse ``spec`` (:class:`~vadapt.errors.ScenarioError`) for a loop without its states."""
    names = list(state_names)
    missing = [s for s in spec.states if s not in names]
    if missing:
        raise ScenarioError(
            f"spec {spec.name!r} holds {spec.axis} modes and needs the states {', '.join(spec.states)}; this "
            f"loop's states are {', '.join(names)} (missing {', '.join(missing)}). Use "
            + ("a mil-f-8785c-lat-<class>-<A|B|C><1|2|3> spec" if spec.states == SHORT_PERIOD_STATES
               else "thesis-3.10 or a mil-f-8785c-<A|B|C><1|2|3> spec")
            + " for this loop"
        )  # fmt: skip


def get_spec(name: str, *, n_alpha: float | None = None, tau_max: float | None = None) -> FlyingQualitiesSpec:
    """Look up a spec by name: short period ``thesis-3.10`` or ``mil-f-8785c-A1`` ... ``-C3`` (needs
    ``n_alpha``), lateral-directional ``mil-f-8785c-lat-<class>-A1`` ... ``-C3``.

    Parameters
    ----------
    name : str
        ``"thesis-3.10"`` (the thesis's (3.10)), ``"mil-f-8785c-<A|B|C><1|2|3>"`` (flight-phase
        category and level; the frequency floor of classes I, II-C and IV),
        ``"mil-f-8785c-<class>-<A|B|C><1|2|3>"`` (the floor of that class, :func:`mil_f_8785c`) or
        ``"mil-f-8785c-lat-<class>-<A|B|C><1|2|3>"`` (class I, II-C, II-L, III or IV; MIL-F-8785C
        3.3.1, :class:`LateralSpec`).
    n_alpha : float, optional
        Load factor per angle of attack (g/rad), to turn MIL-F-8785C's CAP into ``omega_n`` limits.
    tau_max : float, optional
        Largest time constant (s) of the first-order modes (short-period specs only).

    Returns
    -------
    ModeSpec or LateralSpec
        The limits; ``spec.check(modes)`` gives verdicts on the modes :func:`select_modes` picks.

    Raises
    ------
    ScenarioError
        For an unknown name, a MIL-F-8785C short-period spec without ``n_alpha`` or ``tau_max`` on
        a lateral spec.

    Examples
    --------
    >>> import vadapt as va
    >>> spec = va.get_spec("thesis-3.10")
    >>> spec.zeta_min, spec.omega_min, spec.omega_max
    (0.35, 0.653, 8.39)
    >>> spec.check(va.modal_table([-1 + 2j, -1 - 2j]))["pass"]
    True
    >>> lat = va.get_spec("mil-f-8785c-lat-III-B1")
    >>> lat.zeta_min, lat.zeta_omega_min, lat.omega_min, lat.tau_roll_max, lat.t_double_min
    (0.08, 0.15, 0.4, 1.4, 20.0)
    """
    if name.startswith("mil-f-8785c-lat-"):
        cls, _, level = name[len("mil-f-8785c-lat-") :].rpartition("-")
        if len(level) != 2 or not level[1].isdigit():
            raise ScenarioError(f"unknown spec {name!r}; lateral specs look like 'mil-f-8785c-lat-III-B1'")
        if tau_max is not None:
            raise ScenarioError(f"tau_max does not apply to the lateral spec {name!r}; it sets its own tau_R")
        return mil_f_8785c_lateral(cls, level[0], int(level[1]))
    if name == THESIS_3_10.name:
        spec = THESIS_3_10
    elif (
        name.startswith("mil-f-8785c-")
        and (rest := name[12:].upper())[-2:-1] in ("A", "B", "C")
        and rest[-1:] in ("1", "2", "3")
        and (len(rest) == 2 or (rest[:-3] in AIRPLANE_CLASSES and rest[-3] == "-"))
    ):  # mil-f-8785c-C1 or mil-f-8785c-III-C1 (either case, as the lateral specs)
        if n_alpha is None:
            raise ScenarioError(f"spec {name!r} needs n_alpha (g/rad) to turn CAP into omega_n")
        spec = mil_f_8785c(rest[-2], int(rest[-1]), n_alpha, rest[:-3] or None)
    else:
        raise ScenarioError(
            f"unknown spec {name!r}; use 'thesis-3.10', 'mil-f-8785c-[<class>-]<A|B|C><1|2|3>' (class "
            f"{', '.join(AIRPLANE_CLASSES)}) or 'mil-f-8785c-lat-<class>-<A|B|C><1|2|3>'"
        )
    if tau_max is not None:
        spec = ModeSpec(**{**spec.__dict__, "tau_max": float(tau_max)})
    return spec


def spec_for(
    name: str | None, state_names: Sequence[str], *, n_alpha: float | None = None, tau_max: float | None = None
) -> FlyingQualitiesSpec | None:
    """The spec a loop with states ``state_names`` is judged by (a scenario's ``[rlas] spec``).

    A named spec is looked up (:func:`get_spec`) and refused when the loop lacks its states
    (:func:`check_applies`). Without a name a loop with ``alpha`` and ``q`` gets ``thesis-3.10``
    and any other loop none (``None``: no flying-qualities verdict, the modes only).
    """
    if name is None:
        if not all(s in state_names for s in SHORT_PERIOD_STATES):
            return None
        name = THESIS_3_10.name
    spec = get_spec(name, n_alpha=n_alpha, tau_max=tau_max)
    check_applies(spec, state_names)
    return spec
