"""Simulation displacement (obman protocol) and the cached V-HACD decomposition."""

from __future__ import annotations

import numpy as np
import pybullet
import pytest
import trimesh
from scipy.spatial import Delaunay

from model.metrics.simulation import (
    ObjectSimulation,
    VhacdParams,
    convex_decomposition,
    convex_decomposition_path,
    default_cache_dir,
    simulation_displacement_cm,
)


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("vhacd")


def _box(extents_m, centre_m=(0.0, 0.0, 0.0)):
    mesh = trimesh.creation.box(extents=extents_m)
    mesh.apply_translation(centre_m)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


OBJECT = _box((0.04, 0.04, 0.04))  # 4 cm cube, faces at ±2 cm


def _pinching_slabs(squeeze_m: float):
    """Two static 1 cm slabs on the ±x faces of the cube, pressed in by squeeze_m."""
    left = _box((0.01, 0.06, 0.06), (-0.025 + squeeze_m, 0.0, 0.0))
    right = _box((0.01, 0.06, 0.06), (0.025 - squeeze_m, 0.0, 0.0))
    return np.concatenate([left[0], right[0]]), np.concatenate([left[1], right[1] + 8])


def test_unsupported_object_free_falls(cache_dir):
    far_hand = _box((0.01, 0.01, 0.01), (1.0, 1.0, 1.0))
    result = simulation_displacement_cm(*far_hand, *OBJECT, cache_dir=cache_dir)
    # 35 steps of 1/240 s: 0.5 g t² = 10.42 cm; pybullet's semi-implicit Euler gives
    # g dt² n(n+1)/2 = 10.72 cm, minus a little linear damping.
    assert result.displacement_cm == pytest.approx(10.72, abs=0.2)
    assert result.end_position_m[2] < result.start_position_m[2]
    np.testing.assert_allclose(result.end_position_m[:2], 0.0, atol=1e-6)
    assert result.trajectory_m.shape == (36, 3)


def test_pinched_box_is_held(cache_dir):
    hand_v, hand_f = _pinching_slabs(squeeze_m=0.0005)
    result = simulation_displacement_cm(hand_v, hand_f, *OBJECT, cache_dir=cache_dir)
    assert result.displacement_cm < 1.0
    # A single slab cannot hold it: the box slides/falls most of the free-fall distance.
    one_slab = simulation_displacement_cm(hand_v[:8], hand_f[:12], *OBJECT, cache_dir=cache_dir)
    assert one_slab.displacement_cm > 3.0


def test_reused_world_gives_the_fresh_result_bit_for_bit(cache_dir):
    # Held, sliding and free-falling hands in an order where each follows a different one.
    hands = [_pinching_slabs(0.0005), _box((0.01, 0.01, 0.01), (1.0, 1.0, 1.0)),
             (_pinching_slabs(0.0005)[0][:8], _pinching_slabs(0.0005)[1][:12]),
             _pinching_slabs(0.001), _pinching_slabs(0.0005)]
    fresh = [simulation_displacement_cm(v, f, *OBJECT, cache_dir=cache_dir) for v, f in hands]
    with ObjectSimulation(*OBJECT, cache_dir=cache_dir) as world:
        reused = [world.displacement(v, f) for v, f in hands]
    assert world.client == -1  # disconnected on leaving the block
    for a, b in zip(fresh, reused, strict=True):
        np.testing.assert_array_equal(a.trajectory_m, b.trajectory_m)
        assert a.displacement_cm == b.displacement_cm
    held, far, one_slab = (r.displacement_cm for r in reused[:3])
    assert held < 1.0 and far == pytest.approx(10.72, abs=0.2) and one_slab > 3.0


def test_decomposition_is_cached_and_translation_invariant(cache_dir):
    v, f = _box((0.03, 0.02, 0.05), (0.1, 0.0, 0.0))
    path, centre, cached = convex_decomposition_path(v, f, cache_dir=cache_dir)
    assert not cached and path.is_file() and path.parent == cache_dir
    np.testing.assert_allclose(centre, [0.1, 0.0, 0.0], atol=1e-12)
    again, _, cached_again = convex_decomposition_path(v + 0.05, f, cache_dir=cache_dir)
    assert cached_again and again == path
    parts = convex_decomposition(v, f, cache_dir=cache_dir)
    assert len(parts) == 1  # a box is its own convex hull
    # V-HACD works on voxels (~1 mm here), so the hull may be inflated by a fraction of one.
    np.testing.assert_allclose(parts[0][0].min(axis=0), v.min(axis=0), atol=1e-3)
    np.testing.assert_allclose(parts[0][0].max(axis=0), v.max(axis=0), atol=1e-3)


def test_cache_dir_from_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("GF_CACHE_DIR", str(tmp_path))
    assert default_cache_dir() == tmp_path / "vhacd"
    monkeypatch.delenv("GF_CACHE_DIR")
    assert default_cache_dir().parts[-3:] == (".cache", "graspfield", "vhacd")


def test_client_is_disconnected_on_error(cache_dir, monkeypatch):
    clients = []
    real_connect = pybullet.connect

    def recording_connect(*args, **kwargs):
        clients.append(real_connect(*args, **kwargs))
        return clients[-1]

    def failing_step(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(pybullet, "connect", recording_connect)
    monkeypatch.setattr(pybullet, "stepSimulation", failing_step)
    with pytest.raises(RuntimeError, match="boom"):
        simulation_displacement_cm(*_pinching_slabs(0.0005), *OBJECT, cache_dir=cache_dir)
    assert len(clients) == 1
    assert not pybullet.isConnected(physicsClientId=clients[0])


def test_mug_decomposition_keeps_the_cavity_empty(cache_dir):
    # A cup: outer radius 4 cm, wall 5 mm, floor 6 mm, 10 cm tall (concave).
    profile = [[0, 0], [0.04, 0], [0.04, 0.10], [0.035, 0.10], [0.035, 0.006], [0, 0.006]]
    mug = trimesh.creation.revolve(np.asarray(profile), sections=48)
    parts = convex_decomposition(mug.vertices, mug.faces, cache_dir, VhacdParams())
    assert len(parts) >= 4
    hulls = [Delaunay(pv) for pv, _ in parts]

    def covered(points):
        return np.any([h.find_simplex(points) >= 0 for h in hulls], axis=0)

    angle = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    z = np.linspace(0.02, 0.09, 8)
    a, zz = np.meshgrid(angle, z)
    ring = lambda r: np.stack([r * np.cos(a), r * np.sin(a), zz], axis=-1).reshape(-1, 3)  # noqa: E731
    assert covered(ring(0.015)).mean() == 0.0  # the cavity stays empty
    assert covered(ring(0.0375)).mean() > 0.9  # the wall is covered
