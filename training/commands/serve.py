"""``graspfield serve``: the REST service (FastAPI + uvicorn), one process.

Settings come from ``GF_*`` environment variables (``service/core/config.py``); the
options here override the most common ones. Scale out with more processes/containers
behind a load balancer (docker/README.md), not with uvicorn workers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def serve(
    host: Annotated[str, typer.Option(help="Interface to bind (0.0.0.0 in a container).")]
    = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port.")] = 8000,
    model_dir: Annotated[Path | None, typer.Option(
        help="Checkpoint directory (default: GF_MODEL_DIR, else the bundled checkpoints).")]
    = None,
    workers: Annotated[int | None, typer.Option(
        help="Inference worker threads (default: GF_WORKERS, else 1).")] = None,
) -> None:
    """Serve POST /grasps, GET /models, /healthz, /readyz, /metrics and /docs."""
    import uvicorn

    from service.core.config import Settings
    from service.main import create_app

    overrides: dict[str, object] = {}
    if model_dir is not None:
        overrides["model_dir"] = model_dir
    if workers is not None:
        overrides["workers"] = workers
    try:
        settings = Settings(**overrides)  # type: ignore[arg-type]
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    uvicorn.run(create_app(settings), host=host, port=port, log_level=settings.log_level,
                proxy_headers=True, timeout_graceful_shutdown=int(settings.timeout_s) + 5)
