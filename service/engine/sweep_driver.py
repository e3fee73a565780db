"""Carries out the sweeps' decisions: reads every running sweep and its jobs, advances each, writes the result.

One :meth:`SweepDriver.step` does two queries for all running sweeps (the
sweeps with their jobs, the jobs' last values) and one guarded transaction
per sweep that decided something (:func:`~service.storage.sweeps.apply_decisions`).
Every job runner calls it between claims, so a sweep goes on wherever a runner
runs; two runners deciding for one sweep at once write it once.
"""

from __future__ import annotations

import logging
from typing import Any, Callable

from sqlalchemy.orm import Session

from polsearch.service.engine.sweeps import JobView, SweepState, advance
from polsearch.service.spec.sweep import SweepSpec
from polsearch.service.storage import sweeps as sweep_store

log = logging.getLogger("polsearch.sweeps")


class SweepDriver:
    """Advances every running sweep of the database ``sessions`` opens."""

    def __init__(self, sessions: Callable[[], Session]) -> None:
        self.sessions = sessions

    def step(self) -> int:
        """One pass over the running sweeps; how many wrote decisions."""
        written = 0
        with self.sessions() as session:
            running = sweep_store.running_sweeps(session)
            if not running:
                return 0
            ids = [sweep.id for sweep in running]
            jobs = sweep_store.jobs_of_sweeps(session, sweep_ids=ids)
            values = sweep_store.last_values(session, sweep_ids=ids)
            for sweep in running:
                try:
                    written += self._advance(session, sweep, jobs[sweep.id], values)
                except Exception:  # one sweep's trouble must not stop the others (nor the runner)
                    session.rollback()
                    log.exception("sweep %s could not advance", sweep.id)
        return written

    def _advance(self, session: Session, sweep: Any, jobs: list[Any], values: dict[int, tuple]) -> bool:
        spec = SweepSpec.model_validate(sweep.spec)
        state = SweepState.from_dict(sweep.decisions)
        views = [_view(spec, job, values.get(job.id)) for job in jobs]
        actions = advance(spec, state, views)
        if not actions and state.to_dict() == sweep.decisions:
            return False
        of_config: dict[int, list[tuple[JobView, Any]]] = {}
        for view, job in zip(views, jobs):
            of_config.setdefault(view.config, []).append((view, job))
        requeue = [(job.id, {**job.spec, "budget": {**job.spec["budget"], spec.schedule.resource: budget}})
                   for config, budget in actions.promote for view, job in of_config.get(config, []) if view.can_go_on]
        create = [(config, job_spec["name"], job_spec) for config, _seed, job_spec in actions.create]
        return sweep_store.apply_decisions(session, sweep_id=sweep.id, version=sweep.version,
                                           decisions=state.to_dict(), done=state.done, create=create,
                                           requeue=requeue)


def _view(spec: SweepSpec, job: Any, last: tuple[float | None, float | None] | None) -> JobView:
    """What a decision reads of a job row: its state, its budget, its last held-out (or incumbent) value."""
    resource = spec.schedule.resource
    incumbent, validation = last if last is not None else (None, None)
    stop = set(job.stop_reason or {})
    return JobView(job_id=job.id, config=int(job.sweep_config), seed=int(job.spec["seed"]), state=job.state,
                   budget=job.spec["budget"].get(resource),
                   value=validation if spec.measured_on == "validation" else incumbent,
                   can_go_on=job.state != "succeeded" or stop <= {resource})
