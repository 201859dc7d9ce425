"""64 concurrent requests against 1 worker + a queue of 8: only 200 and 503, bounded."""

from __future__ import annotations

import asyncio
import resource
import threading
from pathlib import Path

import httpx
from service_doubles import box_points, double_factory, make_settings

from service.main import create_app


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def test_64_concurrent_requests_with_a_queue_of_8(model_dir: Path) -> None:
    factory = double_factory(delay_s=0.05)
    app = create_app(make_settings(model_dir, workers=1, queue=8), generator_factory=factory)
    body = {"points": box_points(n=1500).tolist(), "num_grasps": 2, "seed": 1}

    async def run() -> tuple[list[httpx.Response], int, int, str]:
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://test",
                                         timeout=60) as http:
                await http.post("/grasps", json=body)  # warm-up: imports, first allocations
                before = _peak_rss_mib()
                responses = await asyncio.gather(*(http.post("/grasps", json=body)
                                                   for _ in range(64)))
                ready = await http.get("/readyz")
                metrics = await http.get("/metrics")
                growth = _peak_rss_mib() - before
                return responses, ready.status_code, int(growth), metrics.text

    responses, ready_status, growth_mib, metrics_text = asyncio.run(run())
    statuses = [r.status_code for r in responses]
    assert set(statuses) <= {200, 503}
    ok, busy = statuses.count(200), statuses.count(503)
    assert ok >= 9 and busy >= 1 and ok + busy == 64
    for response in responses:
        if response.status_code == 503:
            assert int(response.headers["retry-after"]) >= 1
            assert set(response.json()) == {"detail"}
    pool = app.state.gf.pool
    assert pool.max_admitted <= pool.capacity == 9
    assert ready_status == 200
    assert growth_mib < 300, f"peak RSS grew by {growth_mib} MiB"
    # Work is done in the worker thread, with its torch thread count, never on the loop.
    calls = factory.doubles[0].calls
    assert {c["thread"].split("_")[0] for c in calls} == {"gf-worker"}
    assert {c["torch_threads"] for c in calls} == {1}
    assert threading.main_thread().name not in {c["thread"] for c in calls}
    assert f'gf_rejected_total{{reason="queue_full"}} {float(busy)}' in metrics_text
    assert 'status="503"' in metrics_text and "gf_queue_depth 0.0" in metrics_text


def test_parallel_workers_overlap(model_dir: Path) -> None:
    factory = double_factory(delay_s=0.3)
    app = create_app(make_settings(model_dir, workers=2, torch_threads=1, queue=0),
                     generator_factory=factory)
    body = {"points": box_points(n=500).tolist(), "num_grasps": 1}

    async def run() -> list[int]:
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://test") as http:
                responses = await asyncio.gather(*(http.post("/grasps", json=body)
                                                   for _ in range(3)))
                return [r.status_code for r in responses]

    statuses = asyncio.run(run())
    assert sorted(statuses) == [200, 200, 503]  # capacity 2 + 0 queue
    first, second = factory.doubles[0].calls
    assert first["thread"] != second["thread"]
    # The two 0.3 s jobs ran side by side in the two workers.
    assert max(first["start"], second["start"]) < min(first["end"], second["end"])
