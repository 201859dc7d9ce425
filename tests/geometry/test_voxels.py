"""Inside tests, world-lattice voxelisation and intersection volume."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from model.geometry.voxels import (
    VoxelGrid,
    contains,
    grid_for_bounds,
    intersection_volume,
    voxelize_solid,
)

SIZE_A = np.array([0.04, 0.04, 0.04])
SIZE_B = np.array([0.03, 0.034, 0.05])


def box(extents: np.ndarray, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.box(extents=extents)
    return np.asarray(mesh.vertices) + centre, np.asarray(mesh.faces)


def test_contains_box():
    v, f = box(SIZE_A, np.zeros(3))
    points = np.random.default_rng(0).uniform(-0.04, 0.04, (5000, 3))
    expected = np.all(np.abs(points) < SIZE_A / 2, axis=1)
    np.testing.assert_array_equal(contains(points, v, f), expected)


def test_grid_for_bounds_is_world_lattice():
    pitch = 0.005
    origin, shape = grid_for_bounds(np.array([[-0.0123, 0.0, 0.003], [0.02, 0.0049, 0.0045]]),
                                    pitch)
    np.testing.assert_allclose(origin / pitch - 0.5, np.round(origin / pitch - 0.5), atol=1e-9)
    # x: centres -0.0075 .. 0.0175 (6); y: 0.0025 (1); z: none in [0.003, 0.0045] -> 0.
    np.testing.assert_allclose(origin[:2], [-0.0075, 0.0025], atol=1e-12)
    assert shape == (6, 1, 0)


def test_voxelize_solid_box_and_sphere():
    # Box faces at +-2 cm lie on voxel boundaries at 5 mm: exactly 8^3 voxels.
    v, f = box(SIZE_A, np.zeros(3))
    grid = voxelize_solid(v, f, 0.005)
    assert grid.shape == (8, 8, 8) and grid.count == 512
    np.testing.assert_allclose(grid.volume, 64e-6, rtol=1e-12)
    centres = grid.centres()
    assert centres.shape == (512, 3)
    np.testing.assert_allclose(centres.min(axis=0), -0.0175, atol=1e-12)
    radius = 0.03
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    solid = voxelize_solid(sphere.vertices, sphere.faces, 0.002)
    # Lattice-point count in a ball: relative error ~ surface/volume * pitch.
    np.testing.assert_allclose(solid.volume, sphere.volume, rtol=0.03)
    with pytest.raises(ValueError, match="pitch"):
        VoxelGrid(np.zeros((2, 2, 2), bool), np.zeros(3), 0.0)


def test_shared_grid_voxelisation():
    va, fa = box(SIZE_A, np.zeros(3))
    vb, fb = box(SIZE_B, np.array([0.022, 0.013, 0.007]))
    bounds = np.stack([np.minimum(va.min(0), vb.min(0)), np.maximum(va.max(0), vb.max(0))])
    origin, shape = grid_for_bounds(bounds, 0.005)
    ga = voxelize_solid(va, fa, 0.005, origin, shape)
    gb = voxelize_solid(vb, fb, 0.005, origin, shape)
    both = (ga.occupancy & gb.occupancy).sum() * 0.005**3
    assert both == pytest.approx(intersection_volume(va, fa, vb, fb, 0.005), rel=1e-12)


@pytest.mark.parametrize("pitch", [0.005, 0.001])
def test_intersection_volume_of_overlapping_boxes(pitch):
    shift = np.array([0.022, 0.013, 0.007])
    va, fa = box(SIZE_A, np.zeros(3))
    vb, fb = box(SIZE_B, shift)
    lower = np.maximum(-SIZE_A / 2, shift - SIZE_B / 2)
    upper = np.minimum(SIZE_A / 2, shift + SIZE_B / 2)
    overlap = upper - lower  # x [7, 20], y [-4, 20], z [-18, 20] mm
    exact = float(np.prod(overlap))
    assert exact == pytest.approx(13 * 24 * 38 * 1e-9)  # 11.856 cm^3
    volume = intersection_volume(va, fa, vb, fb, pitch)
    # Along each axis the lattice has floor(L/p) or ceil(L/p) centres in an
    # interval of length L, so the count is bounded by these products.
    low = np.prod(np.floor(overlap / pitch - 1e-9)) * pitch**3
    high = np.prod(np.ceil(overlap / pitch + 1e-9)) * pitch**3
    assert low <= volume <= high
    if pitch == 0.001:
        # Faces fall on whole millimetres, between the half-mm centres: exact.
        assert volume == pytest.approx(exact, rel=1e-9)
    else:
        # Centres at 2.5 + 5k mm. x [7, 20]: 7.5..17.5 (3); y [-4, 20]:
        # -2.5..17.5 (5); z [-18, 20]: -17.5..17.5 (8) => 120 voxels = 15 cm^3,
        # +27% over 11.856 cm^3: 5 mm voxels are coarse for a 13 mm overlap.
        assert volume == pytest.approx(120 * pitch**3, rel=1e-9)


def test_intersection_volume_disjoint_is_zero():
    va, fa = box(SIZE_A, np.zeros(3))
    vb, fb = box(SIZE_B, np.array([0.1, 0.0, 0.0]))
    assert intersection_volume(va, fa, vb, fb, 0.001) == 0.0
    # Touching bounding boxes, separated solids (a thin gap smaller than a voxel).
    vc, fc = box(SIZE_A, np.array([0.0405, 0.0, 0.0]))
    assert intersection_volume(va, fa, vc, fc, 0.001) == 0.0
