"""cluster_hulls: the fast convex decomposition of rebuilt surfaces, and worlds built on it."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import Delaunay

from model.metrics.simulation import ObjectSimulation, cluster_hulls


def _box(extents_m, centre_m=(0.0, 0.0, 0.0)):
    mesh = trimesh.creation.box(extents=extents_m)
    mesh.apply_translation(centre_m)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def _mug():
    """A cup (outer radius 4 cm, wall 5 mm, floor 6 mm, 10 cm tall) and its solid's points
    on a 2.5 mm grid."""
    profile = [[0, 0], [0.04, 0], [0.04, 0.10], [0.035, 0.10], [0.035, 0.006], [0, 0.006]]
    mug = trimesh.creation.revolve(np.asarray(profile), sections=48)
    axis = np.arange(-0.04, 0.0401, 0.0025)
    grid = np.stack(np.meshgrid(axis, axis, np.arange(0.0, 0.1001, 0.0025), indexing="ij"),
                    -1).reshape(-1, 3)
    r = np.linalg.norm(grid[:, :2], axis=1)
    solid = (r <= 0.04) & ((r >= 0.035) | (grid[:, 2] <= 0.006))
    return np.asarray(mug.vertices), np.asarray(mug.faces), grid[solid]


def _covered(parts, points):
    hulls = [Delaunay(pv) for pv, _ in parts]
    return np.any([h.find_simplex(points) >= 0 for h in hulls], axis=0)


def test_a_box_is_one_hull_with_outward_faces():
    v, f = _box((0.03, 0.02, 0.05), (0.1, 0.0, 0.0))
    parts = cluster_hulls(v, f)
    assert len(parts) == 1
    pv, pf = parts[0]
    np.testing.assert_allclose(pv.min(0), v.min(0), atol=1e-12)
    np.testing.assert_allclose(pv.max(0), v.max(0), atol=1e-12)
    normals = np.cross(pv[pf[:, 1]] - pv[pf[:, 0]], pv[pf[:, 2]] - pv[pf[:, 0]])
    assert np.all(np.einsum("ij,ij->i", normals, pv[pf[:, 0]] - pv.mean(0)) > 0)


def test_mug_hulls_keep_the_cavity_empty_and_cover_the_wall():
    """As V-HACD's decomposition in test_metrics_simulation, at a fraction of the time."""
    v, f, inside = _mug()
    parts = cluster_hulls(v, f, inside, spacing_m=0.0025)
    assert 4 <= len(parts) <= 32
    assert all(len(pv) <= 64 for pv, _ in parts)
    angle = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    a, zz = np.meshgrid(angle, np.linspace(0.02, 0.09, 8))

    def ring(r):
        return np.stack([r * np.cos(a), r * np.sin(a), zz], axis=-1).reshape(-1, 3)

    assert _covered(parts, ring(0.015)).mean() == 0.0  # the cavity stays empty
    assert _covered(parts, ring(0.0375)).mean() > 0.9  # the wall is covered
    assert cluster_hulls(v, f, inside, spacing_m=0.0025, max_hulls=1)[0][0].shape[1] == 3
    with pytest.raises(ValueError, match="max_hulls"):
        cluster_hulls(v, f, max_hulls=0)


def test_world_on_cluster_hulls_falls_and_holds_like_the_vhacd_world(tmp_path):
    """An ObjectSimulation given ``convex_parts`` skips V-HACD: the unsupported cube falls
    the free-fall distance, two slabs pressing its sides hold it, and the body frame is the
    mesh's vertex mean as with V-HACD."""
    cube = _box((0.04, 0.04, 0.04))
    parts = cluster_hulls(*cube)
    far = _box((0.01, 0.01, 0.01), (1.0, 1.0, 1.0))
    left = _box((0.01, 0.06, 0.06), (-0.0245, 0.0, 0.0))
    right = _box((0.01, 0.06, 0.06), (0.0245, 0.0, 0.0))
    slabs = np.concatenate([left[0], right[0]]), np.concatenate([left[1], right[1] + 8])
    with ObjectSimulation(*cube, cache_dir=tmp_path, convex_parts=parts) as world:
        fall = world.displacement(*far)
        held = world.displacement(*slabs)
        assert world.n_convex_parts == 1
        np.testing.assert_allclose(world.centre_m, 0.0, atol=1e-12)
    with ObjectSimulation(*cube, cache_dir=tmp_path) as vhacd:
        reference = vhacd.displacement(*far)
    assert fall.displacement_cm == pytest.approx(10.72, abs=0.2)
    assert fall.displacement_cm == pytest.approx(reference.displacement_cm, abs=0.05)
    assert held.displacement_cm < 1.0
    with pytest.raises(ValueError, match="convex_parts"):
        ObjectSimulation(*cube, cache_dir=tmp_path, convex_parts=[])
