"""The one JSON sanitizer: values that JSON columns and responses accept on every database and client."""

from __future__ import annotations

import math
from typing import Any, Callable


def finite_or_none(value: Any) -> float | None:
    """``value`` as a float, or None when it is missing or not finite (JSON and SQL have no NaN)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def jsonable(value: Any, *, non_finite: Callable[[float], Any] = lambda _: None) -> Any:
    """A copy of ``value`` made of JSON types: tuples and arrays become lists, numpy scalars numbers.

    A non-finite float becomes ``non_finite(value)`` (default None: stored
    values; ``str`` where an error echoes what a client sent); any other
    object becomes its ``str`` (an objective's odd metric must not break a
    transaction).
    """
    if isinstance(value, float):
        return value if math.isfinite(value) else non_finite(value)
    if isinstance(value, dict):
        return {str(k): jsonable(v, non_finite=non_finite) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v, non_finite=non_finite) for v in value]
    if hasattr(value, "tolist"):  # numpy scalars and arrays
        return jsonable(value.tolist(), non_finite=non_finite)
    if value is None or isinstance(value, (bool, int, str)):
        return value
    return str(value)
