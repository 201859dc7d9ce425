"""Mesh extraction: adaptive (coarse-to-fine) vs the paper's dense two-stage grid."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from model.geometry.meshing import (
    extract_mesh,
    largest_component,
    mesh_is_watertight,
    torch_field,
)

GF_SCALE = 3.0  # GF-frame units per metre


def capsule(points, a, b, radius):
    a = np.asarray(a, np.float32)
    b = np.asarray(b, np.float32)
    ab = b - a
    t = np.clip((points - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1) - radius


def sphere(points):
    return np.linalg.norm(points - [0.05, -0.03, 0.02], axis=1) - 0.25


def torus(points):
    q = np.stack([np.linalg.norm(points[:, :2], axis=1) - 0.22, points[:, 2]], axis=1)
    return np.linalg.norm(q, axis=1) - 0.06


def finger(points):
    return capsule(points, (-0.2, -0.1, 0.05), (0.2, 0.12, -0.05), 0.025)


def hand(points):
    parts = [capsule(points, (-0.08, 0.0, 0.0), (0.08, 0.0, 0.0), 0.09)]
    for x, length in zip((-0.09, -0.03, 0.03, 0.09), (0.22, 0.26, 0.25, 0.2), strict=True):
        parts.append(capsule(points, (x, 0.05, 0.0), (x * 1.2, 0.05 + length, 0.02), 0.025))
    parts.append(capsule(points, (-0.12, -0.02, 0.0), (-0.3, 0.12, 0.05), 0.03))
    return np.min(np.stack(parts), axis=0)


def chamfer_cm2(vertices_a, vertices_b):
    a = vertices_a / GF_SCALE * 100.0
    b = vertices_b / GF_SCALE * 100.0
    return float(np.mean(cKDTree(b).query(a)[0] ** 2) + np.mean(cKDTree(a).query(b)[0] ** 2))


@pytest.mark.parametrize("shape", [sphere, torus, finger, hand], ids=lambda f: f.__name__)
def test_adaptive_matches_dense_two_stage_with_15x_fewer_queries(shape):
    dense = extract_mesh(shape, mode="dense", resolution=128)
    adaptive = extract_mesh(shape, mode="adaptive", resolution=128)
    assert dense.num_queries == 2 * 128**3
    assert len(dense.faces) > 1000
    assert chamfer_cm2(dense.vertices, adaptive.vertices) <= 0.01
    assert dense.num_queries / adaptive.num_queries >= 15.0
    # Same grid points, true values wherever the surface is: the very same mesh.
    assert len(adaptive.faces) == len(dense.faces)


def test_sphere_mesh_is_accurate_watertight_and_outward():
    result = extract_mesh(sphere, resolution=64)
    radii = np.linalg.norm(result.vertices - [0.05, -0.03, 0.02], axis=1)
    spacing = 0.55 / 63  # second-stage cube side / (resolution - 1)
    assert np.abs(radii - 0.25).max() < 0.1 * spacing
    assert mesh_is_watertight(result.vertices, result.faces)
    v = result.vertices.astype(np.float64)[result.faces]
    volume = np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0
    assert volume == pytest.approx(4.0 / 3.0 * np.pi * 0.25**3, rel=0.01)
    assert result.vertices.dtype == np.float32 and result.faces.dtype == np.int32
    assert set(result.timings) >= {"stage1", "stage2", "field", "marching_cubes", "total"}


def test_sdf_band_keeps_a_thin_finger_plain_mise_loses():
    # 8 mm wide (GF units / 3) between the 32³ start grid's points.
    def thin(points):
        return capsule(points, (-0.3, 0.013, 0.021), (0.3, 0.017, 0.019), 0.012)

    dense = extract_mesh(thin, mode="dense", resolution=128)
    banded = extract_mesh(thin, resolution=128, lipschitz=1.0)
    plain = extract_mesh(thin, resolution=128, lipschitz=0.0)
    assert len(dense.faces) > 1000
    assert len(banded.faces) == len(dense.faces)
    assert len(plain.faces) == 0


def test_keep_largest_drops_detached_part():
    def two_spheres(points):
        big = np.linalg.norm(points - [0.2, 0.0, 0.0], axis=1) - 0.2
        small = np.linalg.norm(points - [-0.3, 0.0, 0.0], axis=1) - 0.05
        return np.minimum(big, small)

    kept = extract_mesh(two_spheres, resolution=64, keep_largest=True)
    both = extract_mesh(two_spheres, resolution=64, keep_largest=False)
    dense = extract_mesh(two_spheres, mode="dense", resolution=64, keep_largest=False)
    assert kept.vertices[:, 0].min() > -0.01
    assert both.vertices[:, 0].min() < -0.3
    assert len(both.faces) == len(dense.faces)


def test_no_negative_point_gives_empty_mesh():
    result = extract_mesh(lambda p: np.linalg.norm(p, axis=1) + 0.1, resolution=64)
    assert result.vertices.shape == (0, 3) and result.faces.shape == (0, 3)
    assert result.num_queries == 33**3  # only the start grid: nothing near a surface


def test_single_stage_and_chunking():
    calls = []

    def field(points):
        calls.append(len(points))
        assert points.dtype == np.float32 and points.shape[1] == 3
        return sphere(points)

    result = extract_mesh(field, resolution=64, two_stage=False, chunk_size=1000)
    assert max(calls) <= 1000 and sum(calls) == result.num_queries
    dense = extract_mesh(sphere, mode="dense", resolution=64, two_stage=False)
    assert len(result.faces) == len(dense.faces)
    assert result.timings["stage2"] == 0.0


def test_rejects_too_coarse_start_and_bad_arguments():
    with pytest.raises(ValueError, match="initial_resolution"):
        extract_mesh(sphere, initial_resolution=16)
    with pytest.raises(ValueError, match="mode"):
        extract_mesh(sphere, mode="sparse")
    with pytest.raises(ValueError, match="bounds"):
        extract_mesh(sphere, bounds=((0, 0, 0), (0, 1, 1)))
    with pytest.raises(ValueError, match="values"):
        extract_mesh(lambda p: np.zeros(3), resolution=64)


def test_torch_field_wrapper_gives_the_same_mesh():
    torch = pytest.importorskip("torch")
    centre = torch.tensor([0.05, -0.03, 0.02])

    def two_outputs(points):  # (n, 2): like the GF decoder's hand/object SDFs
        d = torch.linalg.norm(points - centre, dim=1)
        return torch.stack([d - 0.25, d - 0.1], dim=1)

    wrapped = extract_mesh(torch_field(two_outputs, output_index=0), resolution=48)
    reference = extract_mesh(sphere, resolution=48)
    assert len(wrapped.faces) == len(reference.faces)
    np.testing.assert_allclose(wrapped.vertices, reference.vertices, atol=1e-5)


def test_largest_component_and_watertight_helpers():
    import trimesh

    a = trimesh.creation.icosphere(subdivisions=2)
    b = trimesh.creation.box()
    vertices = np.concatenate([a.vertices, b.vertices + 5.0])
    faces = np.concatenate([a.faces, b.faces + len(a.vertices)])
    kept_vertices, kept_faces = largest_component(vertices, faces)
    assert len(kept_faces) == len(a.faces) and len(kept_vertices) == len(a.vertices)
    np.testing.assert_array_equal(kept_faces, a.faces)
    assert mesh_is_watertight(vertices, faces)
    assert not mesh_is_watertight(a.vertices, a.faces[1:])
    assert not mesh_is_watertight(a.vertices, np.concatenate([a.faces[:1, ::-1], a.faces[1:]]))


@pytest.mark.parametrize("shape", [sphere, hand], ids=lambda f: f.__name__)
def test_coarse_first_stage_finds_the_same_cube_for_fewer_queries(shape):
    """first_stage_resolution=64: the mesh stays within 0.01 cm² of the dense two-stage
    mesh and costs fewer queries than the 128 first stage (here ~10 %: these shapes fill
    much of the scene, so the second stage dominates; a hand in its frame box saves more)."""
    dense = extract_mesh(shape, mode="dense", resolution=128)
    full = extract_mesh(shape, resolution=128)
    coarse = extract_mesh(shape, resolution=128, first_stage_resolution=64)
    assert coarse.num_queries < full.num_queries, (coarse.num_queries, full.num_queries)
    assert chamfer_cm2(dense.vertices, coarse.vertices) <= 0.01
    assert coarse.timings["stage2"] > 0


@pytest.mark.parametrize("shape", [sphere, hand], ids=lambda f: f.__name__)
def test_coarser_first_stage_start_keeps_the_mesh_for_fewer_queries(shape):
    """first_stage_initial_resolution=16: the first stage starts from 17³ points instead of
    33³; the second stage's start grid is unchanged, so the mesh is the same."""
    ref = extract_mesh(shape, resolution=128, first_stage_resolution=64)
    coarse = extract_mesh(shape, resolution=128, first_stage_resolution=64,
                          first_stage_initial_resolution=16)
    assert coarse.num_queries < ref.num_queries, (coarse.num_queries, ref.num_queries)
    assert chamfer_cm2(ref.vertices, coarse.vertices) <= 1e-4


