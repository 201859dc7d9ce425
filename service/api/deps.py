"""Per-app state shared by the routes (``app.state.gf``)."""

from __future__ import annotations

from dataclasses import dataclass

from fastapi import HTTPException, Request

from service.core.config import Settings
from service.metrics import ServiceMetrics
from service.registry import LoadedModel, ModelRegistry
from service.workers import WorkerPool


@dataclass
class AppState:
    settings: Settings
    registry: ModelRegistry
    pool: WorkerPool
    metrics: ServiceMetrics

    def not_ready_reasons(self) -> list[str]:
        """Empty when every model is loaded and the workers are up."""
        reasons = self.registry.not_ready_reasons()
        if not self.pool.started:
            reasons.append("worker pool is not running")
        return reasons

    def require_model(self, name: str | None, task: str | None = None) -> LoadedModel:
        """The model called ``name`` (default: the first, of ``task`` when given).

        503 if not ready or no model of ``task`` is loaded; 422 if ``name`` is unknown or
        serves another task.
        """
        reasons = self.not_ready_reasons()
        if reasons:
            raise HTTPException(503, f"service not ready: {'; '.join(reasons)}",
                                headers={"Retry-After": "10"})
        if name is None:
            if task is None:
                model = self.registry.default
                assert model is not None  # ready implies at least one model
                return model
            for candidate in self.registry.models.values():
                if model_task(candidate) == task:
                    return candidate
            raise HTTPException(503, f"no {task} model is loaded (see GET /models)",
                                headers={"Retry-After": "10"})
        if name not in self.registry.models:
            known = ", ".join(self.registry.models)
            raise HTTPException(422, f"unknown model {name!r}; available: {known}")
        model = self.registry.models[name]
        if task is not None and model_task(model) != task:
            raise HTTPException(422, f"model {name!r} serves {model_task(model)}, not {task}")
        return model


def model_task(model: LoadedModel) -> str:
    """The task a loaded model serves (``grasp_synthesis`` unless its info says otherwise)."""
    return str(model.info.get("task", "grasp_synthesis"))


def app_state(request: Request) -> AppState:
    """The :class:`AppState` of the app serving ``request``."""
    state: AppState = request.app.state.gf
    return state
