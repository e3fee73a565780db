"""Every job file in ``examples/`` is a valid job spec that builds, as the server would accept it; likewise
every study file (``study-*.json``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from polsearch import optimizers
from polsearch.service.config import Settings
from polsearch.service.spec.registry import ObjectiveRegistry
from polsearch.service.spec import JobSpec, build
from polsearch.service.spec.study import StudySpec, check_study
from polsearch.service.spec.sweep import SweepSpec, check_sweep

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
STUDIES = sorted(EXAMPLES.glob("study-*.json"))
SWEEPS = sorted(EXAMPLES.glob("sweep-*.json"))
FILES = sorted(set(EXAMPLES.glob("*.json")) - set(STUDIES) - set(SWEEPS))
HOVER_ALGORITHMS = tuple(optimizers.names())  # every registered algorithm has a hover example


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_example_validates_and_builds(path: Path) -> None:
    spec = JobSpec.model_validate(json.loads(path.read_text()))
    built = build(spec, ObjectiveRegistry(entry_points=False), Settings())
    assert spec.name == path.stem and built.dimension >= 1
    if optimizers.kind(spec.algorithm.name) == optimizers.TRAJECTORY:
        assert built.popsize == 1  # told rollouts of one policy: no population
    else:
        assert built.popsize >= 2


@pytest.mark.parametrize("algorithm", HOVER_ALGORITHMS)
def test_hover_example_for_each_algorithm(algorithm: str) -> None:
    spec = json.loads((EXAMPLES / f"hover-{algorithm}.json").read_text())
    assert spec["algorithm"]["name"] == algorithm
    assert spec["objective"]["name"] == "helicopter-hover"
    assert spec["pegasus"]["validation"] >= 1 and spec["pegasus"]["resample"] is False


def test_trpo_hover_example_starts_from_the_default_gains_with_its_stick_noise():
    spec = JobSpec.model_validate(json.loads((EXAMPLES / "hover-trpo.json").read_text()))
    built = build(spec, ObjectiveRegistry(entry_points=False), Settings())
    mean, log_std = built.optimizer.policy.split(built.optimizer.params)
    np.testing.assert_array_equal(mean, built.objective.x0)
    np.testing.assert_array_equal(log_std, np.full(4, spec.algorithm.params["init_log_std"]))
    assert built.optimizer.gamma == spec.algorithm.params["gamma"]


@pytest.mark.parametrize("path", STUDIES, ids=[p.name for p in STUDIES])
def test_study_example_validates_and_every_arm_builds(path: Path) -> None:
    study = StudySpec.model_validate(json.loads(path.read_text()))
    check_study(study, ObjectiveRegistry(entry_points=False), Settings())
    assert study.name == path.stem and len(study.arms) >= 2 and len(study.seeds) >= 5


def test_the_hover_study_compares_the_hover_presets():
    study = json.loads((EXAMPLES / "study-hover.json").read_text())
    for arm in study["arms"]:
        preset = json.loads((EXAMPLES / f"hover-{arm['name']}.json").read_text())
        assert arm["algorithm"] == preset["algorithm"]
    assert study["budget"] == {"max_evaluations": 1000}
    assert study["objective"]["params"]["turbulence"] == "light"


@pytest.mark.parametrize("path", SWEEPS, ids=lambda p: p.name)
def test_sweep_example_validates_and_its_first_configuration_builds(path: Path) -> None:
    sweep = SweepSpec.model_validate(json.loads(path.read_text()))
    check_sweep(sweep, ObjectiveRegistry(entry_points=False), Settings())
    assert sweep.name == path.stem and len(sweep.schedule.budgets) >= 3
