"""Exact mesh SDF against analytic shapes, and the differentiable SDF grid."""

from __future__ import annotations

import time

import igl
import numpy as np
import pytest
import torch
import trimesh

from model.geometry.sdf import MeshSDF, SDFGrid, closest_surface, signed_distance

HALF = np.array([0.02, 0.03, 0.045])  # box half-extents, metres


def box_mesh() -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.box(extents=2 * HALF)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def box_sdf(points: np.ndarray) -> np.ndarray:
    q = np.abs(points) - HALF
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return outside + inside


def query_points(lo: np.ndarray, hi: np.ndarray, n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, 3))


def test_box_matches_analytic_sdf_including_features():
    v, f = box_mesh()
    rng = np.random.default_rng(0)
    uniform = query_points(-2 * HALF, 2 * HALF, 20000, seed=1)
    # Points just off corners and edges, where the pseudonormal sign matters.
    corners = np.array(np.meshgrid(*[[-1, 1]] * 3, indexing="ij")).reshape(3, -1).T * HALF
    near_corners = np.repeat(corners, 200, axis=0) + rng.normal(0, 2e-3, (1600, 3))
    edge_mid = HALF * np.array([1.0, 1.0, 0.3])
    near_edge = edge_mid + rng.normal(0, 1e-3, (500, 3))
    points = np.concatenate([uniform, near_corners, near_edge])
    sdf = signed_distance(points, v, f)
    assert sdf.dtype == np.float64 and sdf.shape == (len(points),)
    # The box mesh is exact, so only rounding remains (far below 0.1 mm).
    assert np.abs(sdf - box_sdf(points)).max() < 1e-9


