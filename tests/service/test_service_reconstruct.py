"""``POST /reconstruct``: image rules, object rules, task routing, JSON and GLB answers.

The reconstruction model is a real :class:`Reconstructor` on a tiny two-sphere checkpoint
written by the test (tests/tiny_recon.py); grasp checkpoints get the service double.
"""

from __future__ import annotations

import io
import struct
import sys
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from service_doubles import HandPlacingDouble, write_checkpoint
from tiny_recon import sphere_scene_image, write_tiny_recon_checkpoint

from model.checkpoint import read_metadata
from model.pipeline.fitting import FitConfig
from model.pipeline.reconstruct import Reconstructor, ReconstructorConfig, is_image_checkpoint
from service.core.config import Settings
from service.main import create_app


def make_settings(model_dir: Path, **overrides: Any) -> Settings:
    values: dict[str, Any] = {"model_dir": model_dir, "workers": 1, "torch_threads": 1,
                              "queue": 8, "max_points": 3000, "timeout_s": 60.0}
    return Settings(**(values | overrides))


FAST = ReconstructorConfig(resolution=40, fit=FitConfig(num_inits=1, rigid_steps=5, full_steps=5))


def factory(path: Path, hand: Path | None, threads: int) -> Any:
    if is_image_checkpoint(read_metadata(path)):
        return Reconstructor.from_checkpoint(path, config=FAST)
    return HandPlacingDouble(path, hand, threads)


@pytest.fixture(scope="module")
def recon_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("recon_models")
    write_checkpoint(directory / "a-grasp.safetensors", "alpha")
    write_tiny_recon_checkpoint(directory / "b-recon.safetensors")
    write_tiny_recon_checkpoint(directory / "c-known.safetensors", known_object=True, steps=60)
    return directory


@pytest.fixture
def make_recon_client(recon_dir: Path) -> Iterator[Callable[..., Any]]:
    from fastapi.testclient import TestClient

    clients: list[Any] = []

    def make(**overrides: Any) -> Any:
        directory = overrides.pop("model_dir", recon_dir)
        app = create_app(make_settings(directory, **overrides), generator_factory=factory)
        client = TestClient(app, raise_server_exceptions=False)
        client.__enter__()
        clients.append(client)
        return client

    yield make
    for client in clients:
        client.__exit__(None, None, None)


@pytest.fixture
def client(make_recon_client: Callable[..., Any]) -> Any:
    return make_recon_client()


