"""Chamfer distance (cm²), joint error (cm) and scale+translation alignment."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from model.metrics.reconstruction import (
    align_scale_translation,
    chamfer_distance_cm2,
    mean_joint_error_cm,
)


def _grid_cloud():
    axis = np.arange(5) * 0.01  # 1 cm spacing, metres
    return np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)


def test_chamfer_of_identical_clouds_is_zero():
    cloud = _grid_cloud()
    assert chamfer_distance_cm2(cloud, cloud.copy()) == 0.0


def test_chamfer_of_shifted_cloud_is_twice_the_squared_shift():
    cloud = _grid_cloud()
    shifted = cloud + np.array([0.001, 0.0, 0.0])  # 0.1 cm, below half the spacing
    # Each direction: mean of 0.1² = 0.01 cm²; the two directions are summed.
    assert chamfer_distance_cm2(cloud, shifted) == pytest.approx(0.02, abs=1e-12)


def test_chamfer_is_symmetric_sum_of_directional_means():
    a = np.zeros((1, 3))
    b = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]])
    # a->b: 0; b->a: mean(0, 1 cm²) = 0.5 cm².
    assert chamfer_distance_cm2(a, b) == pytest.approx(0.5)
    assert chamfer_distance_cm2(b, a) == pytest.approx(0.5)


def test_mean_joint_error_cm():
    rng = np.random.default_rng(0)
    gt = rng.normal(scale=0.05, size=(21, 3))
    pred = gt + np.array([0.003, 0.004, 0.0])  # 5 mm each
    assert mean_joint_error_cm(pred, gt) == pytest.approx(0.5)
    with pytest.raises(ValueError):
        mean_joint_error_cm(pred[:20], gt)


def test_alignment_with_correspondences_is_exact():
    rng = np.random.default_rng(1)
    pred = rng.normal(scale=0.05, size=(21, 3))
    gt = 1.2 * pred + np.array([0.1, -0.02, 0.3])
    aligned, scale, translation = align_scale_translation(pred, gt)
    assert scale == pytest.approx(1.2)
    np.testing.assert_allclose(translation, [0.1, -0.02, 0.3], atol=1e-12)
    np.testing.assert_allclose(aligned, gt, atol=1e-12)
    assert mean_joint_error_cm(aligned, gt) < 1e-9


def test_alignment_without_correspondences_recovers_scale_and_shift():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.04)
    pred, _ = trimesh.sample.sample_surface(sphere, 3000, seed=0)
    gt_surface, _ = trimesh.sample.sample_surface(sphere, 3000, seed=1)
    gt = 0.9 * gt_surface + np.array([0.01, 0.02, -0.005])
    result = align_scale_translation(pred, gt, correspondences=False)
    assert result.scale == pytest.approx(0.9, rel=0.01)
    np.testing.assert_allclose(result.translation, [0.01, 0.02, -0.005], atol=5e-4)
    before = chamfer_distance_cm2(pred, gt)
    after = chamfer_distance_cm2(result.aligned, gt)
    assert after < 0.1 * before
    np.testing.assert_allclose(result.apply(pred), result.aligned)
