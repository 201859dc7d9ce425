"""Intersection volume (cm³) and penetration depth (cm) on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from model.geometry.voxels import intersection_volume
from model.metrics.intersection import (
    close_boundary_loops,
    intersection_volume_cm3,
    penetration_depth_cm,
)


def _box(extents_m, centre_m):
    mesh = trimesh.creation.box(extents=extents_m)
    mesh.apply_translation(centre_m)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


@pytest.mark.parametrize("pitch_m", [0.005, 0.001])
def test_two_boxes_overlap_by_known_volume(pitch_m):
    # A: [-2, 2]^3 cm; B: x [0, 4], y [-1, 3], z [-1.5, 2.5] cm -> overlap 2 x 3 x 3.5 = 21 cm³.
    # All faces lie on voxel boundaries of the world lattice, so the count is exact.
    a = _box((0.04, 0.04, 0.04), (0.0, 0.0, 0.0))
    b = _box((0.04, 0.04, 0.04), (0.02, 0.01, 0.005))
    assert intersection_volume_cm3(*a, *b, pitch_m=pitch_m) == pytest.approx(21.0, abs=1e-9)
    assert intersection_volume_cm3(*b, *a, pitch_m=pitch_m) == pytest.approx(21.0, abs=1e-9)


def test_disjoint_meshes_have_zero_volume():
    a = _box((0.02, 0.02, 0.02), (0.0, 0.0, 0.0))
    b = _box((0.02, 0.02, 0.02), (0.05, 0.0, 0.0))
    assert intersection_volume_cm3(*a, *b, pitch_m=0.001) == 0.0


def test_sphere_inside_box_counts_whole_sphere():
    # Deep-inside blocks are counted whole; the total must match the mesh volume.
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.02)
    box = _box((0.06, 0.06, 0.06), (0.0, 0.0, 0.0))
    volume = intersection_volume_cm3(sphere.vertices, sphere.faces, *box, pitch_m=0.001)
    assert volume == pytest.approx(sphere.volume * 1e6, rel=0.01)  # ≈ 33.2 cm³


def test_block_pruning_matches_testing_every_voxel():
    hand = trimesh.creation.capsule(height=0.06, radius=0.012, count=[16, 16])
    hand.apply_translation((0.013, 0.004, 0.0))
    obj = trimesh.creation.icosphere(subdivisions=3, radius=0.025)
    for pitch in (0.002, 0.001):
        brute = intersection_volume(hand.vertices, hand.faces, obj.vertices, obj.faces, pitch)
        fast = intersection_volume_cm3(hand.vertices, hand.faces, obj.vertices, obj.faces, pitch)
        assert fast == pytest.approx(brute * 1e6, abs=1e-9)
        assert fast > 1.0


def test_hand_open_at_the_wrist_is_capped():
    # Drop the two triangles of one face of the "hand" box: the volume must not change.
    hand_v, hand_f = _box((0.04, 0.04, 0.04), (0.02, 0.01, 0.005))
    normals = np.cross(
        hand_v[hand_f[:, 1]] - hand_v[hand_f[:, 0]], hand_v[hand_f[:, 2]] - hand_v[hand_f[:, 0]]
    )
    open_f = hand_f[normals[:, 0] > -1e-12]  # remove the -x face
    assert len(open_f) == len(hand_f) - 2
    capped_v, capped_f = close_boundary_loops(hand_v, open_f)
    assert len(capped_v) == len(hand_v) + 1 and len(capped_f) == len(open_f) + 4
    assert trimesh.Trimesh(capped_v, capped_f, process=False).is_watertight
    obj = _box((0.04, 0.04, 0.04), (0.0, 0.0, 0.0))
    assert intersection_volume_cm3(hand_v, open_f, *obj, pitch_m=0.001) == pytest.approx(21.0)


def test_penetration_depth_of_box_pushed_3mm_into_another():
    obj = _box((0.04, 0.04, 0.04), (0.0, 0.0, 0.0))  # top face at z = 2 cm
    hand = _box((0.02, 0.02, 0.02), (0.0, 0.0, 0.02 + 0.01 - 0.003))  # bottom at 1.7 cm
    assert penetration_depth_cm(*hand, *obj) == pytest.approx(0.3, abs=1e-6)


def test_penetration_depth_needs_surface_samples_when_no_vertex_is_inside():
    # A 6 x 6 cm slab pushed 3 mm into the 4 x 4 cm top face: its corners stay outside.
    obj = _box((0.04, 0.04, 0.04), (0.0, 0.0, 0.0))
    slab = _box((0.06, 0.06, 0.01), (0.0, 0.0, 0.02 + 0.005 - 0.003))
    assert penetration_depth_cm(*slab, *obj, n_samples=0) == 0.0
    assert penetration_depth_cm(*slab, *obj, n_samples=5000, seed=1) == pytest.approx(0.3, abs=0.01)


def test_penetration_depth_is_zero_without_overlap():
    obj = _box((0.04, 0.04, 0.04), (0.0, 0.0, 0.0))
    hand = _box((0.02, 0.02, 0.02), (0.0, 0.0, 0.0305))  # 0.5 mm gap
    assert penetration_depth_cm(*hand, *obj) == 0.0


def test_solid_inside_test_matches_the_per_call_winding_number():
    """Solid keeps one winding-number hierarchy for all its inside tests; the answers are
    those of model.geometry.voxels.contains (which rebuilds it per call)."""
    from model.geometry.voxels import contains
    from model.metrics.solid import Solid

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    solid = Solid(mesh.vertices, mesh.faces)
    rng = np.random.default_rng(0)
    for _ in range(3):
        points = rng.uniform(-0.04, 0.04, size=(500, 3))
        inside = solid.contains(points)
        assert np.array_equal(inside, contains(points, solid.vertices, solid.faces))
        # the polygonal sphere differs from the round one only in a thin shell
        assert np.mean(inside == (np.linalg.norm(points, axis=1) < 0.03)) > 0.98
    assert solid.contains(np.zeros((0, 3))).shape == (0,)
