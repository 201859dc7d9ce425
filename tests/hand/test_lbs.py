"""The shared LBS layer: forward kinematics and locality of a joint's rotation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model.geometry.transforms import axis_angle_to_matrix
from model.hand import load_hand_model
from model.hand.build_open_hand import PARENTS
from model.hand.lbs import batch_rigid_transform


def _subtree(j: int) -> list[int]:
    out = [j]
    for k in range(j + 1, 16):
        if PARENTS[k] in out:
            out.append(k)
    return out


@pytest.fixture(scope="module")
def hand():
    return load_hand_model(dtype=torch.float64)


def test_identity_rotations_keep_rest_joints():
    joints = torch.randn(2, 16, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    rot = torch.eye(3, dtype=torch.float64).expand(2, 16, 3, 3)
    posed, transforms = batch_rigid_transform(rot, joints, torch.as_tensor(PARENTS))
    assert torch.allclose(posed, joints, atol=1e-12)
    assert torch.allclose(transforms, torch.eye(4, dtype=torch.float64).expand(2, 16, 4, 4), atol=1e-12)


def test_global_orient_is_a_rigid_rotation_about_the_root(hand):
    root = torch.tensor([[0.3, -0.7, 0.4]], dtype=torch.float64)
    posed = hand(global_orient=root)
    rest = hand()
    rot = axis_angle_to_matrix(root)[0]
    j0 = rest.joints16[0, 0]
    expected = (rest.vertices[0] - j0) @ rot.T + j0
    assert torch.allclose(posed.vertices[0], expected, atol=1e-9)


@pytest.mark.parametrize("joint", range(1, 16))
def test_rotating_a_joint_moves_only_its_descendants(hand, joint):
    """Vertices without weight on the joint's subtree and > 2 cm away stay put (<= 1e-7 m)."""
    v = hand.v_template.numpy()
    rest_joints = hand.j_regressor.numpy() @ v
    sub = _subtree(joint)
    pose = torch.zeros(1, 45, dtype=torch.float64)
    pose[0, 3 * (joint - 1) : 3 * joint] = torch.as_tensor(hand.joint_axes[joint - 1, 0] * 1.0)
    out = hand(hand_pose=pose)
    moved = np.linalg.norm(out.vertices[0].numpy() - v, axis=1)
    weight = hand.lbs_weights.numpy()[:, sub].sum(axis=1)
    fixed = (weight == 0) & (np.linalg.norm(v - rest_joints[joint], axis=1) > 0.02)
    assert fixed.sum() >= 150
    assert moved[fixed].max() <= 1e-7
    # the rotated segment itself does move (by cm at 1 rad)
    assert moved.max() > 0.01
    others = [k for k in range(16) if k not in sub]
    np.testing.assert_allclose(out.joints16[0, others].numpy(), rest_joints[others], atol=1e-9)
    children = sub[1:]
    if children:
        assert np.linalg.norm(out.joints16[0, children].numpy() - rest_joints[children], axis=1).min() > 0.005


def test_skinning_matches_the_per_vertex_textbook_formula(hand):
    """The column-wise skinning layout equals v' = (sum_j w_vj T_j) [v; 1], values and gradients."""
    from model.hand.lbs import lbs

    g = torch.Generator().manual_seed(3)
    betas = torch.randn(3, 10, dtype=torch.float64, generator=g).requires_grad_(True)
    pose = (0.4 * torch.randn(3, 48, dtype=torch.float64, generator=g)).requires_grad_(True)
    args = (hand.v_template, hand.shapedirs, hand.posedirs, hand.j_regressor, hand.parents,
            hand.lbs_weights)
    vertices, _, transforms = lbs(betas, pose, *args)
    # The posed, shaped rest vertices, rebuilt as the layer defines them.
    n_v = hand.v_template.shape[0]
    v_shaped = hand.v_template + torch.einsum("bs,vcs->bvc", betas, hand.shapedirs)
    rot = axis_angle_to_matrix(pose.reshape(3, -1, 3))
    feature = (rot[:, 1:] - torch.eye(3, dtype=torch.float64)).reshape(3, -1)
    v_posed = v_shaped + (feature @ hand.posedirs).reshape(3, n_v, 3)
    blended = torch.einsum("vj,bjrc->bvrc", hand.lbs_weights, transforms)
    homogeneous = torch.cat([v_posed, torch.ones(3, n_v, 1, dtype=torch.float64)], -1)
    expected = torch.einsum("bvrc,bvc->bvr", blended, homogeneous)[..., :3]
    torch.testing.assert_close(vertices, expected, rtol=0, atol=1e-12)
    weights = torch.randn(vertices.shape, dtype=torch.float64, generator=g)
    grads = torch.autograd.grad((vertices * weights).sum(), (betas, pose), retain_graph=True)
    grads_ref = torch.autograd.grad((expected * weights).sum(), (betas, pose))
    for a, b in zip(grads, grads_ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-12)
