"""HandModel.coarse_mesh: a decimated triangulation on the hand's own vertices."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from model.hand import load_hand_model


def _surface_samples(vertices: np.ndarray, faces: np.ndarray, count: int) -> np.ndarray:
    """``count`` points per triangle at fixed barycentric weights, (F * count, 3)."""
    rng = np.random.default_rng(0)
    w = rng.dirichlet(np.ones(3), size=count)  # (count, 3)
    return np.einsum("ck,fkd->fcd", w, vertices[faces]).reshape(-1, 3)


def test_coarse_mesh_follows_every_pose_of_the_full_hand() -> None:
    """The coarse mesh is ~max_faces triangles over a sorted subset of the hand's vertices;
    posed with the full hand's vertices at ``ids`` it stays within a few millimetres of the
    posed full surface (both ways), so it can stand in for the hand in a physics test."""
    hand = load_hand_model()
    ids, faces = hand.coarse_mesh(900)
    assert ids.dtype == np.int64 and faces.dtype == np.int64 and faces.shape[1] == 3
    assert np.all(np.diff(ids) > 0) and ids.min() >= 0 and ids.max() < hand.num_vertices
    assert 600 <= len(faces) <= 950 and faces.max() == len(ids) - 1
    assert len(faces) < len(hand.faces) // 3
    assert np.all(faces[:, 0] != faces[:, 1]) and np.all(faces[:, 1] != faces[:, 2])
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        posed = hand(0.5 * torch.randn(2, 3, generator=g), 0.5 * torch.randn(2, 45, generator=g),
                     transl=torch.tensor([[0.1, -0.2, 0.3], [0.0, 0.0, 0.0]])).vertices
    for full in posed.double().numpy():
        coarse = full[ids]
        fine_pts = _surface_samples(full, np.asarray(hand.faces), 3)
        coarse_pts = _surface_samples(coarse, faces, 3)
        # every coarse surface point near the full surface, and the full surface covered
        assert cKDTree(fine_pts).query(coarse_pts)[0].max() < 0.006
        assert np.percentile(cKDTree(coarse_pts).query(fine_pts)[0], 99) < 0.006


def test_coarse_mesh_is_cached_copies_and_full_at_or_above_the_face_count() -> None:
    hand = load_hand_model()
    ids, faces = hand.coarse_mesh(400)
    faces[:] = 0  # the caller's copy
    again_ids, again = hand.coarse_mesh(400)
    assert np.array_equal(again_ids, ids) and again.max() == len(ids) - 1
    full_ids, full = hand.coarse_mesh(len(hand.faces))
    assert np.array_equal(full_ids, np.arange(hand.num_vertices))
    assert np.array_equal(full, np.asarray(hand.faces))
    with pytest.raises(ValueError, match="max_faces"):
        hand.coarse_mesh(8)
