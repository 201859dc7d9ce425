"""GET /healthz, /readyz, /models, /metrics and the OpenAPI document."""

from __future__ import annotations

from typing import Any

from service_doubles import box_points


def test_healthz(client: Any) -> None:
    response = client.get("/healthz")
    assert response.status_code == 200 and response.json() == {"status": "alive"}


def test_readyz_when_ready(client: Any) -> None:
    body = client.get("/readyz").json()
    assert body == {"ready": True, "models": ["alpha", "beta"], "workers": 1, "running": 0,
                    "waiting": 0, "capacity": 9, "detail": None}


def test_models_lists_model_cards(client: Any) -> None:
    body = client.get("/models").json()
    assert body["default"] == "alpha"
    alpha, beta = body["models"]
    assert (alpha["name"], alpha["default"], beta["name"], beta["default"]) == (
        "alpha", True, "beta", False)
    assert alpha["task"] == "grasp_synthesis" and alpha["checkpoint"] == "a.safetensors"
    assert alpha["evaluation"] == {"contact_ratio_pct": 88.0}
    assert alpha["hand_model"]["name"] == "open-hand-right-v1"
    assert len(alpha["hand_model"]["sha256"]) == 64
    assert alpha["config"]["threads"] == 1  # the worker's torch threads reached the factory


def test_metrics_count_requests_status_codes_and_stages(client: Any) -> None:
    client.post("/grasps", json={"points": box_points().tolist(), "num_grasps": 1})
    client.post("/grasps", json={"points": box_points().tolist(), "num_grasps": 1000})
    client.get("/nowhere")
    response = client.get("/metrics")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/plain")
    text = response.text
    assert 'gf_http_requests_total{method="POST",route="/grasps",status="200"} 1.0' in text
    assert 'gf_http_requests_total{method="POST",route="/grasps",status="422"} 1.0' in text
    assert 'route="unmatched",status="404"' in text  # unknown paths share one label
    for stage in ("read", "queue", "decode", "validate", "generate", "serialize"):
        assert f'gf_stage_duration_seconds_count{{stage="{stage}"}} 1.0' in text
    assert "gf_queue_depth 0.0" in text and "gf_jobs_running 0.0" in text
    assert 'gf_http_request_duration_seconds_bucket{le="2.0",method="POST",route="/grasps"}' in text


def test_openapi_documents_every_endpoint_with_examples(client: Any) -> None:
    schema = client.get("/openapi.json").json()
    paths = schema["paths"]
    assert set(paths) == {"/grasps", "/reconstruct", "/models", "/healthz", "/readyz", "/metrics"}
    for path, methods in paths.items():
        for operation in methods.values():
            ok = operation["responses"]["200"]["content"]
            assert (any("example" in media for media in ok.values())
                    or path in ("/grasps", "/reconstruct")), path
    grasps = paths["/grasps"]["post"]
    body = grasps["requestBody"]["content"]
    assert set(body) == {"multipart/form-data", "application/json"}
    assert all("example" in media for media in body.values())
    assert {"400", "413", "415", "422", "503", "504"} <= set(grasps["responses"])
    assert all("example" in r["content"]["application/json"]
               for code, r in grasps["responses"].items() if code != "200")
    assert "model/gltf-binary" in grasps["responses"]["200"]["content"]
    components = schema["components"]["schemas"]
    assert {"GraspJSONRequest", "GraspResponse", "GraspOut", "FittedHandOut",
            "ReconstructResponse"} <= set(components)
    recon = paths["/reconstruct"]["post"]
    assert set(recon["requestBody"]["content"]) == {"multipart/form-data"}
    assert {"400", "413", "415", "422", "503", "504"} <= set(recon["responses"])
    assert "model/gltf-binary" in recon["responses"]["200"]["content"]
    assert client.get("/docs").status_code == 200
