"""HandModel: parameter conventions, shape space, PCA, gradients, batching, hashing, poses."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model.geometry.intersections import self_intersecting_faces
from model.hand import load_hand_model
from model.hand.model import HandModel, load_hand_arrays
from model.hand.poses import NAMED_POSES, clip_to_limits, named_pose, pose_from_components


@pytest.fixture(scope="module")
def hand():
    return load_hand_model(dtype=torch.float64)


def _random_params(batch: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "global_orient": 0.5 * torch.randn(batch, 3, generator=g, dtype=torch.float64),
        "hand_pose": 0.4 * torch.randn(batch, 45, generator=g, dtype=torch.float64),
        "betas": torch.randn(batch, 10, generator=g, dtype=torch.float64),
        "transl": 0.1 * torch.randn(batch, 3, generator=g, dtype=torch.float64),
    }


def test_zero_parameters_give_the_flat_template(hand):
    """All-zero parameters reproduce ``v_template`` to rounding (float64 1e-12 m, float32 1e-7 m)."""
    out = hand(hand_pose=torch.zeros(1, 45, dtype=torch.float64))
    assert (out.vertices[0] - hand.v_template).abs().max() <= 1e-12
    hand32 = load_hand_model()
    assert (hand32().vertices[0] - hand32.v_template).abs().max() <= 1e-7
    assert out.joints.shape == (1, 21, 3) and out.joints16.shape == (1, 16, 3)
    assert out.transforms.shape == (1, 16, 4, 4) and out.full_pose.shape == (1, 48)


def test_flat_hand_mean_false_applies_hands_mean(hand):
    mean_hand = load_hand_model(flat_hand_mean=False, dtype=torch.float64)
    out = mean_hand()
    assert torch.allclose(out.full_pose[0, 3:], mean_hand.hands_mean, atol=0)
    expected = hand(hand_pose=mean_hand.hands_mean[None]).vertices
    assert torch.allclose(out.vertices, expected, atol=1e-12)
    assert (out.vertices - hand.v_template).norm(dim=-1).max() > 0.01  # a curled grasp mean


def _length(out) -> float:
    return float((out.joints[0, 12] - out.joints[0, 0]).norm())  # wrist to middle tip


def test_first_shape_direction_spans_human_hand_lengths(hand):
    lengths = []
    for b0 in (-2.0, 0.0, 2.0):
        betas = torch.zeros(1, 10, dtype=torch.float64)
        betas[0, 0] = b0
        lengths.append(_length(hand(betas=betas)))
    assert 0.16 <= lengths[0] < lengths[1] < lengths[2] <= 0.21
    assert lengths[2] - lengths[0] >= 0.03  # measured 16.7 .. 20.7 cm


def test_pca_pose_matches_full_pose(hand):
    pca = load_hand_model(use_pca=True, ncomps=45, dtype=torch.float64)
    coeffs = torch.randn(3, 45, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    full = hand(hand_pose=coeffs @ hand.hands_components)
    assert torch.allclose(pca(hand_pose=coeffs).vertices, full.vertices, atol=1e-12)
    few = load_hand_model(use_pca=True, ncomps=6, dtype=torch.float64)
    out = few(hand_pose=coeffs[:, :6])
    expected = hand(hand_pose=coeffs[:, :6] @ hand.hands_components[:6]).vertices
    assert torch.allclose(out.vertices, expected, atol=1e-12)
    with pytest.raises(ValueError, match=r"\(3, 6\)"):
        few(hand_pose=coeffs)


def test_gradients_reach_every_parameter():
    hand32 = load_hand_model()
    params = {k: v.float().requires_grad_(True) for k, v in _random_params(2).items()}
    out = hand32(**params)
    (out.vertices.square().sum() + out.joints.square().sum()).backward()
    for name, tensor in params.items():
        assert tensor.grad is not None, name
        assert torch.isfinite(tensor.grad).all(), name
        assert tensor.grad.abs().sum() > 1e-6, name


def test_batch_equals_single_calls(hand):
    params = _random_params(4, seed=2)
    batch = hand(**params)
    for i in range(4):
        single = hand(**{k: v[i : i + 1] for k, v in params.items()})
        assert torch.allclose(batch.vertices[i], single.vertices[0], atol=1e-12)
        assert torch.allclose(batch.joints[i], single.joints[0], atol=1e-12)


def test_transl_shifts_every_output(hand):
    params = _random_params(1, seed=3)
    moved = hand(**params)
    still = hand(**{**params, "transl": torch.zeros(1, 3, dtype=torch.float64)})
    shift = params["transl"][0]
    assert torch.allclose(moved.vertices - still.vertices, shift.expand_as(moved.vertices), atol=1e-12)
    assert torch.allclose(moved.joints - still.joints, shift.expand_as(moved.joints), atol=1e-12)


def test_sha256_is_stable_and_content_addressed(hand):
    arrays, name = load_hand_arrays()
    assert HandModel(arrays, name).sha256 == hand.sha256 == load_hand_model().sha256
    assert len(hand.sha256) == 64
    changed = dict(arrays)
    changed["v_template"] = arrays["v_template"].copy()
    changed["v_template"][0, 0] += 1e-4
    assert HandModel(changed, name).sha256 != hand.sha256


# ----------------------------------------------------------------------------- named poses
def test_pose_from_components_uses_joint_axes(hand):
    comps = np.zeros((15, 3))
    comps[4] = [0.7, -0.1, 0.05]
    pose = pose_from_components(hand, comps)
    axes = hand.joint_axes.astype(np.float64)
    np.testing.assert_allclose(pose[12:15], 0.7 * axes[4, 0] - 0.1 * axes[4, 1] + 0.05 * axes[4, 2])
    assert np.count_nonzero(pose) == 3
    batched = pose_from_components(hand.joint_axes, np.stack([comps, 2 * comps]))
    np.testing.assert_allclose(batched[1], 2 * pose)


def test_clip_to_limits(hand):
    comps = np.full((15, 3), 5.0)
    clipped = clip_to_limits(comps, hand.joint_limits)
    np.testing.assert_allclose(clipped, hand.joint_limits[..., 1])
    np.testing.assert_allclose(clip_to_limits(-comps, hand.joint_limits), hand.joint_limits[..., 0])


@pytest.mark.parametrize("name", sorted(NAMED_POSES))
def test_named_poses_are_within_limits_and_free_of_self_intersection(hand, name):
    comps = NAMED_POSES[name]
    assert comps.shape == (15, 3)
    np.testing.assert_allclose(clip_to_limits(comps, hand.joint_limits), comps, atol=1e-6)
    out = hand(hand_pose=torch.as_tensor(named_pose(name, hand))[None])
    assert len(self_intersecting_faces(out.vertices[0].numpy(), hand.faces)) == 0


def _tip_distance(hand, name: str, a: int, b: int) -> float:
    joints = hand(hand_pose=torch.as_tensor(named_pose(name, hand))[None]).joints[0]
    return float((joints[a] - joints[b]).norm())


def test_pinch_brings_thumb_and_index_tips_together(hand):
    assert _tip_distance(hand, "pinch", 4, 8) < 0.015  # measured 1.10 cm
    assert _tip_distance(hand, "flat", 4, 8) > 0.08


def test_tripod_brings_thumb_index_and_middle_together(hand):
    assert _tip_distance(hand, "tripod", 4, 8) < 0.015  # measured 1.30 cm
    assert _tip_distance(hand, "tripod", 4, 12) < 0.018  # measured 1.60 cm


def test_fist_curls_every_fingertip_towards_the_palm(hand):
    joints = hand(hand_pose=torch.as_tensor(named_pose("fist", hand))[None]).joints[0].numpy()
    flat = hand().joints[0].numpy()
    for tip in (8, 12, 16, 20):
        assert joints[tip, 0] < flat[tip, 0] - 0.07  # tips pulled back along the hand by > 7 cm


def test_unknown_pose_and_missing_axes_are_clear_errors():
    with pytest.raises(KeyError, match="unknown pose"):
        named_pose("wave", np.zeros((15, 3, 3)))
    with pytest.raises(ValueError, match="no joint_axes"):
        pose_from_components(None, np.zeros((15, 3)))


def test_cli_renders_every_view(tmp_path):
    pytest.importorskip("pybullet")
    from PIL import Image
    from typer.testing import CliRunner

    from training.cli import app

    result = CliRunner().invoke(app, ["hand", "render", "--out", str(tmp_path), "--size", "64"])
    assert result.exit_code == 0, result.output
    names = sorted(p.name for p in tmp_path.glob("hand_*.png"))
    assert len(names) == 7 and "hand_overview.png" in names
    overview = np.asarray(Image.open(tmp_path / "hand_overview.png"))
    assert overview.shape == (128, 192, 3)
    skin = (overview != 255).any(axis=-1).mean()
    assert 0.05 < skin < 0.6  # the hand covers part of each view, on white
