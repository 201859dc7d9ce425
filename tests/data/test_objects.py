"""Procedural objects: closed, real-scale, in budget, deterministic, with the right topology."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from training.data.novel_objects import NOVEL_GENUS, NOVEL_SHAPES, make_novel_object
from training.data.objects import (
    CATEGORIES,
    EXPECTED_GENUS,
    MAX_EXTENT_M,
    MAX_FACES,
    MIN_EXTENT_M,
    MIN_FACES,
    make_object,
    make_objects,
    mesh_problems,
    object_seeds,
)

SEEDS = (0, 1, 7, 123, 2024)


def _segment_hits(mesh: trimesh.Trimesh, start, end) -> np.ndarray:
    """Intersections of the segment start->end with the mesh, (k, 3) metres."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    direction = end - start
    length = np.linalg.norm(direction)
    hits, _, _ = mesh.ray.intersects_location([start], [direction / length])
    if len(hits) == 0:
        return hits
    return hits[np.linalg.norm(hits - start, axis=1) <= length]


@pytest.mark.parametrize("category", CATEGORIES)
def test_every_category_is_a_valid_object_at_several_seeds(category):
    for seed in SEEDS:
        obj = make_object(category, seed)
        mesh = obj.to_trimesh()
        assert obj.vertices.dtype == np.float32 and obj.faces.dtype == np.int32
        assert mesh.is_watertight and mesh.is_winding_consistent
        assert mesh.volume > 0  # outward normals
        assert mesh.body_count == 1
        assert mesh.euler_number == 2 - 2 * EXPECTED_GENUS[category]
        assert MIN_EXTENT_M <= obj.extents.max() <= MAX_EXTENT_M
        assert MIN_FACES <= len(obj.faces) <= MAX_FACES
        # centred on the area-weighted surface centroid
        tri = mesh.triangles
        centroid = (tri.mean(axis=1) * mesh.area_faces[:, None]).sum(0) / mesh.area
        assert np.abs(centroid).max() < 1e-5
        assert obj.category == category and obj.object_id == f"{category}-{seed}"


def test_many_seeds_stay_valid():
    for category in CATEGORIES:
        for seed in range(100, 112):
            obj = make_object(category, seed)
            assert (
                mesh_problems(
                    obj.vertices, obj.faces, min_faces=MIN_FACES, genus=EXPECTED_GENUS[category]
                )
                == []
            )


@pytest.mark.parametrize("category", CATEGORIES)
def test_same_seed_is_bit_identical_and_seeds_differ(category):
    a, b = make_object(category, 5), make_object(category, 5)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert a.params == b.params
    others = [make_object(category, s) for s in (6, 7)]
    volumes = [o.to_trimesh().volume for o in (a, *others)]
    # different seeds give different shapes, not just a different mesh
    assert min(abs(volumes[0] - v) / volumes[0] for v in volumes[1:]) > 1e-3
    assert all(not np.allclose(a.extents, o.extents, atol=1e-4) for o in others)


def test_mug_handle_has_a_through_hole():
    for seed in (0, 3, 11):
        mug = make_object("mug", seed)
        mesh = mug.to_trimesh()
        assert mesh.euler_number == 0  # genus 1
        p = mug.params
        shift = np.asarray(p["centroid_shift_m"])
        z = p["handle_centre_z_m"]
        slope = (p["top_radius_m"] - p["bottom_radius_m"]) / p["height_m"]
        outer_wall = p["bottom_radius_m"] + slope * z
        inner_arc = (
            outer_wall
            - p["wall_thickness_m"] / 2
            + (p["handle_major_radius_m"] - p["handle_tube_radius_m"])
        )
        gap_x = (outer_wall + inner_arc) / 2
        assert inner_arc - outer_wall > 0.008  # room for a finger
        through_gap = _segment_hits(mesh, [gap_x, -0.1, z] - shift, [gap_x, 0.1, z] - shift)
        assert len(through_gap) == 0
        tube_x = inner_arc + p["handle_tube_radius_m"]
        through_tube = _segment_hits(mesh, [tube_x, -0.1, z] - shift, [tube_x, 0.1, z] - shift)
        assert len(through_tube) == 2


def test_bowl_is_open_with_walls_of_the_given_thickness():
    for seed in (0, 4):
        bowl = make_object("bowl", seed)
        p = bowl.params
        assert p["wall_thickness_m"] >= 0.003
        shift = np.asarray(p["centroid_shift_m"])
        top = [0.0, 0.0, 0.3] - shift
        hits = _segment_hits(bowl.to_trimesh(), top, [0.0, 0.0, -0.1] - shift)
        first_z = hits[:, 2].max() + shift[2]
        # looking down the axis we see the inner bottom, one wall above the outer bottom
        assert first_z == pytest.approx(p["foot_height_m"] + p["wall_thickness_m"], abs=3e-4)


def test_knife_blade_is_thin_but_resolved():
    for seed in (0, 9):
        knife = make_object("knife", seed)
        p = knife.params
        shift = np.asarray(p["centroid_shift_m"])
        x = knife.vertices[:, 0] + shift[0]
        blade = knife.vertices[x > 0.5 * p["blade_length_m"]]
        thickness = np.ptp(blade[:, 2])
        assert 0.002 <= thickness <= 0.0033
        assert thickness == pytest.approx(p["blade_thickness_m"], abs=1e-5)


def test_make_objects_counts_order_and_seeds():
    objects = make_objects({"can": 2, "box": 3}, seed=4)
    assert [o.category for o in objects] == ["can", "can", "box", "box", "box"]
    assert len({o.object_id for o in objects}) == 5
    assert [o.object_id for o in objects] == [
        f"{c}-{s}" for c, s in object_seeds({"can": 2, "box": 3}, 4)
    ]
    again = make_objects({"can": 2, "box": 3}, seed=4)
    assert all(np.array_equal(a.vertices, b.vertices) for a, b in zip(objects, again, strict=True))
    other = {s for _, s in object_seeds(2, seed=5)}
    assert not other & {s for _, s in object_seeds(2, seed=4)}
    assert len(object_seeds(3)) == 3 * len(CATEGORIES)
    with pytest.raises(ValueError, match="unknown"):
        make_object("teapot", 0)


@pytest.mark.parametrize("name", NOVEL_SHAPES)
def test_novel_objects_are_valid(name):
    for seed in (0, 1, 2):
        obj = make_novel_object(name, seed)
        assert (
            mesh_problems(
                obj.vertices, obj.faces, min_faces=MIN_FACES, genus=NOVEL_GENUS.get(name, 0)
            )
            == []
        )
    assert np.array_equal(make_novel_object(name, 3).vertices, make_novel_object(name, 3).vertices)
