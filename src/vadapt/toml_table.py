"""A checked reader for TOML tables, shared by scenario and campaign files.

Every value is read through :class:`Table`, which checks its type, and :meth:`Table.done` then
rejects any key that was never read, so a typo is an error that names the full key path.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vadapt.errors import ScenarioError


def _type_name(kind: type | tuple[type, ...]) -> str:
    names = {"int": "an integer", "float": "a number", "str": "a string", "bool": "true or false",
             "list": "an array", "dict": "a table"}  # fmt: skip
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join(dict.fromkeys(names[k.__name__] for k in kinds))


class Table:
    """A TOML table that checks types and remembers which keys were read.

    ``path`` is the table's key path as written in the file (``plant``, ``specs.envelope``);
    every error is an ``error`` (a :class:`~vadapt.errors.ScenarioError` by default) whose one
    line names the full key.
    """

    def __init__(self, data: Any, path: str, error: type[ScenarioError] = ScenarioError) -> None:
        if not isinstance(data, dict):
            raise error(f"key '{path}' must be a table, got {type(data).__name__} {data!r}")
        self.data, self.path, self.used, self.error = data, path, set(), error

    def key(self, key: str) -> str:
        """The full key path of ``key`` in this table."""
        return f"{self.path}.{key}" if self.path else key

    def get(self, key: str, default: Any = None, *, kind: type | tuple[type, ...]) -> Any:
        """The value of ``key`` (``default`` if absent), checked to be of ``kind``.

        TOML booleans are refused where a number is asked for; an integer is accepted (and
        returned as a float) where only a float is.
        """
        self.used.add(key)
        if key not in self.data:
            return default
        value = self.data[key]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        numeric = float in kinds and isinstance(value, int) and not isinstance(value, bool)
        if (isinstance(value, bool) and bool not in kinds) or not (isinstance(value, kinds) or numeric):
            raise self.error(
                f"key '{self.key(key)}' must be {_type_name(kind)}, got {type(value).__name__} {value!r}"
            )
        return float(value) if numeric and int not in kinds else value

    def require(self, key: str, *, kind: type | tuple[type, ...]) -> Any:
        """Like :meth:`get`, for a key that must be present."""
        value = self.get(key, None, kind=kind)
        if value is None:
            raise self.error(f"key '{self.key(key)}' is required ({_type_name(kind)})")
        return value

    def number(self, key: str, default: float | None = None) -> float:
        """A number (required when ``default`` is None)."""
        value = self.get(key, default, kind=(int, float))
        if value is None:
            raise self.error(f"key '{self.key(key)}' is required (a number)")
        return float(value)

    def array(self, key: str, default: Any = None, *, shape: tuple[int, ...] | None = None) -> np.ndarray | None:
        """Numbers, a list or a matrix as a float array; with ``shape``, checked and reshaped."""
        value = self.get(key, default, kind=(list, int, float))
        if value is None:
            return None
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise self.error(f"key '{self.key(key)}' must be numbers or a matrix of numbers, got {value!r}") from None
        if shape is not None:
            if arr.size != int(np.prod(shape)):
                want = "x".join(str(d) for d in shape)
                raise self.error(f"key '{self.key(key)}' has {arr.size} numbers but must be {want}")
            arr = arr.reshape(shape)
        return arr

    def numbers(self, key: str, default: Any = None) -> tuple[float, ...] | None:
        """A list of numbers (for example window start times)."""
        arr = self.array(key, default)
        return None if arr is None else tuple(float(v) for v in np.atleast_1d(arr).ravel())

    def done(self) -> None:
        """Raise for the first key that was never read."""
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise self.error(f"unknown key '{self.key(unknown[0])}'; allowed keys: {', '.join(sorted(self.used))}")
