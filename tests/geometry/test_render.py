"""TinyRenderer rendering: metric depth, segmentation, OpenCV camera conversion."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("pybullet")
trimesh = pytest.importorskip("trimesh")

from model.geometry.render import (  # noqa: E402
    Camera,
    Renderer,
    RenderMesh,
    image_grid,
    render_meshes,
    save_png,
)


@pytest.fixture(scope="module")
def renderer():
    with Renderer() as r:
        yield r


def frontal_camera(width=256, height=256):
    K = np.array([[200.0, 0.0, 127.5], [0.0, 200.0, 127.5], [0.0, 0.0, 1.0]])
    return Camera(K=K, T_world_to_cam=np.eye(4), width=width, height=height)


def test_box_depth_and_segmentation(renderer):
    near_box = trimesh.creation.box((0.1, 0.1, 0.1))
    near_box.apply_translation((-0.06, 0.0, 0.45))  # front face at z = 0.40 m
    far_box = trimesh.creation.box((0.1, 0.1, 0.1))
    far_box.apply_translation((0.06, 0.0, 0.75))  # front face at z = 0.70 m
    meshes = [
        RenderMesh(near_box.vertices, near_box.faces, (1.0, 0.0, 0.0, 1.0)),
        RenderMesh(far_box.vertices, far_box.faces, (0.0, 0.0, 1.0, 1.0)),
    ]
    result = renderer.render(meshes, frontal_camera())
    camera = frontal_camera()
    u0, v0 = camera.project([(-0.06, 0.0, 0.40)])[0].round().astype(int)
    u1, v1 = camera.project([(0.06, 0.0, 0.70)])[0].round().astype(int)
    assert result.seg[v0, u0] == 0 and result.seg[v1, u1] == 1
    assert result.depth[v0, u0] == pytest.approx(0.40, abs=0.002)
    assert result.depth[v1, u1] == pytest.approx(0.70, abs=0.002)
    # Box 0 shows its front face (z = 0.40 m) and its side facing the axis (to 0.50 m).
    box_depths = result.depth[result.seg == 0]
    assert box_depths.min() > 0.398 and box_depths.max() < 0.502
    front = np.abs(box_depths - 0.40) < 0.002
    # A 0.1 m face at 0.4 m with f = 200 px spans 50 px: 2500 pixels.
    assert abs(int(front.sum()) - 2500) <= 110
    assert result.seg[0, 0] == -1 and result.depth[0, 0] == 0.0
    assert result.rgb.dtype == np.uint8 and result.rgb.shape == (256, 256, 3)
    assert result.seg.dtype == np.int16 and result.depth.dtype == np.float32
    red = result.rgb[v0, u0].astype(int)
    assert red[0] > 100 and red[1] < 40 and red[2] < 40


def test_projected_point_lands_on_rendered_pixel(renderer):
    rng = np.random.default_rng(3)
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.02)
    for _ in range(4):
        eye = rng.uniform(-0.5, 0.5, 3) + (0.0, 0.0, 0.7)
        camera = Camera.look_at(eye, (0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), fov_deg=45,
                                width=240, height=180)
        camera.K[0, 2] += 17.0  # off-centre principal point, not square
        camera.K[1, 1] *= 1.1
        point = rng.uniform(-0.05, 0.05, 3)
        result = renderer.render([RenderMesh(ball.vertices + point, ball.faces)], camera)
        rows, cols = np.nonzero(result.seg == 0)
        assert len(rows) > 30
        expected = camera.project([point])[0]
        assert abs(cols.mean() - expected[0]) <= 1.0
        assert abs(rows.mean() - expected[1]) <= 1.0


def test_background_colour_and_image(renderer):
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    box.apply_translation((0.0, 0.0, 0.5))
    meshes = [RenderMesh(box.vertices, box.faces, (0.0, 1.0, 0.0, 1.0))]
    coloured = renderer.render(meshes, frontal_camera(), background=(10, 20, 30))
    assert (coloured.rgb[coloured.seg < 0] == (10, 20, 30)).all()
    image = np.random.default_rng(0).integers(0, 256, (256, 256, 3), dtype=np.uint8)
    pictured = renderer.render(meshes, frontal_camera(), background=image)
    background = pictured.seg < 0
    np.testing.assert_array_equal(pictured.rgb[background], image[background])
    np.testing.assert_array_equal(pictured.rgb[~background], coloured.rgb[~background])
    with pytest.raises(ValueError, match="background"):
        renderer.render(meshes, frontal_camera(), background=np.zeros((8, 8, 3), np.uint8))


def test_render_time_for_hand_and_object_sized_meshes(renderer):
    hand = trimesh.creation.capsule(height=0.08, radius=0.02, count=[28, 28])  # ~1.5k faces
    grasped = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=500)  # 2k faces
    assert 1300 <= len(hand.faces) <= 1700 and len(grasped.faces) == 2000
    meshes = [
        RenderMesh(hand.vertices + (0.04, 0.0, 0.0), hand.faces, (0.9, 0.7, 0.6, 1.0)),
        RenderMesh(grasped.vertices, grasped.faces, (0.3, 0.5, 0.9, 1.0)),
    ]
    camera = Camera.look_at((0.3, 0.2, 0.2), (0.0, 0.0, 0.0), width=256, height=256)
    renderer.render(meshes, camera)
    start = time.perf_counter()
    for _ in range(5):
        result = renderer.render(meshes, camera)
    per_image = (time.perf_counter() - start) / 5
    assert set(np.unique(result.seg)) == {-1, 0, 1}
    assert per_image < 0.25  # ~25 ms measured on 2 shared CPU cores


def test_render_views_and_one_shot_agree(renderer):
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    meshes = [RenderMesh(ball.vertices, ball.faces, (1.0, 0.5, 0.0, 1.0))]
    cameras = [
        Camera.look_at((0.4, 0.0, 0.1), (0.0, 0.0, 0.0), width=64, height=48),
        Camera.look_at((0.0, 0.4, 0.1), (0.0, 0.0, 0.0), width=64, height=48),
    ]
    views = renderer.render_views(meshes, cameras)
    once = render_meshes(meshes, cameras[1])
    assert len(views) == 2
    np.testing.assert_array_equal(views[1].seg, once.seg)
    np.testing.assert_allclose(views[1].depth, once.depth, atol=1e-5)
    # Centred ball: depth at the centre pixel = distance - radius.
    centre = views[0].depth[24, 32]
    assert centre == pytest.approx(np.linalg.norm((0.4, 0.0, 0.1)) - 0.05, abs=0.003)


def test_image_grid_and_png(tmp_path):
    from PIL import Image

    tiles = [np.full((4, 6, 3), i * 40, dtype=np.uint8) for i in range(5)]
    grid = image_grid(tiles, cols=2)
    assert grid.shape == (12, 12, 3)
    assert grid[0, 6, 0] == 40 and grid[8, 0, 0] == 160 and grid[8, 6, 0] == 255
    save_png(tmp_path / "grid.png", grid)
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "grid.png")), grid)
