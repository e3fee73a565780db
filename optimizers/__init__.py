"""Ask/tell optimizers for derivative-free policy search (numpy only, returns maximized).

``make(name, dim, x0, seed, **params)`` builds one; ``describe()`` lists them
with their hyperparameters and defaults; ``names()`` gives the registry keys.
"""

from __future__ import annotations

import difflib
import importlib
import inspect
import re
from typing import Any

from optimizers.base import NON_FINITE_POLICY, Optimizer

# name -> "module:Class"; modules are imported on first use.
_REGISTRY: dict[str, str] = {
    "cem": "optimizers.cem:CEM",
    "cmaes": "optimizers.cmaes:CMAES",
    "rwr": "optimizers.rwr:RWR",
    "pi2": "optimizers.pi2:PI2",
    "power": "optimizers.power:PoWER",
    "fd": "optimizers.fd:FiniteDifferences",
    "ars": "optimizers.ars:ARS",
}

__all__ = ["Optimizer", "make", "describe", "names", "get_class", "NON_FINITE_POLICY"]


def names() -> list[str]:
    """Registered algorithm names, in registry order."""
    return list(_REGISTRY)


def unknown_name_message(kind: str, name: Any, known: list[str]) -> str:
    """``unknown <kind> 'x'; did you mean 'y'?`` with the list of known names."""
    close = difflib.get_close_matches(str(name), known, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return f"unknown {kind} {name!r}{hint} (known: {', '.join(known)})"


def get_class(name: str) -> type[Optimizer]:
    """The optimizer class registered as ``name``; ``ValueError`` for unknown names."""
    if name not in _REGISTRY:
        raise ValueError(unknown_name_message("algorithm", name, names()))
    module_name, class_name = _REGISTRY[name].split(":")
    return getattr(importlib.import_module(module_name), class_name)


def hyperparameters(cls: type[Optimizer]) -> dict[str, inspect.Parameter]:
    """The keyword-only hyperparameters of an optimizer class (besides dim, x0, seed)."""
    sig = inspect.signature(cls.__init__)
    return {n: p for n, p in sig.parameters.items() if p.kind is inspect.Parameter.KEYWORD_ONLY}


def make(name: str, dim: int, x0: Any = None, seed: int = 0, **params: Any) -> Optimizer:
    """Build the optimizer ``name``; unknown hyperparameters raise ``ValueError`` naming them."""
    cls = get_class(name)
    allowed = hyperparameters(cls)
    for key in params:
        if key not in allowed:
            raise ValueError(unknown_name_message(f"parameter for {name}:", key, list(allowed)))
    return cls(dim, x0, seed, **params)


_PARAM_LINE = re.compile(r"^\s{4}(\w+):\s*(.*)$")


def _param_docs(cls: type) -> dict[str, str]:
    """Parse ``name: text`` lines of the ``Parameters`` sections of a class and its bases."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        text = inspect.getdoc(klass) or ""
        if "Parameters\n" not in text:
            continue
        section = text.split("Parameters\n", 1)[1].split("\n\n", 1)[0]
        current = None
        for line in ("    " + l for l in section.splitlines()):
            m = _PARAM_LINE.match(line)
            if m:
                current = m.group(1)
                docs[current] = m.group(2).strip()
            elif current and line.strip() and not line.strip().startswith("---"):
                docs[current] += " " + line.strip()
    return docs


def _jsonable(value: Any) -> Any:
    if isinstance(value, tuple):
        return list(value)
    return value


def describe() -> list[dict[str, Any]]:
    """Each algorithm with its summary and hyperparameters (default and description)."""
    out = []
    for name in names():
        cls = get_class(name)
        docs = _param_docs(cls)
        params = [
            {
                "name": pname,
                "default": _jsonable(p.default),
                "description": docs.get(pname, ""),
            }
            for pname, p in hyperparameters(cls).items()
        ]
        out.append({"name": name, "summary": cls.summary, "parameters": params, "non_finite_returns": NON_FINITE_POLICY})
    return out
