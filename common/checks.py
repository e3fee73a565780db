"""Checks of parameter values that raise ``ValueError`` naming the parameter, and note what they accept.

Optimizer and objective constructors validate their arguments with these. While
:func:`recorded_rules` is active, each check also notes the JSON schema of
what it accepts, so that what ``GET /v1/algorithms``, ``GET /v1/objectives``
and the OpenAPI schema publish is what a constructor enforces.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
from typing import Any, Iterator

import numpy as np

# While :func:`recorded_rules` runs, each check below notes the JSON schema of what it accepts.
_RULES: contextvars.ContextVar[dict[str, dict[str, Any]] | None] = contextvars.ContextVar("rules", default=None)


@contextlib.contextmanager
def recorded_rules() -> Iterator[dict[str, dict[str, Any]]]:
    """Collect ``{parameter: JSON schema}`` of the checks an optimizer's constructor runs inside the block.

    The schemas come from the checks themselves, so what ``GET /v1/algorithms``
    and the OpenAPI schema promise is what a constructor enforces.
    """
    rules: dict[str, dict[str, Any]] = {}
    token = _RULES.set(rules)
    try:
        yield rules
    finally:
        _RULES.reset(token)


def note_rule(name: str, schema: dict[str, Any]) -> None:
    """Note that parameter ``name`` accepts what JSON schema ``schema`` describes (for a check written elsewhere)."""
    rules = _RULES.get()
    if rules is not None:
        rules.setdefault(name, schema)


def check_positive_int(name: str, value: Any, minimum: int = 1, maximum: int | None = None) -> int:
    """Return ``value`` as an int in ``[minimum, maximum]``, or raise ``ValueError`` naming ``name``."""
    note_rule(name, {"type": "integer", "minimum": minimum, **({} if maximum is None else {"maximum": maximum})})
    bounds = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer {bounds}, got {value!r}")
    if value < minimum or (maximum is not None and value > maximum):
        raise ValueError(f"{name} must be an integer {bounds}, got {value!r}")
    return int(value)


def check_positive_float(name: str, value: Any, *, allow_zero: bool = False, maximum: float | None = None) -> float:
    """Return ``value`` as a finite float > 0 (or >= 0), at most ``maximum`` if given, or raise ``ValueError``."""
    note_rule(name, {"type": "number", **({"minimum": 0} if allow_zero else {"exclusiveMinimum": 0}),
                 **({} if maximum is None else {"maximum": maximum})})
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be at most {maximum:g}, got {value!r}")
    return value


def check_fraction(name: str, value: Any, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a float in (0, 1] (or [0, 1]), or raise ``ValueError``."""
    note_rule(name, {"type": "number", "minimum" if allow_zero else "exclusiveMinimum": 0, "maximum": 1})
    value = check_positive_float(name, value, allow_zero=allow_zero)
    if value > 1:
        raise ValueError(f"{name} must be in {'[0' if allow_zero else '(0'}, 1], got {value!r}")
    return value


def check_decay(name: str, value: Any) -> float:
    """Return ``value`` as a float in [0, 1) (a moving average's decay), or raise ``ValueError`` naming ``name``."""
    note_rule(name, {"type": "number", "minimum": 0, "exclusiveMaximum": 1})
    value = check_positive_float(name, value, allow_zero=True)
    if value >= 1:
        raise ValueError(f"{name} must be in [0, 1), got {value!r}")
    return value


def check_choice(name: str, value: Any, choices: tuple[str, ...]) -> str:
    """Return ``value`` if it is one of ``choices``, or raise ``ValueError``."""
    note_rule(name, {"type": "string", "enum": list(choices)})
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, choices))}, got {value!r}")
    return value


def check_number(name: str, value: Any, *, minimum: float | None = None, maximum: float | None = None) -> float:
    """Return ``value`` as a finite float in ``[minimum, maximum]`` (either bound optional), or raise ``ValueError``."""
    note_rule(name, {"type": "number", **({} if minimum is None else {"minimum": minimum}),
                 **({} if maximum is None else {"maximum": maximum})})
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
        low = "-inf" if minimum is None else f"{minimum:g}"
        high = "inf" if maximum is None else f"{maximum:g}"
        raise ValueError(f"{name} must be in [{low}, {high}], got {value!r}")
    return float(value)


def check_bool(name: str, value: Any) -> bool:
    """Return ``value`` if it is a boolean, or raise ``ValueError``."""
    note_rule(name, {"type": "boolean"})
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be true or false, got {value!r}")
    return bool(value)
