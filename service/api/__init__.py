"""The REST API: one router per resource (``service.api.<resource>``), collected in :data:`router`."""

from fastapi import APIRouter, Depends

from service.api import algorithms, evaluate, health, jobs, objectives
from service.api import dashboard, replay
from service.api import workers
from service.api import asktell
from service.security import limit_active_jobs

router = APIRouter()
router.include_router(health.router)
router.include_router(algorithms.router)
router.include_router(objectives.router)
router.include_router(jobs.router, dependencies=[Depends(limit_active_jobs)])  # 429 on POST /v1/jobs at the cap
router.include_router(asktell.router)
router.include_router(evaluate.router)
router.include_router(replay.router)
router.include_router(dashboard.router)
router.include_router(workers.router)

__all__ = ["router"]
