"""Surface sampling, DeepSDF-style queries and subsampling."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from model.geometry.sampling import (
    farthest_point_sample,
    random_subsample,
    sample_near_surface_queries,
    sample_surface,
)

EXTENTS = np.array([0.01, 0.02, 0.03])  # box, metres


def box():
    mesh = trimesh.creation.box(extents=EXTENTS)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def test_sample_surface_on_box_is_on_surface_outward_and_area_weighted():
    v, f = box()
    n = 20000
    points, normals, face_ids = sample_surface(v, f, n, seed=0)
    assert points.shape == (n, 3) and normals.shape == (n, 3) and face_ids.dtype == np.int64
    half = EXTENTS / 2
    # On the surface: one coordinate at +-half, the others within.
    on_face = np.isclose(np.abs(points), half, atol=1e-12)
    assert np.all(on_face.sum(axis=1) >= 1)
    assert np.all(np.abs(points) <= half + 1e-12)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-12)
    # Outward: the normal is the axis of the face the point lies on.
    axis = np.argmax(np.abs(normals), axis=1)
    assert np.all(on_face[np.arange(n), axis])
    assert np.all(np.sign(normals[np.arange(n), axis]) == np.sign(points[np.arange(n), axis]))
    # Area weighting: share of points on the faces normal to each axis.
    areas = np.array([EXTENTS[1] * EXTENTS[2], EXTENTS[0] * EXTENTS[2], EXTENTS[0] * EXTENTS[1]])
    expected = areas / areas.sum()
    observed = np.bincount(axis, minlength=3) / n
    # 5 binomial standard deviations (<= 0.0035 each at n = 20000).
    np.testing.assert_allclose(observed, expected, atol=5 * 0.0035)
    # Uniform within a face: mean of points on the +z face is its centre.
    top = points[(axis == 2) & (points[:, 2] > 0)]
    np.testing.assert_allclose(top[:, :2].mean(axis=0), 0.0, atol=4e-4)


def test_sample_surface_is_deterministic():
    v, f = box()
    a = sample_surface(v, f, 500, seed=3)
    b = sample_surface(v, f, 500, seed=3)
    c = sample_surface(v, f, 500, seed=4)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])


def test_near_surface_queries_counts_sigmas_and_bounds():
    n = 20000
    origin = np.array([[0.1, -0.2, 0.3]])
    q = sample_near_surface_queries(origin, n, seed=1, sigmas=(0.015, 0.005),
                                    uniform_fraction=0.05)
    assert q.shape == (n, 3) and q.dtype == np.float64
    n_uniform = 1000
    n_each = (n - n_uniform) // 2
    wide, narrow, uniform = q[:n_each], q[n_each : 2 * n_each], q[2 * n_each :]
    # With a single surface point the noise is the offset from it.
    for block, sigma in ((wide, 0.015), (narrow, 0.005)):
        std = (block - origin).std(axis=0)
        np.testing.assert_allclose(std, sigma, rtol=0.05)  # ~1.6% sampling error
        np.testing.assert_allclose((block - origin).mean(axis=0), 0.0, atol=4 * sigma / 97)
    # Default bounds: bbox padded by 3 * max(sigma) = 4.5 cm; uniform fills it.
    assert np.all(np.abs(uniform - origin) <= 0.045 + 1e-12)
    np.testing.assert_allclose(np.abs(uniform - origin).max(axis=0), 0.045, atol=2e-3)


def test_near_surface_queries_custom_bounds_and_determinism():
    surface = np.random.default_rng(0).normal(size=(100, 3)) * 0.02
    bounds = np.array([[-1.0, -1.0, -1.0], [-0.5, -0.5, -0.5]])
    q = sample_near_surface_queries(surface, 100, seed=2, uniform_fraction=0.5, bounds=bounds)
    assert np.all((q[50:] >= -1.0) & (q[50:] <= -0.5))
    np.testing.assert_array_equal(
        q, sample_near_surface_queries(surface, 100, seed=2, uniform_fraction=0.5, bounds=bounds)
    )
    with pytest.raises(ValueError, match="uniform_fraction"):
        sample_near_surface_queries(surface, 10, seed=0, uniform_fraction=1.5)
    with pytest.raises(ValueError, match="bounds"):
        sample_near_surface_queries(surface, 10, seed=0, bounds=np.zeros((3, 3)))


def test_random_subsample():
    points = np.arange(30.0).reshape(10, 3)
    samples, idx = random_subsample(points, 6, seed=0)
    assert len(set(idx.tolist())) == 6 and idx.dtype == np.int64
    np.testing.assert_array_equal(samples, points[idx])
    more, idx_more = random_subsample(points, 25, seed=0)  # with replacement
    assert more.shape == (25, 3) and idx_more.max() < 10
    np.testing.assert_array_equal(random_subsample(points, 6, seed=0)[1], idx)
    with pytest.raises(ValueError, match="without replacement"):
        random_subsample(points, 11, seed=0, replace=False)


def test_farthest_point_sample_covers_the_set():
    rng = np.random.default_rng(0)
    # Two far-apart clusters: two picks must land one in each.
    clusters = np.concatenate([rng.normal(0, 0.01, (200, 3)), rng.normal(1, 0.01, (200, 3))])
    _, idx = farthest_point_sample(clusters, 2, seed=5)
    assert {int(i) // 200 for i in idx} == {0, 1}
    # FPS property: covering radius <= minimum spacing between the picks.
    points = rng.uniform(-0.1, 0.1, (2000, 3))
    samples, idx = farthest_point_sample(points, 64, seed=1)
    assert len(set(idx.tolist())) == 64
    np.testing.assert_array_equal(samples, points[idx])
    pair = np.linalg.norm(samples[:, None] - samples[None], axis=-1)
    min_spacing = pair[~np.eye(64, dtype=bool)].min()
    covering = np.linalg.norm(points[:, None] - samples[None], axis=-1).min(axis=1).max()
    assert covering <= min_spacing + 1e-12
    # Better spread than a random subset of the same size.
    _, ridx = random_subsample(points, 64, seed=1)
    rpair = np.linalg.norm(points[ridx][:, None] - points[ridx][None], axis=-1)
    assert min_spacing > rpair[~np.eye(64, dtype=bool)].min()
    np.testing.assert_array_equal(farthest_point_sample(points, 64, seed=1)[1], idx)
    with pytest.raises(ValueError):
        farthest_point_sample(points, 2001, seed=0)
