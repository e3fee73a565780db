"""The one docstring parser: a summary line and the ``Parameters`` section's ``name: text`` lines."""

from __future__ import annotations

import inspect
import re
from typing import Any

_PARAM_LINE = re.compile(r"^(\w+):\s*(.*)$")


def summary(obj: Any) -> str:
    """The first paragraph of ``obj``'s docstring on one line ('' without a docstring)."""
    doc = inspect.getdoc(obj) or ""
    return doc.split("\n\n", 1)[0].replace("\n", " ").strip()


def parameter_docs(obj: Any) -> dict[str, str]:
    """``{name: text}`` of the ``name: text`` lines in ``obj``'s ``Parameters`` section.

    A class's section is merged with those of its bases (a subclass's line
    wins); continuation lines are joined to the parameter they follow.
    """
    docs: dict[str, str] = {}
    for owner in reversed(obj.__mro__) if inspect.isclass(obj) else (obj,):
        text = inspect.getdoc(owner) or ""
        if "Parameters\n" not in text:
            continue
        current = None
        for line in text.split("Parameters\n", 1)[1].split("\n\n", 1)[0].splitlines():
            stripped = line.strip()
            match = _PARAM_LINE.match(line)  # a parameter's line starts the line; an indented one continues
            if match:
                current = match.group(1)
                docs[current] = match.group(2).strip()
            elif current and stripped and not stripped.startswith("---"):
                docs[current] += " " + stripped
    return docs
