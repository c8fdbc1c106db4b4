"""vadapt: design and verification of adaptive flight controllers.

The public API, imported lazily so that ``import vadapt`` (and the CLI) start fast::

    import vadapt as va
    sc = va.load_scenario(va.example("short_period_severe"))
    ds = va.simulate(sc.loop, sc.command, sc.failures, t_final=sc.t_final, dt=sc.dt)
    ds.vadapt.plot()

Building a loop for your own plant from python-control objects: docs/python.md.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "linear_plant": "vadapt.models.plant",
    "LinearPlant": "vadapt.models.plant",
    "ReferenceModel": "vadapt.models.plant",
    "adaptive_gains": "vadapt.models.gains",
    "modification": "vadapt.models.gains",
    "NominalGains": "vadapt.models.gains",
    "adaptive_law": "vadapt.control.law",
    "saturation": "vadapt.control.saturation",
    "Constant": "vadapt.control.commands",
    "Step": "vadapt.control.commands",
    "Doublets": "vadapt.control.commands",
    "Schedule": "vadapt.control.commands",
    "SquareWave": "vadapt.control.commands",
    "lq_state_feedback": "vadapt.control.nominal",
    "lq_pi": "vadapt.control.nominal",
    "ideal_gains": "vadapt.control.nominal",
    "tracking_feedforward": "vadapt.control.nominal",
    "reference_from_nominal": "vadapt.control.nominal",
    "ParameterChange": "vadapt.plants.failures",
    "closed_loop": "vadapt.sim.closed_loop",
    "FailureCase": "vadapt.sim.case",
    "simulate": "vadapt.sim.simulate",
    "save_trajectory": "vadapt.sim.simulate",
    "load_trajectory": "vadapt.sim.simulate",
    "rlas": "vadapt.analysis.rlas",
    "estimate_theta_xc": "vadapt.analysis.rlas",
    "verify": "vadapt.analysis.rlas",
    "RLAS": "vadapt.analysis.rlas",
    "predicted_margins": "vadapt.analysis.margins",
    "VerificationResult": "vadapt.analysis.rlas",
    "lyapunov": "vadapt.analysis.lyapunov",
    "modification_check": "vadapt.analysis.lyapunov",
    "modal_table": "vadapt.analysis.modes",
    "get_spec": "vadapt.analysis.flying_qualities",
    "load_scenario": "vadapt.scenario",
    "example": "vadapt.scenario",
    "load_transport": "vadapt.plants.transport_aircraft",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'vadapt' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
