"""Flying-qualities specifications for RLAS modes (MIL-F-8785C short period; thesis (3.10)).

Sources:

- ``thesis-3.10``: the thesis's (3.10), quoted as MIL-F-8785C Category A, Level 1:
  ``0.35 <= zeta <= 1.35``, ``0.653 <= omega_n <= 8.39 rad/s`` (the default).
- ``mil-f-8785c-{A,B,C}{1,2,3}``: short-period damping ratio limits of MIL-F-8785C Table IV
  (3.2.2.1.2) and frequency limits from the control anticipation parameter bounds of
  3.2.2.1.1 (figs 1-3), ``omega_n^2 = CAP * n/alpha``, for a given load factor per radian
  ``n_alpha`` (g/rad). The minimum-frequency floors drawn in those figures are not modelled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vadapt.analysis.modes import Mode
from vadapt.errors import ScenarioError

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


@dataclass(frozen=True)
class ModeSpec:
    """Limits on oscillatory modes (``zeta``, ``omega_n`` rad/s) and first-order modes (``tau`` s)."""

    name: str
    zeta_min: float
    zeta_max: float
    omega_min: float
    omega_max: float
    tau_max: float = np.inf
    source: str = ""

    def check(self, modes: list[Mode]) -> dict:
        """Verdict per mode and overall: ``{"name", "pass", "modes": [...]}``."""
        rows = []
        for md in modes:
            if not md.stable:
                ok, why = False, "unstable"
            elif md.kind == "oscillatory":
                ok_z = self.zeta_min <= md.zeta <= self.zeta_max
                ok_w = self.omega_min <= md.omega_n <= self.omega_max
                ok = ok_z and ok_w
                why = (
                    f"zeta {md.zeta:.3f} in [{self.zeta_min}, {self.zeta_max}]: {ok_z}; "
                    f"omega_n {md.omega_n:.3f} rad/s in [{self.omega_min:.3g}, "
                    f"{self.omega_max:.3g}]: {ok_w}"
                )
            else:
                ok = md.tau <= self.tau_max
                why = f"tau {md.tau:.3f} s <= {self.tau_max:g} s: {ok}"
            rows.append({"mode": md.as_dict(), "pass": bool(ok), "reason": why})
        return {"name": self.name, "pass": all(r["pass"] for r in rows), "modes": rows}


def mil_f_8785c(category: str, level: int, n_alpha: float) -> ModeSpec:
    """MIL-F-8785C short-period limits for flight-phase ``category`` (A/B/C) and ``level`` (1-3).

    ``n_alpha`` is the steady normal load factor per unit angle of attack (g/rad).
    """
    key = (category.upper(), int(level))
    if key not in _ZETA:
        raise ScenarioError(f"no MIL-F-8785C limits for category {category!r}, level {level}")
    if not n_alpha > 0:
        raise ScenarioError(f"n_alpha = {n_alpha} g/rad must be > 0")
    z0, z1 = _ZETA[key]
    c0, c1 = _CAP[key]
    return ModeSpec(
        name=f"mil-f-8785c-{key[0]}{key[1]}",
        zeta_min=z0,
        zeta_max=z1,
        omega_min=float(np.sqrt(c0 * n_alpha)),
        omega_max=float(np.sqrt(c1 * n_alpha)),
        source=f"MIL-F-8785C Table IV and 3.2.2.1.1, n/alpha = {n_alpha:g} g/rad",
    )


THESIS_3_10 = ModeSpec(
    name="thesis-3.10",
    zeta_min=0.35,
    zeta_max=1.35,
    omega_min=0.653,
    omega_max=8.39,
    source="thesis (3.10): MIL-F-8785C Category A, Level 1, as printed",
)


def get_spec(name: str, *, n_alpha: float | None = None, tau_max: float | None = None) -> ModeSpec:
    """Look up a spec by name: ``thesis-3.10`` or ``mil-f-8785c-A1`` ... ``-C3`` (needs ``n_alpha``)."""
    if name == THESIS_3_10.name:
        spec = THESIS_3_10
    elif name.startswith("mil-f-8785c-") and len(name) == 14:
        if n_alpha is None:
            raise ScenarioError(f"spec {name!r} needs n_alpha (g/rad) to turn CAP into omega_n")
        spec = mil_f_8785c(name[-2], int(name[-1]), n_alpha)
    else:
        raise ScenarioError(
            f"unknown spec {name!r}; use 'thesis-3.10' or 'mil-f-8785c-<A|B|C><1|2|3>'"
        )
    if tau_max is not None:
        spec = ModeSpec(**{**spec.__dict__, "tau_max": float(tau_max)})
    return spec
