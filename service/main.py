"""The FastAPI app: ``create_app(settings, generator_factory)``.

The lifespan starts the worker pool and loads every checkpoint of the model directory
(bundled ``model/checkpoints/`` when ``GF_MODEL_DIR`` is unset) before the server accepts
requests; ``/readyz`` answers 200 only when all of them loaded. Run it with
``graspfield serve`` or ``uvicorn --factory service.main:create_app``.
"""

from __future__ import annotations

import gc
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse

from model import __version__
from service.api.deps import AppState
from service.api.routes import grasps, health, metrics, models, reconstruct
from service.core.config import Settings
from service.metrics import MetricsMiddleware, ServiceMetrics
from service.registry import GeneratorFactory, ModelRegistry, default_generator_factory
from service.schemas import GraspJSONRequest, GraspResponse, ReconstructResponse
from service.workers import JobCancelled, JobTimeout, QueueFull, WorkerPool

log = logging.getLogger("service")

DESCRIPTION = """Grasping Field (3DV 2020) as a service: upload an object, get human grasps
(hand mesh from the field, fitted MANO-style hand, contact and penetration metrics).
Lengths are in the request's `units` and frame; errors are `{"detail": ...}`."""


def create_app(settings: Settings | None = None,
               generator_factory: GeneratorFactory | None = None) -> FastAPI:
    """Build the app.

    Parameters
    ----------
    settings : Settings, optional
        Default: read from the ``GF_*`` environment.
    generator_factory : callable, optional
        ``(checkpoint_path, hand_model_path, threads) -> generator``; default
        ``model.pipeline.generator.Generator.from_checkpoint``. Tests inject a double here.
    """
    settings = settings if settings is not None else Settings()
    factory = generator_factory if generator_factory is not None else default_generator_factory
    logging.getLogger("service").setLevel(settings.log_level.upper())
    service_metrics = ServiceMetrics()
    state = AppState(
        settings=settings, registry=ModelRegistry(settings.resolved_model_dir),
        pool=WorkerPool(settings.workers, settings.threads_per_worker, settings.queue,
                        settings.timeout_s, on_change=service_metrics.pool_changed),
        metrics=service_metrics)

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        state.pool.start()
        await state.pool.run_setup(state.registry.load, factory, settings.hand_model,
                                   settings.threads_per_worker)
        if settings.warmup:
            spent = await state.pool.run_setup(state.registry.warm_up, settings.warmup)
            log.info("warm-up: %d generation(s) per grasp model in %.1f s", settings.warmup,
                     spent)
        # Everything loaded so far (torch, the models) lives as long as the process: move it
        # out of the cyclic collector's reach, so that a request's full collections do not
        # traverse it. Measured: building one grasp's JSON (a 40k-vertex GF mesh) took
        # 0.3-0.7 s, nearly all of it in collections, and 0.03 s after the freeze.
        gc.collect()
        gc.freeze()
        reasons = state.not_ready_reasons()
        if reasons:
            log.error("not ready: %s", "; ".join(reasons))
        else:
            log.info("ready: models %s, %d worker(s) × %d torch thread(s), queue %d",
                     ", ".join(state.registry.models), settings.workers,
                     settings.threads_per_worker, settings.queue)
        try:
            yield
        finally:
            state.pool.shutdown()

    app = FastAPI(title="graspfield", version=__version__, description=DESCRIPTION,
                  lifespan=lifespan)
    app.state.gf = state
    for module in (grasps, reconstruct, models, health, metrics):
        app.include_router(module.router)
    _install_error_handlers(app, state)
    app.add_middleware(MetricsMiddleware, metrics=service_metrics)
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins,
                           allow_methods=["GET", "POST"], allow_headers=["*"])
    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]
    return app


def _install_error_handlers(app: FastAPI, state: AppState) -> None:
    async def queue_full(_: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, QueueFull)
        state.metrics.rejected.labels(reason="queue_full").inc()
        return JSONResponse({"detail": str(exc)}, status_code=503,
                            headers={"Retry-After": str(exc.retry_after_s)})

    async def timed_out(_: Request, exc: Exception) -> JSONResponse:
        state.metrics.rejected.labels(reason="timeout").inc()
        detail = str(exc) if isinstance(exc, JobTimeout) else "request timed out"
        return JSONResponse({"detail": detail}, status_code=504)

    async def unexpected(_: Request, exc: Exception) -> JSONResponse:
        # The trace goes to the log, never to the caller.
        log.error("unhandled error", exc_info=(type(exc), exc, exc.__traceback__))
        return JSONResponse({"detail": "internal server error"}, status_code=500)

    app.add_exception_handler(QueueFull, queue_full)
    app.add_exception_handler(JobTimeout, timed_out)
    app.add_exception_handler(JobCancelled, timed_out)
    app.add_exception_handler(Exception, unexpected)


def _openapi(app: FastAPI) -> dict[str, Any]:
    # /grasps reads its body itself (streaming limits, two content types), so its body and
    # response schemas are registered here rather than through a handler signature.
    if app.openapi_schema is None:
        schema = get_openapi(title=app.title, version=app.version, description=app.description,
                             routes=app.routes)
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        for model in (GraspJSONRequest, GraspResponse, ReconstructResponse):
            model_schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
            components.update(model_schema.pop("$defs", {}))
            components[model.__name__] = model_schema
        app.openapi_schema = schema
    return app.openapi_schema
