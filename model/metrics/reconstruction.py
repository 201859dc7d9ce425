"""Reconstruction quality: Chamfer distance, joint error, scale+translation alignment.

Definitions (Grasping Field appendix C, following DeepSDF's evaluation code):

- **Chamfer distance (cm²)**: with ``d(x, Y) = min_y ||x - y||`` in cm,
  ``CD(A, B) = mean_{a in A} d(a, B)² + mean_{b in B} d(b, A)²`` — the *sum*
  of the two one-directional means of squared nearest-neighbour distances
  (DeepSDF ``compute_trimesh_chamfer``; the paper samples 30,000 points on
  each surface). Identical clouds give 0; a cloud and its copy shifted by
  ``s`` cm (with ``s`` below half the point spacing) give ``2 s²``.
- **Joint error (cm)**: mean over the 21 keypoints of the Euclidean distance.
- **Alignment**: a single image does not fix scale and global translation, so
  the paper optimises a scale and a translation of the prediction to match
  the ground truth before measuring (and we report unaligned numbers too).
  :func:`align_scale_translation` solves this in closed form for
  corresponding points and by alternating nearest-neighbour matching with the
  closed-form step (a scale+translation ICP on the symmetric Chamfer
  objective) for unordered surface samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

__all__ = [
    "Alignment",
    "align_scale_translation",
    "chamfer_distance_cm2",
    "mean_joint_error_cm",
]

_CM_PER_M = 100.0


def _points(x: ArrayLike, name: str) -> np.ndarray:
    p = np.asarray(x, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"{name} must be a non-empty (n, 3) array, got shape {p.shape}")
    return p


def chamfer_distance_cm2(points_a: ArrayLike, points_b: ArrayLike) -> float:
    """Symmetric Chamfer distance between two point clouds, cm².

    Parameters
    ----------
    points_a : (n, 3) float, metres
    points_b : (m, 3) float, metres

    Returns
    -------
    float
        ``mean_a min_b |a-b|² + mean_b min_a |a-b|²`` in cm² (sum of the two
        directions, as DeepSDF and the Grasping Field paper).
    """
    a = _points(points_a, "points_a") * _CM_PER_M
    b = _points(points_b, "points_b") * _CM_PER_M
    d_ab, _ = cKDTree(b).query(a, k=1)
    d_ba, _ = cKDTree(a).query(b, k=1)
    return float(np.mean(d_ab**2) + np.mean(d_ba**2))


def mean_joint_error_cm(pred_joints: ArrayLike, gt_joints: ArrayLike) -> float:
    """Mean Euclidean joint error, cm.

    Parameters
    ----------
    pred_joints : (..., J, 3) float, metres
        Usually (21, 3) keypoints; leading batch axes are averaged over too.
    gt_joints : same shape as ``pred_joints``, metres

    Returns
    -------
    float
        Mean over all joints (and batch entries) of ``||pred - gt||``, cm.
    """
    pred = np.asarray(pred_joints, dtype=np.float64)
    gt = np.asarray(gt_joints, dtype=np.float64)
    if pred.shape != gt.shape or pred.shape[-1] != 3:
        raise ValueError(f"shapes differ or are not (..., 3): {pred.shape} vs {gt.shape}")
    return float(np.linalg.norm(pred - gt, axis=-1).mean() * _CM_PER_M)


@dataclass(frozen=True)
class Alignment:
    """Result of :func:`align_scale_translation`.

    Attributes
    ----------
    aligned : (n, 3) float, metres
        ``scale * pred_points + translation``.
    scale : float
    translation : (3,) float, metres
    """

    aligned: np.ndarray
    scale: float
    translation: np.ndarray

    def __iter__(self):  # allows ``aligned, scale, translation = align_...(...)``
        return iter((self.aligned, self.scale, self.translation))

    def apply(self, points: ArrayLike) -> np.ndarray:
        """Apply the same transform to other points (e.g. the predicted object).

        Parameters
        ----------
        points : (k, 3) float, metres

        Returns
        -------
        (k, 3) float, metres
        """
        return self.scale * np.asarray(points, dtype=np.float64) + self.translation


def _closed_form(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray]:
    """argmin_{s,t} sum ||s src_i + t - dst_i||² for paired rows."""
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    src_c, dst_c = src - mu_s, dst - mu_d
    denom = float(np.sum(src_c * src_c))
    scale = float(np.sum(src_c * dst_c) / denom) if denom > 0 else 1.0
    return scale, mu_d - scale * mu_s


def align_scale_translation(
    pred_points: ArrayLike,
    gt_points: ArrayLike,
    correspondences: bool = True,
    iterations: int = 30,
    tolerance: float = 1e-10,
) -> Alignment:
    """Least-squares scale + translation aligning a prediction to ground truth.

    Parameters
    ----------
    pred_points : (n, 3) float, metres
    gt_points : (m, 3) float, metres
    correspondences : bool
        True: row ``i`` of ``pred_points`` corresponds to row ``i`` of
        ``gt_points`` (joints, same-topology vertices; needs ``n == m``) and
        the closed-form solution of ``min_{s,t} sum ||s p_i + t - g_i||²`` is
        returned. False: unordered surface samples; minimise the symmetric
        Chamfer objective by alternating nearest-neighbour matching (both
        directions) with the closed-form step, starting from matched centroids
        and RMS radii.
    iterations : int
        Maximum number of alternations (``correspondences=False`` only).
    tolerance : float
        Stop when the Chamfer objective (m²) improves by less than this.

    Returns
    -------
    Alignment
        ``(aligned, scale, translation)``; unpacks as a tuple.
    """
    pred = _points(pred_points, "pred_points")
    gt = _points(gt_points, "gt_points")
    if correspondences:
        if pred.shape != gt.shape:
            raise ValueError("correspondences=True needs pred and gt of the same shape")
        scale, translation = _closed_form(pred, gt)
        return Alignment(scale * pred + translation, scale, translation)

    mu_p, mu_g = pred.mean(axis=0), gt.mean(axis=0)
    rms_p = np.sqrt(np.mean(np.sum((pred - mu_p) ** 2, axis=1)))
    rms_g = np.sqrt(np.mean(np.sum((gt - mu_g) ** 2, axis=1)))
    scale = float(rms_g / rms_p) if rms_p > 0 else 1.0
    translation = mu_g - scale * mu_p
    gt_tree = cKDTree(gt)
    previous = np.inf
    for _ in range(max(int(iterations), 1)):
        moved = scale * pred + translation
        d_pg, nn_pg = gt_tree.query(moved, k=1)
        d_gp, nn_gp = cKDTree(moved).query(gt, k=1)
        objective = float(np.mean(d_pg**2) + np.mean(d_gp**2))
        if previous - objective < tolerance:
            break
        previous = objective
        src = np.concatenate([pred, pred[nn_gp]])
        dst = np.concatenate([gt[nn_pg], gt])
        # Weight both directions equally, as in the Chamfer objective.
        weights = np.concatenate([np.full(len(pred), 1 / len(pred)), np.full(len(gt), 1 / len(gt))])
        w = weights[:, None]
        mu_s = np.sum(w * src, axis=0) / weights.sum()
        mu_d = np.sum(w * dst, axis=0) / weights.sum()
        src_c, dst_c = src - mu_s, dst - mu_d
        denom = float(np.sum(w * src_c * src_c))
        scale = float(np.sum(w * src_c * dst_c) / denom) if denom > 0 else scale
        translation = mu_d - scale * mu_s
    return Alignment(scale * pred + translation, scale, translation)
