"""``GET /metrics``: Prometheus text exposition of this app's registry."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from service.api.deps import app_state

router = APIRouter(tags=["metrics"])

_EXAMPLE = ('# TYPE gf_http_requests_total counter\n'
            'gf_http_requests_total{method="POST",route="/grasps",status="200"} 12.0\n'
            '# TYPE gf_queue_depth gauge\ngf_queue_depth 0.0\n')


@router.get("/metrics", summary="Prometheus metrics", response_class=Response,
            responses={200: {"content": {CONTENT_TYPE_LATEST: {"example": _EXAMPLE}}}})
async def metrics(request: Request) -> Response:
    """Requests by route and status code, latency per request and per pipeline stage,
    queue depth, running jobs and refusals (``queue_full``, ``timeout``)."""
    return Response(generate_latest(app_state(request).metrics.registry),
                    media_type=CONTENT_TYPE_LATEST)
