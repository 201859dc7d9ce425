"""Grasp diversity (HALO protocol, Karunratanakul et al. 3DV 2021).

The generated grasps for one or many objects are described by their 21 hand
keypoints in the object's canonical frame (object-centric, as produced by the
grasp generator; the caller must not re-centre them on the hand). The
flattened keypoints, ``(N, 63)`` in cm, are clustered by k-means into 20
clusters. Two numbers summarise the clustering:

- **entropy**: Shannon entropy (natural log) of the cluster-size histogram,
  ``-sum_k p_k log p_k`` with ``p_k = n_k / N``. It is ``log k`` when the
  samples fill ``k`` clusters equally (``log 20 ≈ 3.00`` at most) and 0 when
  all grasps fall into one cluster. Higher is more diverse.
- **mean cluster size (cm)**: for each non-empty cluster, the mean Euclidean
  distance (in the 63-d space of flattened keypoints, cm) of its members to
  the cluster centre; then the mean over non-empty clusters. Larger means
  the grasps within a mode still vary.

k-means here is a seeded numpy Lloyd's algorithm with k-means++
initialisation and several restarts (the lowest inertia wins), so the result
is deterministic for a given ``seed``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["DiversityResult", "grasp_diversity", "kmeans"]

_CM_PER_M = 100.0


@dataclass(frozen=True)
class DiversityResult:
    """Diversity of a set of grasps.

    Attributes
    ----------
    entropy : float
        Entropy (nats) of the cluster histogram.
    mean_cluster_size_cm : float
        Mean over non-empty clusters of the mean member-to-centre distance, cm.
    labels : (N,) int
        Cluster of each grasp, in ``0..n_clusters-1``.
    cluster_sizes_cm : (n_clusters,) float
        Per-cluster mean member-to-centre distance, cm (NaN for empty ones).
    counts : (n_clusters,) int
        Members per cluster.
    """

    entropy: float
    mean_cluster_size_cm: float
    labels: np.ndarray
    cluster_sizes_cm: np.ndarray
    counts: np.ndarray

    @property
    def mean_cluster_size(self) -> float:
        """Alias of ``mean_cluster_size_cm`` (HALO's column name)."""
        return self.mean_cluster_size_cm


def _squared_distances(x: np.ndarray, centres: np.ndarray) -> np.ndarray:
    d2 = (x * x).sum(1)[:, None] - 2.0 * x @ centres.T + (centres * centres).sum(1)[None, :]
    return np.maximum(d2, 0.0)


def _kmeans_once(
    x: np.ndarray, k: int, rng: np.random.Generator, max_iter: int
) -> tuple[np.ndarray, np.ndarray, float]:
    n = len(x)
    centres = np.empty((k, x.shape[1]))
    centres[0] = x[rng.integers(n)]
    closest = _squared_distances(x, centres[:1])[:, 0]
    for j in range(1, k):  # k-means++ seeding
        total = closest.sum()
        idx = rng.choice(n, p=closest / total) if total > 0 else rng.integers(n)
        centres[j] = x[idx]
        closest = np.minimum(closest, _squared_distances(x, centres[j : j + 1])[:, 0])
    labels = np.full(n, -1)
    for _ in range(max_iter):
        d2 = _squared_distances(x, centres)
        new_labels = d2.argmin(axis=1)
        if np.array_equal(new_labels, labels):
            break
        labels = new_labels
        for j in range(k):
            members = labels == j
            if members.any():
                centres[j] = x[members].mean(axis=0)
            else:  # re-seed an empty cluster at the worst-fitted point
                far = int(d2[np.arange(n), labels].argmax())
                centres[j] = x[far]
                labels[far] = j
    d2 = _squared_distances(x, centres)
    labels = d2.argmin(axis=1)
    inertia = float(d2[np.arange(n), labels].sum())
    return labels, centres, inertia


def kmeans(
    data: ArrayLike, n_clusters: int, seed: int = 0, n_init: int = 10, max_iter: int = 300
) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic k-means (k-means++ init, Lloyd iterations, restarts).

    Parameters
    ----------
    data : (N, D) float
    n_clusters : int
        ``1 <= n_clusters <= N``.
    seed : int
    n_init : int
        Number of restarts; the lowest within-cluster sum of squares wins.
    max_iter : int

    Returns
    -------
    labels : (N,) int
    centres : (n_clusters, D) float
    """
    x = np.asarray(data, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"data must be (N, D), got {x.shape}")
    if not 1 <= n_clusters <= len(x):
        raise ValueError(f"need 1 <= n_clusters <= N, got n_clusters={n_clusters}, N={len(x)}")
    rng = np.random.default_rng(seed)
    best: tuple[np.ndarray, np.ndarray, float] | None = None
    for _ in range(max(int(n_init), 1)):
        run = _kmeans_once(x, n_clusters, rng, max_iter)
        if best is None or run[2] < best[2]:
            best = run
    assert best is not None
    return best[0], best[1]


def grasp_diversity(
    keypoints: ArrayLike, n_clusters: int = 20, seed: int = 0, n_init: int = 10
) -> DiversityResult:
    """Entropy and mean cluster size of k-means clusters of grasp keypoints.

    Parameters
    ----------
    keypoints : (N, 21, 3) float, metres
        Hand keypoints of N grasps in the object's canonical frame (any
        (N, K, 3) works).
    n_clusters : int
        Number of k-means clusters (20 in HALO); must not exceed N.
    seed : int
        Seed of the k-means initialisation; same seed, same result.
    n_init : int
        k-means restarts.

    Returns
    -------
    DiversityResult
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.ndim != 3 or kp.shape[2] != 3:
        raise ValueError(f"keypoints must be (N, K, 3), got {kp.shape}")
    x = kp.reshape(len(kp), -1) * _CM_PER_M
    labels, centres = kmeans(x, n_clusters, seed=seed, n_init=n_init)
    counts = np.bincount(labels, minlength=n_clusters)
    p = counts[counts > 0] / len(x)
    entropy = float(-(p * np.log(p)).sum())
    member_dist = np.linalg.norm(x - centres[labels], axis=1)
    sizes = np.full(n_clusters, np.nan)
    for j in np.flatnonzero(counts):
        sizes[j] = member_dist[labels == j].mean()
    return DiversityResult(
        entropy=entropy,
        mean_cluster_size_cm=float(np.nanmean(sizes)),
        labels=labels,
        cluster_sizes_cm=sizes,
        counts=counts,
    )
