"""POST /grasps: formats, parameters, units, frames, GLB (against the honest test double)."""

from __future__ import annotations

import io
import json
import struct
from typing import Any

import numpy as np
import pytest
import trimesh
from service_doubles import box_points

from model.hand import KEYPOINT_NAMES, load_hand_model

HAND = load_hand_model()


def _post_json(client: Any, points: np.ndarray, **params: Any) -> Any:
    return client.post("/grasps", json={"points": np.asarray(points).tolist(), **params})


def _box_mesh(size_m: float = 0.08) -> trimesh.Trimesh:
    mesh = trimesh.creation.box((size_m, size_m, size_m))
    mesh.apply_translation([0.1, -0.2, 0.3])
    return mesh


def test_json_points_give_hands_near_the_object(client: Any) -> None:
    points = box_points()
    response = _post_json(client, points, num_grasps=3, seed=11)
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["model"] == {"name": "alpha", "version": "test-double",
                             "hand_model": {"name": HAND.name, "sha256": HAND.sha256}}
    assert body["seed"] == 11 and body["units"] == "m" and body["failed"] == 0
    assert len(body["grasps"]) == 3
    assert body["object"]["num_points_received"] == 2000
    assert np.allclose(body["object"]["centre"], [0.1, -0.2, 0.3], atol=1e-3)
    for grasp in body["grasps"]:
        hand = grasp["hand"]
        vertices = np.array(hand["vertices"])
        assert vertices.shape == (HAND.num_vertices, 3)
        assert np.array(hand["faces"]).shape == HAND.faces.shape
        assert [j["name"] for j in hand["joints"]] == list(KEYPOINT_NAMES)
        assert len(hand["hand_pose"]) == 45 and len(hand["betas"]) == 10
        # The hand sits at the object, in the caller's frame (within a hand length).
        gap = np.linalg.norm(vertices[:, None] - points[None, ::20], axis=2).min()
        assert gap < 0.02
        assert len(grasp["gf_hand"]["part_labels"]) == len(grasp["gf_hand"]["vertices"])
        assert set(grasp["metrics"]) == {"in_contact", "per_finger", "fingers_in_contact",
                                         "penetration_depth_cm", "intersection_volume_cm3"}
    for stage in ("read", "queue", "decode", "validate", "generate", "total"):
        assert body["timings_s"][stage] >= 0.0


def test_same_seed_same_grasps_and_random_seed_is_reported(client: Any) -> None:
    points = box_points()
    first = _post_json(client, points, num_grasps=2, seed=5).json()
    second = _post_json(client, points, num_grasps=2, seed=5).json()
    assert first["grasps"] == second["grasps"]
    drawn = _post_json(client, points, num_grasps=1).json()
    replay = _post_json(client, points, num_grasps=1, seed=drawn["seed"]).json()
    assert drawn["grasps"] == replay["grasps"]


@pytest.mark.parametrize(("units", "scale"), [("cm", 100.0), ("mm", 1000.0)])
def test_units_convert_in_and_out(client: Any, units: str, scale: float) -> None:
    points = box_points()
    metres = _post_json(client, points, num_grasps=2, seed=3).json()
    scaled = _post_json(client, points * scale, num_grasps=2, seed=3, units=units).json()
    assert scaled["units"] == units
    # The generator saw the same metres either way ...
    sent = [call["points"] for call in client.doubles[0].calls[-2:]]
    assert np.allclose(sent[0], sent[1])
    # ... and every length came back in the caller's units.
    for a, b in zip(metres["grasps"], scaled["grasps"], strict=True):
        assert np.allclose(np.array(a["hand"]["vertices"]) * scale, b["hand"]["vertices"],
                           rtol=1e-6, atol=1e-6 * scale)
        assert np.allclose(np.array(a["hand"]["transl"]) * scale, b["hand"]["transl"])
        assert np.allclose(np.array(a["hand"]["joints"][4]["position"]) * scale,
                           b["hand"]["joints"][4]["position"])
        assert a["hand"]["global_orient"] == b["hand"]["global_orient"]
        assert a["metrics"] == b["metrics"]  # paper units regardless
    assert scaled["object"]["largest_extent"] == pytest.approx(
        metres["object"]["largest_extent"] * scale)


