"""A job as a runner holds it while it runs: its spec, built objective and optimizer, seeds and counters."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from service.engine.progress import JobProgress
from service.engine.seeds import Scenarios
from service.spec.schema import JobSpec


@dataclass
class RunningJob:
    """What an iteration strategy reads and advances (the optimizer and objective change in place)."""

    spec: JobSpec
    objective: Any
    optimizer: Any
    scenarios: Scenarios
    progress: JobProgress
