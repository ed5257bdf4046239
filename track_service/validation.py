"""Checks for scenario-style mappings: every error names the offending key by its dotted path.

`check_configure` checks a whole configure payload against schemas/configure.schema.json (the one
definition of its keys and bounds, shared with the scenario file; track_service/schema.py). The
helpers below check the Python API's arguments in `parameters`, `irregularities` and `model`, in
the same words, e.g. ``track.vertical.wavelength_m must be > 0, got -1``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping
from typing import Any


def check_configure(config: Any) -> None:
    """Raise ValueError naming the first key of a configure payload that its schema refuses (the
    rules between keys are TrackModel.from_config's)."""
    from track_service.schema import check, document

    check(config, document("configure.schema.json"))


def join(path: str, key: str) -> str:
    """Dotted name of `key` below `path` ("" = top level)."""
    return f"{path}.{key}" if path else key


def table(value: Any, path: str, allowed: Iterable[str], required: Iterable[str] = ()) -> Mapping[str, Any]:
    """`value` must be a mapping with string keys from `allowed` that contains every `required` key."""
    if not isinstance(value, Mapping):
        raise ValueError(f"{path or 'configuration'} must be a table, got {type(value).__name__}")
    allowed = set(allowed)
    for key in value:
        if not isinstance(key, str):
            raise ValueError(f"{path or 'configuration'} has a non-string key {key!r}")
        if key not in allowed:
            raise ValueError(f"{join(path, key)} is not a known key (known: {', '.join(sorted(allowed))})")
    for key in required:
        if key not in value:
            raise ValueError(f"{join(path, key)} is required")
    return value


def number(
    value: Any,
    name: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    allow_inf: bool = False,
) -> float:
    """A real number (bool is not a number here) within the given bounds, as float."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a number, got {type(value).__name__} {value!r}")
    v = float(value)
    if math.isnan(v):
        raise ValueError(f"{name} must be a number, got nan")
    if math.isinf(v) and not allow_inf:
        raise ValueError(f"{name} must be finite, got {value!r}")
    if gt is not None and not v > gt:
        raise ValueError(f"{name} must be > {gt:g}, got {value!r}")
    if ge is not None and not v >= ge:
        raise ValueError(f"{name} must be >= {ge:g}, got {value!r}")
    if lt is not None and not v < lt:
        raise ValueError(f"{name} must be < {lt:g}, got {value!r}")
    if le is not None and not v <= le:
        raise ValueError(f"{name} must be <= {le:g}, got {value!r}")
    return v


def integer(value: Any, name: str, *, ge: int | None = None, le: int | None = None) -> int:
    """An integer (not bool, not a float with an integral value) within the given bounds."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    v = int(value)
    if ge is not None and v < ge:
        raise ValueError(f"{name} must be >= {ge}, got {v}")
    if le is not None and v > le:
        raise ValueError(f"{name} must be <= {le}, got {v}")
    return v


def choice(value: Any, name: str, choices: Iterable[str]) -> str:
    """One of the strings in `choices`."""
    choices = tuple(choices)
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, choices))}, got {value!r}")
    return value


def tables(value: Any, path: str) -> list[tuple[str, Any]]:
    """A table or a list of tables, as (dotted path, table) pairs: ``path`` or ``path[i]``."""
    if isinstance(value, Mapping):
        return [(path, value)]
    if isinstance(value, list | tuple):
        if not value:
            raise ValueError(f"{path} must be a table or a non-empty list of tables, got []")
        return [(f"{path}[{i}]", item) for i, item in enumerate(value)]
    raise ValueError(f"{path} must be a table or a list of tables, got {type(value).__name__}")
