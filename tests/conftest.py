"""Shared fixtures: the chapter-3 short-period example built from the shipped scenario file."""

from __future__ import annotations

import pytest

from vadapt.experiments.chapter3 import load_example
from vadapt.scenario import Scenario


@pytest.fixture(scope="session")
def sp() -> Scenario:
    """The thesis's short-period scenario (section 3.4)."""
    return load_example()
