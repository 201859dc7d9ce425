"""``GET /healthz`` (process alive) and ``GET /readyz`` (models loaded, workers up)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from service.api.deps import app_state
from service.schemas import Health, Readiness

router = APIRouter(tags=["health"])

_READY_EXAMPLE = {"ready": True, "models": ["gf-grasp-cpu"], "workers": 1, "running": 0,
                  "waiting": 0, "capacity": 9, "detail": None}
_NOT_READY_EXAMPLE = {"ready": False, "models": [], "workers": 1, "running": 0, "waiting": 0,
                      "capacity": 9,
                      "detail": "no checkpoint (*.safetensors) in /models"}


@router.get("/healthz", response_model=Health, summary="Liveness: the process answers",
            responses={200: {"content": {"application/json": {"example": {"status": "alive"}}}}})
async def healthz() -> Health:
    """Always 200 while the event loop runs; says nothing about models."""
    return Health()


@router.get("/readyz", response_model=Readiness, summary="Readiness: models loaded, workers up",
            responses={200: {"content": {"application/json": {"example": _READY_EXAMPLE}}},
                       503: {"model": Readiness, "description": "Not ready (reason in detail)",
                             "content": {"application/json": {"example": _NOT_READY_EXAMPLE}}}})
async def readyz(request: Request) -> JSONResponse:
    """200 when every checkpoint of the model directory is loaded and the workers run;
    503 with the reasons otherwise (no checkpoint, a checkpoint that failed to load)."""
    state = app_state(request)
    reasons = state.not_ready_reasons()
    body = Readiness(ready=not reasons, models=list(state.registry.models),
                     workers=state.pool.workers, running=state.pool.running,
                     waiting=state.pool.waiting, capacity=state.pool.capacity,
                     detail="; ".join(reasons) if reasons else None)
    return JSONResponse(body.model_dump(), status_code=503 if reasons else 200)
