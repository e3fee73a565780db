"""Values that break a published parameter rule (a JSON schema read off a constructor's checks)."""

from __future__ import annotations

from typing import Any


def violations(rule: dict[str, Any]) -> list[Any]:
    """Values just outside ``rule`` (one per bound or choice it has)."""
    if rule.get("type") == "array":
        return [[bad] for bad in violations(rule["items"])]
    bad: list[Any] = []
    if "enum" in rule:
        bad.append("not-one-of-them")
    if rule.get("type") == "boolean":
        bad.append("yes")
    if "minimum" in rule:
        bad.append(rule["minimum"] - (1 if rule["type"] == "integer" else 1e-3))
    if "exclusiveMinimum" in rule:
        bad.append(rule["exclusiveMinimum"])
    if "maximum" in rule:
        bad.append(rule["maximum"] + (1 if rule["type"] == "integer" else 0.5))
    if "exclusiveMaximum" in rule:
        bad.append(rule["exclusiveMaximum"])
    if rule.get("type") == "number" and len(rule) == 1:
        bad.append("not-a-number")
    return bad
