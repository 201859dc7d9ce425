"""Bad input: honest status codes, JSON ``{"detail": ...}``, no stack traces, no hangs."""

from __future__ import annotations

import asyncio
import io
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import trimesh
from service_doubles import box_points, double_factory, make_settings, write_checkpoint

from service.main import create_app

MiB = 2**20


def _assert_error(response: Any, status: int, *needles: str) -> str:
    assert response.status_code == status, response.text
    body = response.json()
    assert set(body) == {"detail"}
    text = str(body["detail"])
    assert "Traceback" not in response.text and 'File "' not in response.text
    for needle in needles:
        assert needle in text, text
    return text


def _npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


# -- 413 ----------------------------------------------------------------------------------------

def test_60_mb_upload_is_refused_from_its_content_length(client: Any) -> None:
    chunks_read = 0

    def body() -> Any:
        nonlocal chunks_read
        for _ in range(60):
            chunks_read += 1
            yield b"\0" * MiB

    response = client.post("/grasps", content=body(),
                           headers={"content-type": "multipart/form-data; boundary=x",
                                    "content-length": str(60 * MiB)})
    _assert_error(response, 413, "50 MiB")
    assert client.get("/readyz").status_code == 200


async def _stream(app: Any, chunks: int, chunk_size: int, counter: list[int]) -> httpx.Response:
    async def body() -> AsyncIterator[bytes]:
        boundary = b"--b\r\nContent-Disposition: form-data; name=\"file\"; filename=\"o.xyz\""
        yield boundary + b"\r\n\r\n"
        for _ in range(chunks):
            counter[0] += 1
            yield b"0.0 0.0 0.0\n" * (chunk_size // 12)

    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url="http://test") as http:
        # No Content-Length (chunked): the limit is enforced while streaming.
        return await http.post("/grasps", content=body(),
                               headers={"content-type": "multipart/form-data; boundary=b"})


def test_chunked_upload_stops_at_the_limit_without_reading_it_all(model_dir: Path) -> None:
    app = create_app(make_settings(model_dir, max_upload_mb=1.0),
                     generator_factory=double_factory())

    async def run() -> tuple[httpx.Response, int]:
        async with app.router.lifespan_context(app):
            counter = [0]
            response = await _stream(app, chunks=60, chunk_size=MiB, counter=counter)
            return response, counter[0]

    response, chunks = asyncio.run(run())
    _assert_error(response, 413, "1 MiB")
    assert chunks <= 3  # of 60 MiB offered, about 1 MiB was read


def test_json_body_over_the_limit(make_client: Any) -> None:
    client = make_client(max_upload_mb=0.01)
    response = client.post("/grasps", json={"points": box_points().tolist()})
    _assert_error(response, 413)


# -- 400 ----------------------------------------------------------------------------------------

