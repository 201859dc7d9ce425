"""HandSubset: skinning a subset of vertices gives the full model's rows and joints."""

import numpy as np
import pytest
import torch

from model.hand import load_hand_model


@pytest.fixture(scope="module")
def hand():
    return load_hand_model()


def test_subset_matches_full_model_rows_and_joints(hand):
    g = torch.Generator().manual_seed(0)
    params = (torch.randn(3, 3, generator=g) * 0.5, torch.randn(3, 45, generator=g) * 0.3,
              torch.randn(3, 10, generator=g), torch.randn(3, 3, generator=g) * 0.1)
    sub = hand.subset(np.arange(0, hand.num_vertices, 7))
    full, part = hand(*params), sub(*params)
    assert part.vertices.shape == (3, len(sub.vertex_ids), 3)
    # fingertips are always included, so the 21 keypoints are complete
    assert set(hand.tip_vertex_ids.tolist()) <= set(sub.vertex_ids.tolist())
    torch.testing.assert_close(part.vertices, full.vertices[:, sub.vertex_ids], atol=1e-6, rtol=0)
    torch.testing.assert_close(part.joints, full.joints, atol=1e-6, rtol=0)
    torch.testing.assert_close(part.transforms, full.transforms, atol=1e-6, rtol=0)


def test_subset_gradients_match(hand):
    pose = (torch.randn(2, 45) * 0.3).requires_grad_()
    sub = hand.subset(np.arange(0, hand.num_vertices, 3))
    sub(hand_pose=pose).vertices.square().sum().backward()
    g_sub = pose.grad.clone()
    pose.grad = None
    hand(hand_pose=pose).vertices[:, sub.vertex_ids].square().sum().backward()
    torch.testing.assert_close(g_sub, pose.grad, atol=1e-5, rtol=1e-4)


def test_rows_maps_ids_and_refuses_missing(hand):
    sub = hand.subset(np.array([10, 20, 30]))
    rows = sub.rows(np.array([20, 10]))
    np.testing.assert_array_equal(sub.vertex_ids[rows], [20, 10])
    with pytest.raises(ValueError, match="not in the subset"):
        sub.rows(np.array([11]))
    with pytest.raises(ValueError, match="vertex ids"):
        hand.subset(np.array([hand.num_vertices]))