@pytest.mark.parametrize("shape", [torus, hand], ids=lambda f: f.__name__)
def test_unfilled_last_stage_gives_the_very_same_mesh(shape):
    """The second stage's never-evaluated points are left unfilled by default: marching
    cubes reads only the evaluated corners of the surface cells, so vertices and faces
    are identical to the interpolated grid's."""
    kwargs = dict(resolution=128, first_stage_resolution=64)
    filled = extract_mesh(shape, fill_last_stage=True, **kwargs)
    unfilled = extract_mesh(shape, **kwargs)
    assert len(filled.faces) > 1000
    np.testing.assert_array_equal(filled.vertices, unfilled.vertices)
    np.testing.assert_array_equal(filled.faces, unfilled.faces)
    assert filled.num_queries == unfilled.num_queries


def hand_and_blob(points):
    """The hand and a detached 2 cm blob beside it (not the largest component)."""
    return np.minimum(hand(points), np.linalg.norm(points - [0.35, -0.3, 0.1], axis=1) - 0.02)


@pytest.mark.parametrize("shape", [torus, finger, hand, hand_and_blob],
                         ids=lambda f: f.__name__)
@pytest.mark.parametrize("resolution", [128, 96, 64])
def test_trace_from_stride_four_keeps_the_largest_component_exactly(
        shape, resolution, monkeypatch: pytest.MonkeyPatch):
    """With ``keep_largest`` the mesh's stage seeds its trace from the bisected edges of
    stride-4 cells instead of splitting them to stride 2: the same vertices and faces as
    the stride-2 trace, for fewer queries."""
    from model.geometry import meshing

    kwargs = dict(resolution=resolution, first_stage_resolution=64,
                  first_stage_initial_resolution=16)
    four = extract_mesh(shape, **kwargs)
    original = meshing._adaptive_grid

    def stride_two(*args, **kw):  # the same call with trace_stride=2
        kw.pop("trace_stride", None)
        return original(*args[:8], **kw, trace_stride=2)

    monkeypatch.setattr(meshing, "_adaptive_grid", stride_two)
    two = extract_mesh(shape, **kwargs)
    assert len(two.faces) > 500
    np.testing.assert_array_equal(four.vertices, two.vertices)
    np.testing.assert_array_equal(four.faces, two.faces)
    assert four.num_queries < two.num_queries, (four.num_queries, two.num_queries)


def test_sorted_unique_matches_numpy():
    from model.geometry.meshing import _sorted_unique

    rng = np.random.default_rng(0)
    for n in (0, 1, 2, 50, 5000):
        x = rng.integers(0, 300, n)
        np.testing.assert_array_equal(_sorted_unique(x), np.unique(x))