def _file_bytes(kind: str) -> bytes:
    mesh = _box_mesh()
    points = box_points()
    if kind in ("ply", "obj", "off", "stl", "glb"):
        data = mesh.export(file_type=kind)
        return data.encode() if isinstance(data, str) else data
    if kind == "npy":
        buffer = io.BytesIO()
        np.save(buffer, points)
        return buffer.getvalue()
    separator = "," if kind == "csv" else " "
    header = "x,y,z\n" if kind == "csv" else "# object points\n"
    return (header + "\n".join(separator.join(f"{v:.6f}" for v in p) for p in points)).encode()


@pytest.mark.parametrize("kind", ["ply", "obj", "off", "stl", "glb", "xyz", "txt", "csv", "npy"])
def test_every_upload_format(client: Any, kind: str) -> None:
    response = client.post("/grasps", files={"file": (f"object.{kind}", _file_bytes(kind))},
                           data={"num_grasps": "1", "seed": "2"})
    assert response.status_code == 200, response.text
    body = response.json()
    mesh_kind = kind in ("ply", "obj", "off", "stl", "glb")
    assert body["object"]["source"] == ("mesh" if mesh_kind else "points")
    # Meshes are sampled to GF_MAX_POINTS (3000 here); clouds arrive as sent (2000).
    assert body["object"]["num_points_received"] == (3000 if mesh_kind else 2000)
    assert np.allclose(body["object"]["centre"], [0.1, -0.2, 0.3], atol=2e-3)


def test_ply_point_cloud_without_faces(client: Any) -> None:
    cloud = trimesh.PointCloud(box_points())
    response = client.post("/grasps", files={"file": ("cloud.ply", cloud.export(file_type="ply"))},
                           data={"num_grasps": "1"})
    assert response.status_code == 200, response.text
    assert response.json()["object"]["source"] == "points"


def test_include_object_mesh_returns_the_upload_in_its_units(client: Any) -> None:
    mm = _box_mesh()
    mm.apply_scale(1000.0)
    response = client.post("/grasps", files={"file": ("box.stl", mm.export(file_type="stl"))},
                           data={"num_grasps": "1", "units": "mm", "include_object_mesh": "true",
                                 "seed": "1"})
    assert response.status_code == 200, response.text
    body = response.json()
    returned = np.array(body["object"]["mesh"]["vertices"])
    assert np.allclose(returned.min(axis=0), mm.bounds[0]) and np.allclose(
        returned.max(axis=0), mm.bounds[1])
    assert body["object"]["largest_extent"] == pytest.approx(80.0 * 3**0.5, rel=0.03)
    # The generator got the real surface, in metres, for its metrics.
    vertices, faces = client.doubles[0].calls[-1]["object_mesh"]
    assert np.allclose(vertices.min(axis=0), mm.bounds[0] / 1000.0) and len(faces) == len(mm.faces)
    points = _post_json(client, box_points(), num_grasps=1, include_object_mesh=True).json()
    assert points["object"]["mesh"] is None and len(points["object"]["points"]) == 2000


def test_large_cloud_is_subsampled_with_the_seed(client: Any) -> None:
    points = box_points(n=7000)
    body = _post_json(client, points, num_grasps=1, seed=9).json()
    assert body["object"]["num_points_received"] == 7000
    assert body["object"]["num_points_used"] == 3000
    first = client.doubles[0].calls[-1]["points"]
    _post_json(client, points, num_grasps=1, seed=9)
    assert len(first) == 3000 and np.array_equal(first, client.doubles[0].calls[-1]["points"])


def test_model_parameter_selects_a_checkpoint(client: Any) -> None:
    response = _post_json(client, box_points(), num_grasps=1, model="beta")
    assert response.status_code == 200
    assert response.json()["model"]["name"] == "beta"
    assert len(client.doubles[1].calls) == 1 and len(client.doubles[0].calls) == 0


