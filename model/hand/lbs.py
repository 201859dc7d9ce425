"""Linear blend skinning: the one skinning layer shared by every hand model.

All tensors are batched over a leading dimension ``B``; positions in metres.
The maths follows MANO/SMPL: shape blend shapes, joint regression, pose
correctives from ``(R - I)`` of the 15 non-root joints, forward kinematics
along the kinematic tree, then linear blend skinning.
"""

from __future__ import annotations

from functools import lru_cache

import torch

from model.geometry.transforms import axis_angle_to_matrix


@lru_cache(maxsize=8)
def _depth_levels(parents: tuple[int, ...]) -> list[tuple[list[int], list[int]]]:
    """Joints grouped by depth below the root: [(joints, their parents), ...], top down."""
    depth = [0] * len(parents)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    return [([j for j in range(len(parents)) if depth[j] == d],
             [parents[j] for j in range(len(parents)) if depth[j] == d])
            for d in range(1, max(depth, default=0) + 1)]


def batch_rigid_transform(
    rot_mats: torch.Tensor, joints: torch.Tensor, parents: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward kinematics.

    Parameters
    ----------
    rot_mats : (B, J, 3, 3) local joint rotations (joint 0 = global orientation)
    joints : (B, J, 3) rest-pose joint locations, metres
    parents : (J,) int, parent index of each joint (-1 for the root); parents precede children

    Returns
    -------
    posed_joints : (B, J, 3) posed joint locations
    rel_transforms : (B, J, 4, 4) transforms mapping rest-pose points to posed points
    """
    batch, n_joints = joints.shape[:2]
    rel_joints = joints.clone()
    rel_joints[:, 1:] = joints[:, 1:] - joints[:, parents[1:]]
    local = torch.zeros(batch, n_joints, 4, 4, dtype=joints.dtype, device=joints.device)
    local[..., :3, :3] = rot_mats
    local[..., :3, 3] = rel_joints
    local[..., 3, 3] = 1.0
    # One batched product per depth of the tree (MANO: 3 below the root) instead of one
    # per joint: the per-step cost of the fit and refinement loops is mostly op overhead.
    world = local.clone()
    for members, their_parents in _depth_levels(tuple(int(p) for p in parents.tolist())):
        world[:, members] = world[:, their_parents] @ local[:, members]
    posed_joints = world[..., :3, 3]
    # Remove the rest joint location so the transform applies to rest-pose points.
    offset = torch.einsum("bjik,bjk->bji", world[..., :3, :3], joints)
    rel = world.clone()
    rel[..., :3, 3] = world[..., :3, 3] - offset
    return posed_joints, rel


def lbs(
    betas: torch.Tensor,
    full_pose: torch.Tensor,
    v_template: torch.Tensor,
    shapedirs: torch.Tensor,
    posedirs: torch.Tensor,
    j_regressor: torch.Tensor | None,
    parents: torch.Tensor,
    weights: torch.Tensor,
    rest_joints: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Skin a batch of hands.

    Parameters
    ----------
    betas : (B, S) shape coefficients
    full_pose : (B, 16 * 3) axis-angle of the root and the 15 joints (rest-frame axes)
    v_template : (V, 3) rest vertices, metres
    shapedirs : (V, 3, S) shape blend shapes (metres per unit beta)
    posedirs : (P, V * 3) pose correctives, P = 15 * 9, applied to (R - I) features
    j_regressor : (J, V) joint regressor, or None when ``rest_joints`` is given
    parents : (J,) int64
    weights : (V, J) skinning weights
    rest_joints : (B, J, 3) shaped rest-pose joints, optional. Given, the joints are not
        regressed from the vertices, so ``v_template`` may be a subset of the mesh
        (:class:`model.hand.model.HandSubset`).

    Returns
    -------
    vertices : (B, V, 3) posed vertices (before global translation)
    joints : (B, J, 3) posed joints
    transforms : (B, J, 4, 4) per-joint rest->posed transforms
    """
    batch = betas.shape[0]
    v_shaped = v_template + torch.einsum("bl,vkl->bvk", betas, shapedirs)
    if rest_joints is not None:
        joints = rest_joints
    elif j_regressor is not None:
        joints = torch.einsum("jv,bvk->bjk", j_regressor, v_shaped)
    else:
        raise ValueError("lbs needs j_regressor or rest_joints")
    rot_mats = axis_angle_to_matrix(full_pose.reshape(batch, -1, 3))
    eye = torch.eye(3, dtype=rot_mats.dtype, device=rot_mats.device)
    pose_feature = (rot_mats[:, 1:] - eye).reshape(batch, -1)
    v_posed = v_shaped + (pose_feature @ posedirs).reshape(batch, -1, 3)
    posed_joints, transforms = batch_rigid_transform(rot_mats, joints, parents)
    per_vertex = torch.einsum("vj,bjik->bvik", weights, transforms)
    vertices = torch.einsum("bvik,bvk->bvi", per_vertex[..., :3, :3], v_posed) + per_vertex[..., :3, 3]
    return vertices, posed_joints, transforms
