"""Grasp diversity: k-means entropy and mean cluster size (HALO protocol)."""

from __future__ import annotations

import numpy as np
import pytest

from model.metrics.diversity import grasp_diversity


def _clustered_keypoints(n_groups: int, spread_m: float = 0.01, seed: int = 0):
    """n_groups well-separated groups of 4 grasps, each at distance spread_m from its centre."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(scale=1.0, size=(n_groups, 63))  # ~1 m apart in 63-d
    e1, e2 = np.eye(63)[0], np.eye(63)[1]
    offsets = spread_m * np.stack([e1, -e1, e2, -e2])
    flat = (centres[:, None, :] + offsets[None]).reshape(-1, 63)
    groups = np.repeat(np.arange(n_groups), 4)
    return flat.reshape(-1, 21, 3), groups


@pytest.mark.parametrize("k", [4, 20])
def test_entropy_is_log_k_for_equal_separated_clusters(k):
    keypoints, groups = _clustered_keypoints(k)
    result = grasp_diversity(keypoints, n_clusters=k, seed=0)
    assert result.entropy == pytest.approx(np.log(k), abs=1e-12)
    # Each group is one cluster: the member-to-centre distance is exactly 1 cm.
    assert result.mean_cluster_size_cm == pytest.approx(1.0, abs=1e-9)
    assert result.mean_cluster_size == result.mean_cluster_size_cm
    for g in range(k):
        assert len(np.unique(result.labels[groups == g])) == 1
    assert sorted(result.counts.tolist()) == [4] * k


def test_single_mode_has_zero_entropy():
    keypoints, _ = _clustered_keypoints(1)
    result = grasp_diversity(keypoints, n_clusters=1)
    assert result.entropy == 0.0
    assert result.mean_cluster_size_cm == pytest.approx(1.0)


def test_same_seed_same_labels():
    rng = np.random.default_rng(3)
    keypoints = rng.normal(scale=0.05, size=(60, 21, 3))
    a = grasp_diversity(keypoints, n_clusters=20, seed=7)
    b = grasp_diversity(keypoints, n_clusters=20, seed=7)
    np.testing.assert_array_equal(a.labels, b.labels)
    assert a.entropy == b.entropy
    assert 0.0 < a.entropy <= np.log(20) + 1e-12


def test_more_clusters_than_grasps_is_an_error():
    with pytest.raises(ValueError):
        grasp_diversity(np.zeros((5, 21, 3)), n_clusters=20)
