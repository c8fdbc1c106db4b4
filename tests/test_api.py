"""The lazy public API resolves every name it lists."""

import pytest

import vadapt


@pytest.mark.parametrize("name", vadapt.__all__)
def test_public_name_resolves(name):
    assert getattr(vadapt, name) is not None


def test_unknown_name():
    with pytest.raises(AttributeError):
        vadapt.no_such_thing  # noqa: B018
