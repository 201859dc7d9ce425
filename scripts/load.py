"""Load test of a running graspfield service (loopback only, bounded in count and time).

Sends ``POST /grasps`` (JSON points of an 8 cm box) from 1 and 4 concurrent clients and
prints p50/p95 latency, throughput and status codes as a Markdown table::

    make run &                                   # or: graspfield serve
    python scripts/load.py --url http://127.0.0.1:8000 --requests 40 --duration 60

It starts nothing unless ``--start-test-double`` is given, which serves the tests' honest
test double (tests/service/service_doubles.py) in-process on a free loopback port — for
measuring the service's own overhead, never the model.
"""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import json
import socket
import statistics
import sys
import threading
import time
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import numpy as np

LOOPBACK_NAMES = {"localhost"}
MAX_REQUESTS = 1000
MAX_DURATION_S = 600.0


def check_loopback(url: str) -> str:
    """``url`` if its host is a loopback address; raises ValueError otherwise."""
    host = urlsplit(url).hostname or ""
    if host in LOOPBACK_NAMES:
        return url
    try:
        if ipaddress.ip_address(host).is_loopback:
            return url
    except ValueError:
        pass
    raise ValueError(f"refusing non-loopback host {host!r}: this script only loads 127.0.0.1")


def object_points(n: int = 2000, size_m: float = 0.08, seed: int = 0) -> list[list[float]]:
    """Points on an ``size_m`` box surface (metres)."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(-0.5, 0.5, size=(n, 3))
    axis = rng.integers(0, 3, size=n)
    points[np.arange(n), axis] = np.sign(points[np.arange(n), axis]) * 0.5
    return (points * size_m).tolist()


async def run_level(url: str, concurrency: int, requests: int, duration_s: float,
                    num_grasps: int, timeout_s: float) -> dict[str, object]:
    """``requests`` POSTs (stopping early after ``duration_s``) from ``concurrency`` clients."""
    body = {"points": object_points(), "num_grasps": num_grasps, "seed": 0}
    latencies: list[float] = []
    statuses: dict[int, int] = {}
    issued = 0
    deadline = time.perf_counter() + duration_s

    async def client(http: httpx.AsyncClient) -> None:
        nonlocal issued
        while issued < requests and time.perf_counter() < deadline:
            issued += 1
            start = time.perf_counter()
            try:
                response = await http.post("/grasps", json=body)
                status = response.status_code
            except httpx.HTTPError:
                status = 0
            if status == 200:
                latencies.append(time.perf_counter() - start)
            statuses[status] = statuses.get(status, 0) + 1

    async with httpx.AsyncClient(base_url=url, timeout=timeout_s, trust_env=False) as http:
        await http.post("/grasps", json=body)  # warm-up, not counted
        start = time.perf_counter()
        await asyncio.gather(*(client(http) for _ in range(concurrency)))
        elapsed = time.perf_counter() - start
    ordered = sorted(latencies)

    def percentile(p: float) -> float:
        if not ordered:
            return float("nan")
        return ordered[min(len(ordered) - 1, int(round(p / 100 * (len(ordered) - 1))))]

    return {"concurrency": concurrency, "num_grasps": num_grasps, "requests": sum(statuses.values()),
            "ok": len(latencies), "statuses": statuses, "p50_s": percentile(50),
            "p95_s": percentile(95),
            "mean_s": statistics.fmean(latencies) if latencies else float("nan"),
            "throughput_rps": len(latencies) / elapsed if elapsed > 0 else 0.0,
            "elapsed_s": elapsed}


def _start_test_double(workers: int) -> str:
    import tempfile

    import uvicorn

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "service"))
    from service_doubles import HandPlacingDouble, write_checkpoint

    from service.core.config import Settings
    from service.main import create_app

    model_dir = Path(tempfile.mkdtemp(prefix="gf-load-"))
    write_checkpoint(model_dir / "double.safetensors", "test-double")
    app = create_app(Settings(model_dir=model_dir, workers=workers, torch_threads=1),
                     generator_factory=lambda p, h, t: HandPlacingDouble(p, h, t))
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    threading.Thread(target=server.run, daemon=True).start()
    url = f"http://127.0.0.1:{port}"
    for _ in range(200):
        try:
            if httpx.get(url + "/readyz", timeout=1, trust_env=False).status_code == 200:
                return url
        except httpx.HTTPError:
            pass
        time.sleep(0.05)
    raise RuntimeError("test-double server did not become ready")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000")
    parser.add_argument("--requests", type=int, default=40, help=f"per level, ≤ {MAX_REQUESTS}")
    parser.add_argument("--duration", type=float, default=60.0,
                        help=f"seconds per level, ≤ {MAX_DURATION_S:g}")
    parser.add_argument("--concurrency", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--num-grasps", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--timeout", type=float, default=120.0, help="per request, seconds")
    parser.add_argument("--json", type=Path, help="also write the results here")
    parser.add_argument("--start-test-double", action="store_true",
                        help="serve the tests' test double in-process (service overhead only)")
    parser.add_argument("--workers", type=int, default=1, help="with --start-test-double")
    args = parser.parse_args(argv)
    if not 1 <= args.requests <= MAX_REQUESTS or not 0 < args.duration <= MAX_DURATION_S:
        parser.error(f"--requests must be 1..{MAX_REQUESTS}, --duration 0..{MAX_DURATION_S:g}")
    if any(not 1 <= c <= 16 for c in args.concurrency):
        parser.error("--concurrency must be 1..16")
    url = _start_test_double(args.workers) if args.start_test_double else args.url
    try:
        check_loopback(url)
    except ValueError as exc:
        parser.error(str(exc))
    info = httpx.get(url + "/models", timeout=10, trust_env=False).json()
    model = info.get("default")
    results = [asyncio.run(run_level(url, c, args.requests, args.duration, g, args.timeout))
               for g in args.num_grasps for c in args.concurrency]
    print(f"model: {model}  url: {url}")
    print("| num_grasps | clients | requests | ok | p50 s | p95 s | throughput req/s | statuses |")
    print("|---|---|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['num_grasps']} | {r['concurrency']} | {r['requests']} | {r['ok']} | "
              f"{r['p50_s']:.3f} | {r['p95_s']:.3f} | {r['throughput_rps']:.2f} | "
              f"{r['statuses']} |")
    if args.json:
        args.json.write_text(json.dumps({"model": model, "url": url, "results": results},
                                        indent=2, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
