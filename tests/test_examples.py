"""Every job file in ``examples/`` is a valid job spec that builds, as the server would accept it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from service.config import Settings
from service.objectives import ObjectiveRegistry
from service.spec import JobSpec, build

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
FILES = sorted(EXAMPLES.glob("*.json"))
HOVER_ALGORITHMS = ("cmaes", "cem", "rwr", "pi2", "power", "fd", "ars")


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_example_validates_and_builds(path: Path) -> None:
    spec = JobSpec.model_validate(json.loads(path.read_text()))
    built = build(spec, ObjectiveRegistry(entry_points=False), Settings())
    assert spec.name == path.stem
    assert built.dimension >= 1 and built.popsize >= 2


@pytest.mark.parametrize("algorithm", HOVER_ALGORITHMS)
def test_hover_example_for_each_algorithm(algorithm: str) -> None:
    spec = json.loads((EXAMPLES / f"hover-{algorithm}.json").read_text())
    assert spec["algorithm"]["name"] == algorithm
    assert spec["objective"]["name"] == "helicopter-hover"
    assert spec["pegasus"]["validation"] >= 1 and spec["pegasus"]["resample"] is False
