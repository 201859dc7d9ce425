"""Latency of ``POST /reconstruct`` (sequential requests, one image), p50 / p95.

Against a running service (loopback only)::

    graspfield serve --host 127.0.0.1 --port 8000 &
    python scripts/bench_reconstruct.py --image hand.png --url http://127.0.0.1:8000

or in-process, through the full app (``create_app`` + TestClient; the real checkpoints of
``--model-dir``, 1 worker × ``--threads`` torch threads)::

    python scripts/bench_reconstruct.py --image hand.png --in-process --model-dir model/checkpoints

``--image`` may also be ``DATA:SPLIT:INDEX`` (a render of a dataset grasp, e.g.
``/work/data/small:test:0``), saved as PNG first.
"""

from __future__ import annotations

import argparse
import io
import json
import statistics
import time
from pathlib import Path
from typing import Any

MAX_REQUESTS = 200


def image_bytes(spec: str) -> bytes:
    """PNG bytes of a file, or of render 0 of grasp INDEX of DATA:SPLIT:INDEX."""
    path = Path(spec)
    if path.is_file():
        return path.read_bytes()
    root, split, index = spec.rsplit(":", 2)
    import numpy as np
    from PIL import Image

    from training.dataset import read_shard, shard_paths

    remaining = int(index)
    for shard in shard_paths(root, split):
        rgb = read_shard(shard, ("rgb",))["rgb"]
        if remaining < len(rgb):
            buffer = io.BytesIO()
            Image.fromarray(np.asarray(rgb[remaining][0])).save(buffer, format="PNG")
            return buffer.getvalue()
        remaining -= len(rgb)
    raise ValueError(f"{spec}: no such grasp")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--image", required=True)
    parser.add_argument("--url", default=None, help="a running service (loopback)")
    parser.add_argument("--in-process", action="store_true")
    parser.add_argument("--model-dir", type=Path, default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--requests", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--fields", default="{}", help="JSON form fields, e.g. '{\"units\": \"cm\"}'")
    args = parser.parse_args()
    data = image_bytes(args.image)
    fields = json.loads(args.fields)
    n = min(max(args.requests, 1), MAX_REQUESTS)
    if args.in_process:
        from fastapi.testclient import TestClient

        from service.core.config import Settings
        from service.main import create_app

        settings = Settings(model_dir=args.model_dir, workers=1, torch_threads=args.threads)
        client: Any = TestClient(create_app(settings))
        client.__enter__()
        base = ""
    else:
        import httpx

        url = args.url or "http://127.0.0.1:8000"
        host = httpx.URL(url).host
        if host not in ("127.0.0.1", "localhost", "::1"):
            raise SystemExit(f"refusing non-loopback host {host!r}")
        client = httpx.Client(timeout=300.0)
        base = url
    seconds, statuses, stages = [], [], []
    for k in range(args.warmup + n):
        start = time.perf_counter()
        r = client.post(f"{base}/reconstruct", files={"image": ("image.png", data, "image/png")},
                        data=fields)
        elapsed = time.perf_counter() - start
        if k >= args.warmup:
            seconds.append(elapsed)
            statuses.append(r.status_code)
            if r.status_code == 200:
                stages.append(r.json()["timings_s"])
    seconds.sort()
    report = {
        "requests": n, "statuses": {str(s): statuses.count(s) for s in sorted(set(statuses))},
        "p50_s": statistics.median(seconds),
        "p95_s": seconds[min(len(seconds) - 1, int(round(0.95 * (len(seconds) - 1))))],
        "mean_stage_s": {k: statistics.mean(t[k] for t in stages if k in t)
                         for k in (stages[0] if stages else {})},
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