def test_truncated_binary_ply(client: Any) -> None:
    data = trimesh.creation.box((0.08, 0.08, 0.08)).export(file_type="ply")
    response = client.post("/grasps", files={"file": ("o.ply", data[: len(data) // 2])})
    _assert_error(response, 400, ".ply")


def test_truncated_ascii_ply(client: Any) -> None:
    data = trimesh.creation.icosphere(subdivisions=3, radius=0.05).export(file_type="ply",
                                                                           encoding="ascii")
    data = data.encode() if isinstance(data, str) else data
    response = client.post("/grasps", files={"file": ("o.ply", data[:-200])})
    _assert_error(response, 400, "truncated or malformed .ply")


@pytest.mark.parametrize(("name", "data", "needle"), [
    ("o.npy", b"\x93NUMPY garbage", ".npy"),
    ("o.npy", b"", "empty"),
    ("o.xyz", b"0 0 0\n1 2\n", "x y z"),
    ("o.csv", b"\xff\xfe\x00binary", "UTF-8"),
    ("o.glb", b"glTF\x02\x00\x00\x00garbage", ".glb"),
    ("o.off", b"OFF\n8 12 0\n0 0 0\n", ".off"),
    ("o.stl", b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0", "no mesh or points"),
    ("o.stl", b"\0" * 80 + b"\x05\0\0\0" + b"\0" * 20, "no mesh or points"),
    ("o.obj", b"v 0 0 0\nv 1 1", "malformed .obj"),
])
def test_unreadable_files(client: Any, name: str, data: bytes, needle: str) -> None:
    _assert_error(client.post("/grasps", files={"file": (name, data)}), 400, needle)


def test_pickled_npy_is_refused_not_loaded(client: Any) -> None:
    buffer = io.BytesIO()
    np.save(buffer, np.array([{"x": 1}], dtype=object), allow_pickle=True)
    response = client.post("/grasps", files={"file": ("o.npy", buffer.getvalue())})
    _assert_error(response, 400, ".npy")


def test_malformed_json_and_multipart(client: Any) -> None:
    _assert_error(client.post("/grasps", content=b"{\"points\": [",
                              headers={"content-type": "application/json"}), 400, "JSON")
    _assert_error(client.post("/grasps", content=b"--nope\r\nbroken",
                              headers={"content-type": "multipart/form-data"}), 400)


# -- 415 ----------------------------------------------------------------------------------------

PNG = b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + b"\x00" * 64


def test_png_sent_as_a_point_cloud(client: Any) -> None:
    _assert_error(client.post("/grasps", files={"file": ("cloud.ply", PNG)}), 415, "PNG image")
    _assert_error(client.post("/grasps", files={"file": ("cloud.xyz", PNG)}), 415, "PNG image")
    _assert_error(client.post("/grasps", files={"file": ("photo.png", PNG, "image/png")}), 415,
                  "unsupported object file type: .png")


def test_unsupported_body_type(client: Any) -> None:
    _assert_error(client.post("/grasps", content=b"1 2 3", headers={"content-type": "text/plain"}),
                  415, "multipart/form-data")


# -- 422 ----------------------------------------------------------------------------------------

@pytest.mark.parametrize(("params", "field"), [
    ({"num_grasps": 1000}, "num_grasps"), ({"num_grasps": 0}, "num_grasps"),
    ({"units": "inch"}, "units"), ({"seed": -1}, "seed"), ({"refine": "maybe"}, "refine"),
    ({"num_grasp": 2}, "num_grasp"), ({"gravity": "0,0,0"}, "gravity"),
    ({"gravity": "0,1"}, "gravity"), ({"hold_test": "maybe"}, "hold_test"),
])
def test_invalid_parameters_json_and_form(client: Any, params: dict[str, Any], field: str) -> None:
    json_response = client.post("/grasps", json={"points": box_points().tolist(), **params})
    form_response = client.post("/grasps", files={"file": ("o.npy", _npy(box_points()))},
                                data={k: str(v) for k, v in params.items()})
    for response in (json_response, form_response):
        assert response.status_code == 422, response.text
        detail = response.json()["detail"]
        assert any(field in error["loc"] for error in detail)


def test_num_grasps_1000_never_reaches_the_generator(client: Any) -> None:
    client.post("/grasps", files={"file": ("o.npy", _npy(box_points()))},
                data={"num_grasps": "1000"})
    assert client.doubles[0].calls == []


def test_nan_and_inf_coordinates(client: Any) -> None:
    points = box_points()
    points[[3, 7]] = np.nan
    _assert_error(client.post("/grasps", content=f'{{"points": {points.tolist()}}}'
                              .replace("nan", "NaN"), headers={"content-type": "application/json"}),
                  422, "2 of 2000 points have NaN")
    points[3] = np.inf
    _assert_error(client.post("/grasps", files={"file": ("o.npy", _npy(points))}), 422, "NaN")
    text = "\n".join(["nan 0 0"] + ["0.01 0.02 0.03"] * 200)
    _assert_error(client.post("/grasps", files={"file": ("o.xyz", text.encode())}), 422, "NaN")


def test_too_few_points(client: Any) -> None:
    _assert_error(client.post("/grasps", json={"points": box_points(n=99).tolist()}), 422,
                  "99 points", "at least 100")


def test_points_of_the_wrong_shape(client: Any) -> None:
    _assert_error(client.post("/grasps", json={"points": [[0, 0]] * 200}), 422, "(N, 3)")
    _assert_error(client.post("/grasps", json={"points": "all of them"}), 422, "points")
    _assert_error(client.post("/grasps", json={"num_grasps": 2}), 422, "points")
    _assert_error(client.post("/grasps", files={"file": ("o.npy", _npy(np.zeros((200, 4))))}),
                  422, "(200, 4)")
    _assert_error(client.post("/grasps", data={"num_grasps": "2"},
                              files={"other": ("o.npy", b"x")}), 422, "'file'")


def test_degenerate_clouds(client: Any) -> None:
    t = np.linspace(0.0, 0.1, 500)[:, None]
    line = t * np.array([[1.0, 2.0, 0.5]])
    _assert_error(client.post("/grasps", json={"points": line.tolist()}), 422, "on a line")
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(0, 0.1, (500, 2)), np.full(500, 0.3)]
    _assert_error(client.post("/grasps", json={"points": plane.tolist()}), 422, "plane")
    single = np.ones((200, 3))
    _assert_error(client.post("/grasps", json={"points": single.tolist()}), 422, "one point")
    flat = trimesh.Trimesh([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], [[0, 1, 2]])
    _assert_error(client.post("/grasps", files={"file": ("flat.stl", flat.export(file_type="stl"))}),
                  422, "plane")


def test_object_size_names_the_size_and_the_units(client: Any) -> None:
    # An 8 cm box sent in millimetres but declared as metres: 80 m wide.
    text = _assert_error(client.post("/grasps", json={"points": (box_points() * 1000).tolist()}),
                         422, "too large", "units='m'", "cm")
    assert "136.6 m" in text  # an 80 m box is ~137 m across (its largest extent)
    text = _assert_error(client.post("/grasps", json={"points": box_points(0.01).tolist()}), 422,
                         "too small", "units='m'")
    small = client.post("/grasps", json={"points": (box_points(0.08) * 0.1).tolist(),
                                         "units": "cm"})
    _assert_error(small, 422, "too small", "units='cm'")


def test_unknown_model(client: Any) -> None:
    _assert_error(client.post("/grasps", json={"points": box_points().tolist(), "model": "zeta"}),
                  422, "unknown model 'zeta'", "alpha", "beta")


def test_unacceptable_accept_header(client: Any) -> None:
    _assert_error(client.post("/grasps", json={"points": box_points().tolist()},
                              headers={"accept": "text/html"}), 406)


# -- 5xx ----------------------------------------------------------------------------------------

def test_not_ready_without_checkpoints(make_client: Any, tmp_path: Path) -> None:
    client = make_client(model_dir=tmp_path)
    ready = client.get("/readyz")
    assert ready.status_code == 503 and "no checkpoint" in ready.json()["detail"]
    _assert_error(client.post("/grasps", json={"points": box_points().tolist()}), 503,
                  "not ready", "no checkpoint")
    assert client.get("/healthz").status_code == 200


def test_not_ready_with_a_broken_checkpoint(make_client: Any, tmp_path: Path) -> None:
    write_checkpoint(tmp_path / "good.safetensors", "good")
    (tmp_path / "broken.safetensors").write_bytes(b"not a checkpoint")
    client = make_client(model_dir=tmp_path)
    ready = client.get("/readyz")
    assert ready.status_code == 503
    assert "broken.safetensors" in ready.json()["detail"] and ready.json()["models"] == ["good"]


def test_time_limit_answers_504_and_frees_the_slot(make_client: Any) -> None:
    client = make_client(double_kwargs={"delay_s": 0.6}, timeout_s=0.2)
    _assert_error(client.post("/grasps", json={"points": box_points().tolist(), "num_grasps": 1}),
                  504, "0.2 s time limit")
    pool = client.app.state.gf.pool
    for _ in range(50):  # the running job finishes after its delay and frees its slot
        if pool.waiting == 0 and pool.running == 0:
            break
        asyncio.run(asyncio.sleep(0.05))
    assert pool.running == 0 and pool.waiting == 0
    assert client.get("/readyz").status_code == 200


def test_generator_failure_is_a_json_500_without_trace(make_client: Any) -> None:
    client = make_client(double_kwargs={"fail": True})
    _assert_error(client.post("/grasps", json={"points": box_points().tolist()}), 500,
                  "internal server error")
    assert "double asked to fail" not in client.post(
        "/grasps", json={"points": box_points().tolist()}).text