def encode(array: np.ndarray, fmt: str = "PNG", mode: str | None = None) -> bytes:
    image = Image.fromarray(array)
    if mode == "RGBA":  # with real transparency (an opaque alpha is dropped by some encoders)
        alpha = np.full(array.shape[:2], 255, np.uint8)
        alpha[: array.shape[0] // 4] = 100
        image = Image.fromarray(np.dstack([array, alpha]))
    elif mode is not None:
        image = image.convert(mode)
    buffer = io.BytesIO()
    image.save(buffer, format=fmt)
    return buffer.getvalue()


def post(client: Any, image: bytes | None, name: str = "hand.png", fields: dict | None = None,
         files: dict | None = None, **kwargs: Any) -> Any:
    upload = dict(files or {})
    if image is not None:
        upload["image"] = (name, image, "application/octet-stream")
    return client.post("/reconstruct", files=upload or None, data=fields or {}, **kwargs)


def png_with_header_size(width: int, height: int) -> bytes:
    """A PNG whose IHDR claims ``width`` × ``height`` but holds one row of data: a bomb."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
            + chunk(b"IDAT", zlib.compress(b"\x00" * 16)) + chunk(b"IEND", b""))


SCENE = sphere_scene_image(96)


def test_reconstruct_json_is_in_the_hand_root_frame(client: Any) -> None:
    r = post(client, encode(SCENE), fields={"units": "cm", "seed": "2"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["model"]["name"] == "b-recon" and body["units"] == "cm"
    assert "hand root" in body["frame"] and "cm" in body["frame"]
    assert body["image"] == {"width": 96, "height": 96, "format": "png", "mode": "RGB",
                             "crop_box": pytest.approx(body["image"]["crop_box"])}
    hand = np.asarray(body["gf_hand"]["vertices"])
    obj = np.asarray(body["object"]["vertices"])
    # The tiny model's spheres: hand at +3 cm x (r 4 cm), object at +9 cm x (r 3.5 cm).
    assert np.abs(hand.mean(0) - [3.0, 0, 0]).max() < 0.5
    assert np.abs(obj.mean(0) - [9.0, 0, 0]).max() < 0.5
    assert len(body["gf_hand"]["part_labels"]) == len(hand)
    assert len(body["hand"]["joints"]) == 21 and len(body["hand"]["hand_pose"]) == 45
    assert body["metrics"]["in_contact"] is True
    assert body["metrics"]["intersection_volume_cm3"] > 1.0
    assert body["known_object"] is False
    assert body["timings_s"]["total"] >= body["timings_s"]["reconstruct"] > 0


def test_reconstruct_refine_field_switches_the_refinement(client: Any) -> None:
    timings = {}
    for refine in ("true", "false"):
        r = post(client, encode(SCENE), fields={"refine": refine})
        assert r.status_code == 200, r.text
        assert r.json()["hand"] is not None
        timings[refine] = r.json()["timings_s"]
    assert "refine" in timings["true"] and "refine" not in timings["false"]
    assert post(client, encode(SCENE), fields={"refine": "maybe"}).status_code == 422


def test_reconstruct_glb_and_no_fit(client: Any) -> None:
    r = post(client, encode(SCENE, "JPEG"), name="hand.jpg", fields={"fit_hand": "false"},
             headers={"Accept": "model/gltf-binary"})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "model/gltf-binary" and r.content[:4] == b"glTF"
    import trimesh

    scene = trimesh.load(io.BytesIO(r.content), file_type="glb")
    assert {"object", "gf_hand"} <= set(scene.geometry) and "hand" not in scene.geometry


@pytest.mark.parametrize("fmt,mode", [("PNG", "L"), ("PNG", "P"), ("WEBP", "RGBA"),
                                      ("PNG", "I;16"), ("JPEG", "CMYK")])
def test_non_rgb_images_are_converted(client: Any, fmt: str, mode: str) -> None:
    r = post(client, encode(SCENE, fmt, mode), fields={"fit_hand": "false"})
    assert r.status_code == 200, r.text
    assert r.json()["image"]["mode"] == mode


@pytest.mark.parametrize("data,status,text", [
    (b"", 400, "empty"),
    (b"\x89PNG\r\n\x1a\n" + b"\x00" * 64, 400, "unreadable"),
    (b"just some text, not an image", 400, "not a valid PNG"),
    (encode(SCENE)[:300], 400, "truncated"),
    (b"GIF89a" + b"\x00" * 32, 415, "GIF"),
    (b"%PDF-1.4 ...", 415, "PDF"),
    (b"BM" + b"\x00" * 64, 415, "BMP"),
    (png_with_header_size(30_000, 30_000), 413, "decompression bomb"),
    (encode(np.zeros((8, 8, 3), np.uint8)), 422, "too small"),
    (encode(np.zeros((16, 400, 3), np.uint8)), 422, "aspect ratio"),
])
def test_image_errors(client: Any, data: bytes, status: int, text: str) -> None:
    r = post(client, data)
    assert r.status_code == status, r.text
    assert text in r.json()["detail"]


def test_image_over_the_pixel_limit_is_413(make_recon_client: Callable[..., Any]) -> None:
    client = make_recon_client(max_image_pixels=64 * 64)
    r = post(client, encode(np.zeros((65, 64, 3), np.uint8)))
    assert r.status_code == 413 and "GF_MAX_IMAGE_PIXELS" in r.json()["detail"]


def test_pil_bomb_limit_applies(client: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    # PIL warns above MAX_IMAGE_PIXELS (errors above twice that); both are refused.
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 40 * 40)
    r = post(client, encode(np.zeros((50, 50, 3), np.uint8)))
    assert r.status_code == 413 and "decompression bomb" in r.json()["detail"]


def test_body_limit_and_request_shape_errors(make_recon_client: Callable[..., Any]) -> None:
    client = make_recon_client(max_upload_mb=0.01)
    r = post(client, b"\x89PNG" + b"\x00" * 20_000)
    assert r.status_code == 413 and "GF_MAX_UPLOAD_MB" in r.json()["detail"]
    client = make_recon_client()
    r = client.post("/reconstruct", json={"image": "x"})
    assert r.status_code == 415
    r = client.post("/reconstruct", files={"file": ("a.png", encode(SCENE))})
    assert r.status_code == 422 and "'image'" in r.json()["detail"]
    r = client.post("/reconstruct", data={"image": "not a file"},
                    files={"other": ("x.txt", b"x")})
    assert r.status_code == 400 and "must be a file" in r.json()["detail"]


@pytest.mark.parametrize("fields,loc", [({"units": "km"}, "units"), ({"seed": "-1"}, "seed"),
                                        ({"fit_hand": "maybe"}, "fit_hand"),
                                        ({"colour": "red"}, "colour")])
def test_parameter_errors_are_422(client: Any, fields: dict, loc: str) -> None:
    r = post(client, encode(SCENE), fields=fields)
    assert r.status_code == 422
    assert any(loc in error["loc"] for error in r.json()["detail"])


def test_models_route_by_task(client: Any) -> None:
    models = {m["name"]: m for m in client.get("/models").json()["models"]}
    assert models["b-recon"]["task"] == "hand_object_reconstruction"
    assert models["c-known"]["config"]["known_object"] is True
    assert models["alpha"]["task"] == "grasp_synthesis"
    r = post(client, encode(SCENE), fields={"model": "alpha"})
    assert r.status_code == 422 and "grasp_synthesis" in r.json()["detail"]
    r = post(client, encode(SCENE), fields={"model": "nope"})
    assert r.status_code == 422 and "unknown model" in r.json()["detail"]
    cloud = "\n".join(f"{x} {y} {z}" for x, y, z in np.random.default_rng(0).normal(
        size=(200, 3)) * 0.03)
    r = client.post("/grasps", files={"file": ("o.xyz", cloud.encode())},
                    data={"model": "b-recon"})
    assert r.status_code == 422 and "hand_object_reconstruction" in r.json()["detail"]
    r = client.post("/grasps", files={"file": ("o.xyz", cloud.encode())})  # default: grasp
    assert r.status_code == 200


def test_object_upload_rules(client: Any) -> None:
    rng = np.random.default_rng(0)
    cloud = "\n".join(f"{x} {y} {z}" for x, y, z in rng.normal(size=(300, 3)) * 3.0)  # cm
    obj = {"object": ("obj.xyz", cloud.encode(), "text/plain")}
    r = post(client, encode(SCENE), files=obj, fields={"units": "cm"})
    assert r.status_code == 422 and "takes no 'object'" in r.json()["detail"]
    r = post(client, encode(SCENE), fields={"model": "c-known", "fit_hand": "false"})
    assert r.status_code == 422 and "known-object" in r.json()["detail"]
    r = post(client, encode(SCENE), files=obj,
             fields={"model": "c-known", "units": "cm", "fit_hand": "false"})
    assert r.status_code == 200, r.text
    assert r.json()["known_object"] is True
    bad = {"object": ("obj.xyz", b"1 2 3\n" * 5, "text/plain")}
    r = post(client, encode(SCENE), files=bad, fields={"model": "c-known"})
    assert r.status_code == 422 and "at least 100" in r.json()["detail"]
    r = post(client, encode(SCENE), files={"object": ("obj.abc", b"x")},
             fields={"model": "c-known"})
    assert r.status_code == 415


def test_no_reconstruction_model_is_503(make_recon_client: Callable[..., Any],
                                        tmp_path: Path) -> None:
    write_checkpoint(tmp_path / "g.safetensors", "only-grasps")
    client = make_recon_client(model_dir=tmp_path)
    r = post(client, encode(SCENE))
    assert r.status_code == 503 and "no hand_object_reconstruction model" in r.json()["detail"]
