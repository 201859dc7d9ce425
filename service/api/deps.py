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

    def require_model(self, name: str | None) -> LoadedModel:
        """The model called ``name`` (default: the first); 503 if not ready, 422 if unknown."""
        reasons = self.not_ready_reasons()
        if reasons:
            raise HTTPException(503, f"service not ready: {'; '.join(reasons)}",
                                headers={"Retry-After": "10"})
        if name is None:
            model = self.registry.default
            assert model is not None  # ready implies at least one model
            return model
        if name not in self.registry.models:
            known = ", ".join(self.registry.models)
            raise HTTPException(422, f"unknown model {name!r}; available: {known}")
        return self.registry.models[name]


def app_state(request: Request) -> AppState:
    """The :class:`AppState` of the app serving ``request``."""
    state: AppState = request.app.state.gf
    return state
