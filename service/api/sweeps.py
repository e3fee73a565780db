"""``/v1/sweeps``: tune a base job's own settings with successive halving (one job per configuration and seed)."""

from __future__ import annotations

import time

from fastapi import APIRouter, Query, Response
from sqlalchemy.orm import Session

from polsearch.service.engine.sweep_results import best_spec, leaderboard, rung_decisions
from polsearch.service.api.auth import OwnSweep, PrincipalDep, SubmitAccess
from polsearch.service.api.dependencies import Offset, OwnerFilter, RegistryDep, SessionDep, SettingsDep, SweepIdDep
from polsearch.service.api.schemas import Page, SweepPublic, SweepResults, errors, sweep_public
from polsearch.service.engine.sweeps import SweepState, initial_state
from polsearch.service.spec.sweep import SweepSpec, check_sweep
from polsearch.service.storage import store
from polsearch.service.storage import sweeps as sweep_store
from polsearch.service.storage.models import SweepModel

router = APIRouter(prefix="/v1/sweeps", tags=["sweeps"])

# How long deleting a sweep with running jobs waits for their runners to stop them.
DELETE_WAIT_S = 10.0


def _public(session: Session, sweep: SweepModel) -> SweepPublic:
    return sweep_public(sweep, sweep_store.jobs_of_sweeps(session, sweep_ids=[sweep.id])[sweep.id])


@router.post("", status_code=201, response_model=SweepPublic, dependencies=SubmitAccess,
             responses=errors(400, 413, 429))
def create_sweep(spec: SweepSpec, session: SessionDep, settings: SettingsDep, registry: RegistryDep,
                 principal: PrincipalDep) -> SweepPublic:
    """Check the sweep (caps; its first configuration's job is built), then start it: the job runners create
    and continue its jobs as successive halving decides."""
    check_sweep(spec, registry, settings)
    sweep = sweep_store.create_sweep(session, name=spec.name, spec=spec.model_dump(mode="json"),
                                     decisions=initial_state(spec).to_dict(), owner=principal.owner)
    return _public(session, sweep)


@router.get("", response_model=Page[SweepPublic], responses=errors())
def list_sweeps(session: SessionDep, owner: OwnerFilter = None, limit: int = Query(50, ge=1, le=1000),
                offset: Offset = 0) -> Page[SweepPublic]:
    """Sweeps, newest first, optionally of one owner."""
    items, total = sweep_store.list_sweeps(session, owner=owner, limit=limit, offset=offset)
    jobs = sweep_store.jobs_of_sweeps(session, sweep_ids=[s.id for s in items])  # one query for the page's jobs
    return Page[SweepPublic](items=[sweep_public(s, jobs[s.id]) for s in items], total=total, limit=limit,
                             offset=offset)


@router.get("/{sweep_id}", response_model=SweepPublic, responses=errors(404))
def get_sweep(sweep_id: SweepIdDep, session: SessionDep) -> SweepPublic:
    """State, progress per rung, and jobs by state."""
    return _public(session, sweep_store.get_sweep(session, sweep_id=sweep_id))


@router.get("/{sweep_id}/results", response_model=SweepResults, responses=errors(404))
def get_results(sweep_id: SweepIdDep, session: SessionDep) -> SweepResults:
    """The leaderboard (each configuration at its highest rung, best first) and every rung's decisions."""
    sweep = sweep_store.get_sweep(session, sweep_id=sweep_id)
    spec, state = SweepSpec.model_validate(sweep.spec), SweepState.from_dict(sweep.decisions)
    return SweepResults(sweep_id=sweep.id, state=sweep.state, measured_on=spec.measured_on,
                        leaderboard=leaderboard(spec, state), rungs=rung_decisions(spec, state))


@router.get("/{sweep_id}/best-spec", response_model=dict, responses=errors(404, 409))
def get_best_spec(sweep_id: SweepIdDep, session: SessionDep) -> dict:
    """The base job spec with the leading configuration's settings at the full budget, ready for ``POST /v1/jobs``."""
    sweep = sweep_store.get_sweep(session, sweep_id=sweep_id)
    spec = best_spec(SweepSpec.model_validate(sweep.spec), SweepState.from_dict(sweep.decisions))
    if spec is None:
        raise store.Conflict(f"sweep {sweep_id} has judged no configuration yet")
    return spec


@router.post("/{sweep_id}/cancel", response_model=SweepPublic, dependencies=OwnSweep, responses=errors(404, 409))
def cancel_sweep(sweep_id: SweepIdDep, session: SessionDep, principal: PrincipalDep) -> SweepPublic:
    """Stop deciding and cancel the sweep's jobs that have not ended (409 if it has ended)."""
    return _public(session, sweep_store.cancel_sweep(session, sweep_id=sweep_id, by=principal.owner))


@router.delete("/{sweep_id}", status_code=204, dependencies=OwnSweep, responses=errors(404, 409))
def delete_sweep(sweep_id: SweepIdDep, session: SessionDep, principal: PrincipalDep) -> Response:
    """Delete the sweep with its jobs; a running sweep is cancelled first (409 if its jobs have not stopped in time)."""
    if sweep_store.get_sweep(session, sweep_id=sweep_id).state == "running":
        try:
            sweep_store.cancel_sweep(session, sweep_id=sweep_id, by=principal.owner)
        except store.Conflict:  # it has just ended by itself
            pass
    deadline = time.monotonic() + DELETE_WAIT_S
    while True:
        try:
            sweep_store.delete_sweep(session, sweep_id=sweep_id)
            return Response(status_code=204)
        except store.Conflict:
            if time.monotonic() > deadline:
                raise
            session.rollback()  # a fresh snapshot for the next look
            time.sleep(0.1)
