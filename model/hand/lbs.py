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
def _level_plan(parents: tuple[int, ...]) -> tuple[list[tuple[torch.Tensor, torch.Tensor]],
                                                  torch.Tensor]:
    """The kinematic tree by depth below the root, for :func:`batch_rigid_transform`.

    Returns ``[(members, parent_positions), ...]`` top down, where ``parent_positions``
    index each member's parent in the previous level's member list, and the permutation
    that puts the concatenated levels (root first) back in joint order.
    """
    depth = [0] * len(parents)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    levels = [[0]] + [[j for j in range(len(parents)) if depth[j] == d]
                      for d in range(1, max(depth, default=0) + 1)]
    plan = []
    for d in range(1, len(levels)):
        previous = {j: i for i, j in enumerate(levels[d - 1])}
        plan.append((torch.tensor(levels[d]),
                     torch.tensor([previous[parents[j]] for j in levels[d]])))
    inverse = torch.empty(len(parents), dtype=torch.long)
    inverse[torch.tensor([j for level in levels for j in level])] = torch.arange(len(parents))
    return plan, inverse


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
    plan, inverse = _level_plan(tuple(int(p) for p in parents.tolist()))
    rel_joints = torch.cat([joints[:, :1], joints[:, 1:] - joints[:, parents[1:]]], 1)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=joints.dtype,
                          device=joints.device).expand(batch, n_joints, 1, 4)
    local = torch.cat([torch.cat([rot_mats, rel_joints[..., None]], -1), bottom], -2)
    # One batched product per depth of the tree (MANO: 3 below the root), each level
    # built from the one above it and concatenated at the end: the per-step cost of the
    # fit and refinement loops is mostly op overhead, and in-place writes into a joint
    # tensor cost a clone and an index_put (and their gradients) per level.
    level = local[:, :1]
    levels = [level]
    for members, parent_positions in plan:
        level = level[:, parent_positions] @ local[:, members]
        levels.append(level)
    world = torch.cat(levels, 1)[:, inverse]
    posed_joints = world[..., :3, 3]
    rot = world[..., :3, :3]
    # Remove the rest joint location so the transform applies to rest-pose points.
    t = posed_joints - (rot @ joints[..., None])[..., 0]
    rel = torch.cat([torch.cat([rot, t[..., None]], -1), bottom[:, :n_joints]], -2)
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
    n_v = v_template.shape[0]
    # Plain matrix products rather than einsums (fewer ops per call; same maths).
    v_shaped = v_template + (betas @ shapedirs.reshape(n_v * 3, -1).T).reshape(batch, n_v, 3)
    if rest_joints is not None:
        joints = rest_joints
    elif j_regressor is not None:
        joints = torch.matmul(j_regressor, v_shaped)
    else:
        raise ValueError("lbs needs j_regressor or rest_joints")
    rot_mats = axis_angle_to_matrix(full_pose.reshape(batch, -1, 3))
    eye = torch.eye(3, dtype=rot_mats.dtype, device=rot_mats.device)
    pose_feature = (rot_mats[:, 1:] - eye).reshape(batch, -1)
    v_posed = v_shaped + (pose_feature @ posedirs).reshape(batch, -1, 3)
    posed_joints, transforms = batch_rigid_transform(rot_mats, joints, parents)
    # Vertices along the last axis: one (B, 3, V) GEMM per column of the blended 3x4
    # transforms, then a 4-term sum over contiguous V-long rows. The obvious layout's
    # (B * V)-batched 3x4 products, and the gradient of their slices, took ~1.5x as long
    # (forward + backward, full hand, batch 48; same values bit for bit).
    top = transforms[..., :3, :]  # (B, J, 3, 4)
    w_t = weights.T  # (J, V)
    col = [top[..., k].transpose(1, 2) @ w_t for k in range(4)]  # 4 x (B, 3, V)
    v_t = v_posed.transpose(1, 2)  # (B, 3, V)
    vertices = (col[0] * v_t[:, 0:1] + col[1] * v_t[:, 1:2] + col[2] * v_t[:, 2:3]
                + col[3]).transpose(1, 2)
    return vertices, posed_joints, transforms
