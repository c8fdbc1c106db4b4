"""Failure campaigns: scenario spaces, specifications, execution, result store, search, report.

Modules (format and guarantees in docs/campaigns.md):

- :mod:`~vadapt.campaign.space`: campaign files (base scenario + space) -> :class:`Campaign`
- :mod:`~vadapt.campaign.specs`: named specifications and STL formulas, with robustness values
- :mod:`~vadapt.campaign.execute`: local batched and Dask distributed execution
- :mod:`~vadapt.campaign.store`: the Parquet result store (chunked, atomic, resumable)
- :mod:`~vadapt.campaign.search`: worst-case search vs uniform random sampling
- :mod:`~vadapt.campaign.report`: the self-contained HTML verification report

This file holds what every module of the package shares: the error type and a checked TOML
table reader.
"""

from __future__ import annotations

from typing import Any

from vadapt.errors import ScenarioError


class CampaignError(ScenarioError):
    """A campaign file, result store or search request that is not usable as given."""


def _type_name(kind: type | tuple[type, ...]) -> str:
    names = {"int": "an integer", "float": "a number", "str": "a string", "bool": "true or false",
             "list": "an array", "dict": "a table"}  # fmt: skip
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join(dict.fromkeys(names[k.__name__] for k in kinds))


class Table:
    """A TOML table that checks types and remembers which keys were read (to reject unknown ones).

    ``path`` is the table's key path as written in the file (``specs.envelope``); every error
    is a :class:`CampaignError` whose one line names the full key.
    """

    def __init__(self, data: Any, path: str) -> None:
        if not isinstance(data, dict):
            raise CampaignError(f"key '{path}' must be a table, got {type(data).__name__} {data!r}")
        self.data, self.path, self.used = data, path, set()

    def key(self, key: str) -> str:
        """The full key path of ``key`` in this table."""
        return f"{self.path}.{key}" if self.path else key

    def get(self, key: str, default: Any = None, *, kind: type | tuple[type, ...]) -> Any:
        """The value of ``key`` (``default`` if absent), checked to be of ``kind``."""
        self.used.add(key)
        if key not in self.data:
            return default
        value = self.data[key]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        numeric = float in kinds and isinstance(value, int) and not isinstance(value, bool)
        if (isinstance(value, bool) and bool not in kinds) or not (isinstance(value, kinds) or numeric):
            raise CampaignError(
                f"key '{self.key(key)}' must be {_type_name(kind)}, got {type(value).__name__} {value!r}"
            )
        return float(value) if numeric and int not in kinds else value

    def require(self, key: str, *, kind: type | tuple[type, ...]) -> Any:
        """Like :meth:`get`, for a key that must be present."""
        value = self.get(key, None, kind=kind)
        if value is None:
            raise CampaignError(f"key '{self.key(key)}' is required ({_type_name(kind)})")
        return value

    def done(self) -> None:
        """Raise for the first key that was never read."""
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise CampaignError(
                f"unknown key '{self.key(unknown[0])}'; allowed keys: {', '.join(sorted(self.used))}"
            )
