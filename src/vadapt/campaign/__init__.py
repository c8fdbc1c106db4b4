"""Failure campaigns: scenario spaces, specifications, execution, result store, search, report.

Modules (format and guarantees in docs/campaigns.md):

- :mod:`~vadapt.campaign.space`: campaign files (base scenario + space) -> :class:`Campaign`
- :mod:`~vadapt.campaign.specs`: named specifications and STL formulas, with robustness values
- :mod:`~vadapt.campaign.execute`: local batched and Dask distributed execution
- :mod:`~vadapt.campaign.store`: the Parquet result store (chunked, atomic, resumable)
- :mod:`~vadapt.campaign.search`: worst-case search vs uniform random sampling
- :mod:`~vadapt.campaign.report`: the self-contained HTML verification report

This file holds what every module of the package shares: the error type and the checked TOML
table reader (:class:`vadapt.toml_table.Table` raising :class:`CampaignError`).
"""

from __future__ import annotations

from typing import Any

from vadapt.errors import ScenarioError
from vadapt.toml_table import Table as _Table


class CampaignError(ScenarioError):
    """A campaign file, result store or search request that is not usable as given."""


class Table(_Table):
    """:class:`vadapt.toml_table.Table` whose errors are :class:`CampaignError`."""

    def __init__(self, data: Any, path: str) -> None:
        super().__init__(data, path, CampaignError)