def test_icosphere_matches_analytic_sdf_within_tessellation_error():
    radius = 0.05
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    # Vertices lie on the sphere and faces inside it; the mesh surface lies
    # between the inscribed radius r_in (closest face plane) and r.
    normals = np.asarray(mesh.face_normals)
    r_in = np.min(np.einsum("ij,ij->i", v[f[:, 0]], normals))
    tessellation = radius - r_in
    assert tessellation < 2e-5
    dirs = np.random.default_rng(2).normal(size=(20000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    dist = np.random.default_rng(3).uniform(0.005, 0.1, size=20000)
    points = dirs * dist[:, None]
    error = signed_distance(points, v, f) - (dist - radius)
    # Mesh distance is the analytic one shifted by at most the tessellation gap.
    assert error.max() <= tessellation + 1e-12
    assert error.min() >= -1e-12
    assert np.abs(error).max() <= 1e-4  # the 0.1 mm acceptance bound


def test_sign_types_agree_with_libigl_on_a_curved_mesh():
    mesh = trimesh.creation.capsule(height=0.1, radius=0.03, count=[32, 32])
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    points = np.concatenate(
        [
            query_points(v.min(0) - 0.02, v.max(0) + 0.02, 5000, seed=4),
            v * 1.001,
            v * 0.999,
        ]
    )
    ref = igl.signed_distance(points, v, f, igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)[0]
    pseudo = signed_distance(points, v, f)
    winding = signed_distance(points, v, f, sign_type="winding_number")
    assert np.abs(pseudo - ref).max() < 1e-12
    assert np.abs(winding - ref).max() < 1e-12


def test_closest_surface_is_consistent():
    v, f = box_mesh()
    points = query_points(-2 * HALF, 2 * HALF, 2000, seed=5)
    sdf, face_ids, closest = closest_surface(points, v, f)
    assert face_ids.dtype == np.int64 and closest.shape == (2000, 3)
    np.testing.assert_allclose(np.linalg.norm(points - closest, axis=1), np.abs(sdf), atol=1e-12)
    # Closest points are on the surface, on (the plane of) the reported face.
    assert np.abs(box_sdf(closest)).max() < 1e-12
    tri = v[f[face_ids]]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    assert np.abs(np.einsum("ij,ij->i", closest - tri[:, 0], normal)).max() < 1e-12


def test_mesh_sdf_repeated_queries_and_validation():
    v, f = box_mesh()
    sdf = MeshSDF(v, f)
    points = query_points(-2 * HALF, 2 * HALF, 100, seed=6)
    np.testing.assert_array_equal(sdf(points), sdf(points))
    np.testing.assert_array_equal(sdf(points), signed_distance(points, v, f))
    assert sdf(np.zeros((0, 3))).shape == (0,)
    with pytest.raises(ValueError, match="NaN"):
        sdf(np.array([[np.nan, 0.0, 0.0]]))
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        sdf(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="face indices"):
        MeshSDF(v, f + 100)
    with pytest.raises(ValueError, match="sign_type"):
        MeshSDF(v, f, sign_type="magic")  # type: ignore[arg-type]


def test_mesh_sdf_throughput_guard():
    # The benchmark (scripts/bench_sdf.py) measures ~300k points/s for a
    # 2,048-face mesh; this only guards against an order-of-magnitude
    # regression on a shared, busy CPU.
    mesh = trimesh.creation.capsule(height=0.1, radius=0.03, count=[32, 32])
    sdf = MeshSDF(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    points = query_points(np.full(3, -0.1), np.full(3, 0.1), 20000, seed=7)
    best = np.inf
    for _ in range(3):
        start = time.perf_counter()
        sdf(points)
        best = min(best, time.perf_counter() - start)
    assert len(points) / best > 30000


@pytest.fixture(scope="module")
def sphere_grid() -> tuple[SDFGrid, float]:
    radius = 0.05
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    grid = SDFGrid.from_mesh(mesh.vertices, mesh.faces, resolution=48, padding=0.02,
                             dtype=torch.float64)
    return grid, radius


def test_sdf_grid_layout_and_exact_at_nodes(sphere_grid):
    grid, _ = sphere_grid
    lo, hi = grid.bounds.numpy()
    assert grid.shape == (48, 48, 48)
    np.testing.assert_allclose(hi - lo, grid.spacing * 47, rtol=1e-12)
    # Padded box [-0.07, 0.07]^3 (vertices reach +-0.05).
    np.testing.assert_allclose(lo, -0.07, atol=1e-3)
    index = torch.tensor([[0, 0, 0], [10, 20, 30], [47, 5, 23]])
    nodes = grid.origin + index.double() * grid.spacing
    np.testing.assert_allclose(grid(nodes).numpy(), grid.values[tuple(index.T)].numpy(),
                               atol=1e-12)


def test_sdf_grid_interpolation_error_near_surface(sphere_grid):
    grid, radius = sphere_grid
    rng = np.random.default_rng(8)
    dirs = rng.normal(size=(5000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    dist = rng.uniform(radius - 0.01, radius + 0.01, 5000)
    points = dirs * dist[:, None]
    predicted = grid(torch.as_tensor(points)).numpy()
    # Trilinear error ~ h^2 |Hessian| / 8 with h ~ 3 mm and |Hessian| ~ 2/r,
    # plus the icosphere's tessellation (< 0.1 mm): well under 0.5 mm.
    assert np.abs(predicted - (dist - radius)).max() < 5e-4


def test_sdf_grid_outside_box_grows_and_points_back(sphere_grid):
    grid, _ = sphere_grid
    hi = grid.bounds[1]
    corner_value = grid(hi[None])[0]
    far = (hi + torch.tensor([0.1, 0.0, 0.0]))[None].clone().requires_grad_(True)
    value = grid(far)
    np.testing.assert_allclose(value.item(), corner_value.item() + 0.1, atol=1e-12)
    value.sum().backward()
    # d/dx of the distance-to-box term is +1; clamped axes contribute nothing.
    np.testing.assert_allclose(far.grad.numpy(), [[1.0, 0.0, 0.0]], atol=1e-12)


def test_sdf_grid_gradients_and_batch_shape(sphere_grid):
    grid, radius = sphere_grid
    points = torch.tensor(
        np.random.default_rng(9).uniform(-0.06, 0.06, (6, 3)), dtype=torch.float64,
        requires_grad=True,
    )
    assert torch.autograd.gradcheck(grid, (points,), eps=1e-7, atol=1e-6)
    # Gradient of a sphere SDF near its surface is the radial direction.
    surface = torch.tensor([[radius + 0.004, 0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    grid(surface).sum().backward()
    np.testing.assert_allclose(surface.grad.numpy(), [[1.0, 0.0, 0.0]], atol=0.05)
    batched = torch.zeros(2, 5, 3, dtype=torch.float64)
    assert grid(batched).shape == (2, 5)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        grid(torch.zeros(4, 2))


def test_sdf_grid_dtype_conversion(sphere_grid):
    grid, _ = sphere_grid
    single = grid.to(torch.float32)
    assert single.values.dtype == torch.float32 and single.origin.dtype == torch.float32
    points = torch.tensor([[0.01, -0.02, 0.03]], dtype=torch.float64)
    out = single(points)
    assert out.dtype == torch.float32
    np.testing.assert_allclose(out.numpy(), grid(points).numpy(), atol=1e-6)