def test_refine_flag_reaches_the_generator(client: Any) -> None:
    client.post("/grasps", files={"file": ("o.npy", _file_bytes("npy"))},
                data={"refine": "false", "num_grasps": "2"})
    call = client.doubles[0].calls[-1]
    assert call["refine"] is False and call["num_grasps"] == 2
    assert call["hold_test"] is True and call["gravity"] == (0.0, 0.0, -1.0)  # the defaults


def test_hold_test_and_gravity_reach_the_generator(client: Any) -> None:
    client.post("/grasps", files={"file": ("o.npy", _file_bytes("npy"))},
                data={"hold_test": "false", "gravity": "0, -9.8, 0"})
    call = client.doubles[0].calls[-1]
    assert call["hold_test"] is False and call["gravity"] == (0.0, -9.8, 0.0)
    response = _post_json(client, box_points(), num_grasps=1, gravity=[1, 0, 0])
    assert response.status_code == 200
    assert client.doubles[0].calls[-1]["gravity"] == (1.0, 0.0, 0.0)
    grasp = response.json()["grasps"][0]
    assert grasp["attempts"] == 1 and "hold_cm" in grasp  # the double runs no hold test


def _glb_json(data: bytes) -> dict[str, Any]:
    assert data[:4] == b"glTF"
    length = struct.unpack("<I", data[12:16])[0]
    return json.loads(data[20:20 + length])


def test_glb_scene_has_object_and_one_node_per_grasp(client: Any) -> None:
    response = client.post("/grasps", json={"points": box_points().tolist(), "num_grasps": 3,
                                            "seed": 4, "units": "m"},
                           headers={"Accept": "model/gltf-binary"})
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "model/gltf-binary"
    header = _glb_json(response.content)
    names = [node["name"] for node in header["nodes"]]
    assert "object" in names
    grasp_nodes = [n for n in header["nodes"] if n["name"] in {f"grasp_{i}" for i in range(3)}]
    assert len(grasp_nodes) == 3
    for node in grasp_nodes:
        extras = node["extras"]
        assert len(extras["hand_pose"]) == 45 and set(extras["joints"]) == set(KEYPOINT_NAMES)
        assert "metrics" in extras and extras["units"] == "m"
    assert header["scenes"][0]["extras"]["model"]["name"] == "alpha"
    # trimesh reads it back: same hand vertices as the JSON answer for the same seed.
    scene = trimesh.load(io.BytesIO(response.content), file_type="glb")
    as_json = _post_json(client, box_points(), num_grasps=3, seed=4).json()
    hand = scene.geometry["grasp_0_hand"]
    assert np.allclose(np.sort(hand.vertices, axis=0),
                       np.sort(np.array(as_json["grasps"][0]["hand"]["vertices"]), axis=0),
                       atol=1e-6)
    assert isinstance(scene.geometry["object"], trimesh.PointCloud)


def test_accept_json_with_glb_lower_quality_gives_json(client: Any) -> None:
    response = client.post("/grasps", json={"points": box_points().tolist(), "num_grasps": 1},
                           headers={"Accept": "application/json, model/gltf-binary;q=0.5"})
    assert response.headers["content-type"] == "application/json"


def test_meshes_are_sampled_to_at_most_5000_points() -> None:
    """The pipeline reads at most 3,000 cloud points; a mesh is not sampled to 30,000."""
    import io

    import trimesh

    from service.io import MESH_SAMPLE_POINTS, decode_object_file, mesh_sample_count

    buffer = io.BytesIO()
    trimesh.creation.box(extents=(80.0, 50.0, 30.0)).export(buffer, file_type="ply")
    obj = decode_object_file(buffer.getvalue(), ".ply", mesh_sample_count(30_000), seed=3)
    assert len(obj.points) == MESH_SAMPLE_POINTS == 5000
    assert mesh_sample_count(1000) == 1000
