"""TOML scenario files -> a :class:`Scenario` (format documented in docs/scenarios.md).

``load_scenario(path)`` returns a :class:`Scenario`: the adaptive closed loop, the fixed-gain
baseline (the same loop with adaptation off), the command, the failures, the simulation
settings and the RLAS settings; ``Scenario.run()`` simulates it on its plant and
``Scenario.case`` is the loop under its failures for the analyses. Each plant kind owns its
``[plant]`` and ``[[failures]]`` schema: :mod:`.linear` (matrices or the short period),
:mod:`.transport` (chapter 5), :mod:`.jsbsim` (a JSBSim aircraft). Every unknown key, wrong type
or impossible value raises :class:`~vadapt.errors.ScenarioError` naming the key.
"""

from __future__ import annotations

import importlib
from importlib import resources
from pathlib import Path

from vadapt import limits as _limits
from vadapt.errors import ScenarioError, VadaptError
from vadapt.scenario.base import Memo, Scenario, VerificationSettings, reusing
from vadapt.toml_table import Table, check_depth, read_toml

__all__ = ["Scenario", "VerificationSettings", "example", "load_scenario", "parse_scenario"]

#: The modules that read each plant kind's scenarios (imported when used: JSBSim loads slowly).
KINDS = ("linear", "transport", "jsbsim")


def parse_scenario(data: dict, *, name: str = "scenario", limits: _limits.Limits | None = None,
                   nesting_checked: bool = False, memo: Memo | None = None) -> Scenario:  # fmt: skip
    """Build a :class:`Scenario` from a parsed TOML document.

    ``limits`` (default: :func:`vadapt.limits.current`) bound the steps and plant states asked for.
    ``nesting_checked``: the caller has checked the document's nesting depth (a campaign checks its
    base document once; the values its space sets are numbers, strings or booleans).
    ``memo``: a campaign's (:class:`~vadapt.scenario.base.Memo`): what its readers built from the
    same table objects for an earlier scenario is reused (``data`` shares the tables the campaign's
    space does not change with its base document; nothing may modify them).
    """
    if not nesting_checked:
        check_depth(data, name)
    try:
        with _limits.using(limits or _limits.current()), reusing(memo):
            return _parse(data, name)
    except ScenarioError:
        raise
    except VadaptError as exc:
        raise type(exc)(f"{name}: {exc}") from exc


def _parse(data: dict, name: str) -> Scenario:
    top = Table(data, "")
    title = top.get("name", name, kind=str)
    description = top.get("description", "", kind=str)
    pt = Table(top.get("plant", {}, kind=dict), "plant")
    kind = pt.get("kind", "linear", kind=str)
    if kind not in ("linear", "jsbsim"):
        raise ScenarioError(f"key 'plant.kind' = {kind!r}; use 'linear' (default) or 'jsbsim'")
    if kind == "linear" and pt.data.get("model") == "transport":
        kind = pt.get("model", kind=str)  # every other model is read by .linear
    module = importlib.import_module(f"vadapt.scenario.{kind}")
    return module.parse(top, pt, title, description)


def example(name: str) -> Path:
    """Path of a scenario file shipped with vadapt (``src/vadapt/examples/<name>.toml``).

    Parameters
    ----------
    name : str
        The file's stem, for example ``"short_period_severe"`` or ``"transport_failure1"``.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ScenarioError
        When no such example ships; the message lists those that do.

    Examples
    --------
    >>> import vadapt as va
    >>> va.example("short_period_severe").name
    'short_period_severe.toml'
    """
    folder = Path(str(resources.files("vadapt") / "examples"))
    path = folder / f"{name}.toml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in folder.glob("*.toml")))
        raise ScenarioError(f"no example scenario {name!r}; the shipped ones are {known}")
    return path


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a TOML scenario file (format: docs/scenarios.md).

    Parameters
    ----------
    path : str or pathlib.Path
        The ``.toml`` file, for example ``vadapt.example("short_period_severe")``.

    Returns
    -------
    Scenario
        The adaptive loop (``loop``), its fixed-gain baseline, the command, the failures, the
        simulation and RLAS settings; ``run()`` simulates it on its plant, ``case`` is the loop
        under its failures.

    Raises
    ------
    ScenarioError
        When the file is missing, not UTF-8, not TOML, nested too deeply, or has an unknown,
        ill-typed or impossible key (:class:`~vadapt.errors.LimitError`: a request over a limit
        of :mod:`vadapt.limits`).

    Examples
    --------
    >>> import vadapt as va
    >>> sc = va.load_scenario(va.example("short_period_severe"))
    >>> sc.loop.plant.state_names, sc.dt
    (('alpha', 'q'), 0.005)
    """
    path = Path(path)
    return parse_scenario(read_toml(path, "scenario"), name=path.stem)
