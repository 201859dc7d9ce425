"""Hand fit round trip and refinement against a box."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from model.geometry.sampling import sample_surface
from model.geometry.sdf import SDFGrid
from model.hand import load_hand_model
from model.pipeline.energy import HandParameters
from model.pipeline.evaluation import grasp_metrics
from model.pipeline.fitting import FitConfig, PartTargets, fit_hand, kabsch, keypoint_frames
from model.pipeline.refine import orient_normals, push_out, refine_hands, snap_to_contact

torch.set_num_threads(1)


def test_kabsch_recovers_a_rotation() -> None:
    gen = torch.Generator().manual_seed(0)
    src = torch.randn(2, 6, 3, generator=gen)
    rot = torch.linalg.qr(torch.randn(2, 3, 3, generator=gen)).Q
    rot = rot * torch.sign(torch.linalg.det(rot))[:, None, None]
    dst = src @ rot.transpose(1, 2) + torch.tensor([0.1, -0.2, 0.3])
    r, t = kabsch(src, dst, torch.ones(2, 6))
    assert torch.allclose(r, rot, atol=1e-4)
    assert torch.allclose(t, torch.tensor([0.1, -0.2, 0.3]).expand(2, 3), atol=1e-4)


def _known_hands(hand, seed: int, g: int = 3):  # type: ignore[no-untyped-def]
    """``g`` random moderate hands and 1,000 part-labelled surface points of each."""
    gen = torch.Generator().manual_seed(seed)
    coeffs = torch.randn(g, 45, generator=gen) * 0.5 / (1 + torch.arange(45) / 4)
    pose = hand.hands_mean[None] + coeffs @ hand.hands_components
    orient = torch.randn(g, 3, generator=gen)
    betas = 0.5 * torch.randn(g, 10, generator=gen)
    transl = 0.05 * torch.randn(g, 3, generator=gen)
    with torch.no_grad():
        truth = hand(orient, pose, betas, transl)
    points, parts = [], []
    for k in range(g):
        p, _, faces = sample_surface(truth.vertices[k].numpy(), hand.faces, 1000, seed=k)
        points.append(p)
        parts.append(hand.face_parts[faces])
    return truth, orient, points, parts


def test_per_part_matches_equal_one_padded_distance_matrix() -> None:
    """The fit's nearest-neighbour matches, one matrix per part, are those of the padded
    (B, 6, N, V) matrix they replaced, padding entries included."""
    hand = load_hand_model()
    rng = np.random.default_rng(3)
    # Two grasps with very uneven parts (one part empty in the second grasp).
    counts = [[120, 9, 30, 4, 15, 2], [40, 0, 22, 60, 5, 11]]
    points, parts = [], []
    for grasp in counts:
        parts.append(np.repeat(np.arange(6), grasp))
        points.append(rng.normal(scale=0.05, size=(sum(grasp), 3)))
    targets = PartTargets(points, parts, np.asarray(hand.vertex_parts), max_part_vertices=50)
    vidx, _, pts, _ = targets.packed()
    vertices = torch.randn(2, hand.num_vertices, 3) * 0.05
    model_pts = vertices[:, vidx.reshape(-1)].reshape(2, 6, -1, 3)
    dist = torch.cdist(pts, model_pts)
    to_model, to_target = targets._match(pts, model_pts)
    expected_model = dist.min(dim=3).indices
    expected_target = dist.min(dim=2).indices
    # Compare the matched points (ties between repeated entries may pick either index).
    gather = torch.gather
    assert torch.equal(gather(model_pts, 2, to_model[..., None].expand(-1, -1, -1, 3)),
                       gather(model_pts, 2, expected_model[..., None].expand(-1, -1, -1, 3)))
    assert torch.equal(gather(pts, 2, to_target[..., None].expand(-1, -1, -1, 3)),
                       gather(pts, 2, expected_target[..., None].expand(-1, -1, -1, 3)))


def test_fit_round_trip_joint_error_below_3mm() -> None:
    """Surface points of known moderate poses (true part labels) fit back to <= 0.3 cm."""
    hand = load_hand_model()
    g = 3
    truth, _, points, parts = _known_hands(hand, seed=0, g=g)
    fit = fit_hand(hand, points, parts, FitConfig(), seed=0)
    error_cm = (fit.joints - truth.joints).norm(dim=-1).mean(-1) * 100
    assert float(error_cm.max()) <= 0.3, error_cm
    assert fit.vertices.shape == (g, hand.num_vertices, 3)
    assert float(fit.fit_error_m.max()) < 0.004


def test_fit_from_known_wrist_frames_with_the_generators_frame_settings() -> None:
    """Starting at a (slightly wrong) wrist frame, one init, fewer steps: still <= 0.3 cm."""
    from model.geometry.transforms import axis_angle_to_matrix
    from model.pipeline.generator import GeneratorConfig

    hand = load_hand_model()
    truth, orient, points, parts = _known_hands(hand, seed=1)
    tilt = axis_angle_to_matrix(torch.tensor([0.1, -0.05, 0.08]))  # ~8 degrees off
    frames = [((tilt @ axis_angle_to_matrix(orient[k])).numpy(),
               truth.joints16[k, 0].numpy() + 0.005) for k in range(len(points))]
    fit = fit_hand(hand, points, parts, GeneratorConfig().frame_fit, seed=0, frames=frames)
    error_cm = (fit.joints - truth.joints).norm(dim=-1).mean(-1) * 100
    assert float(error_cm.max()) <= 0.3, error_cm


def test_fit_starts_from_a_given_finger_pose() -> None:
    """``init_pose`` is where the fit starts: with no steps the fit keeps that pose; with
    few steps, starting from the true pose beats the mean pose; bad shapes are refused."""
    from model.geometry.transforms import axis_angle_to_matrix

    hand = load_hand_model()
    truth, orient, points, parts = _known_hands(hand, seed=3, g=2)
    frames = [(axis_angle_to_matrix(orient[k]).numpy(), truth.joints16[k, 0].numpy())
              for k in range(2)]
    none = FitConfig(num_inits=1, rigid_steps=0, full_steps=0)
    pose = _known_pose(hand, seed=3, g=2)
    start = fit_hand(hand, points, parts, none, seed=0, frames=frames, init_pose=pose.numpy())
    assert torch.allclose(start.params.hand_pose, pose, atol=1e-6)
    short = FitConfig(num_inits=1, rigid_steps=5, full_steps=15)
    from_truth = fit_hand(hand, points, parts, short, seed=0, frames=frames,
                          init_pose=pose.numpy())
    from_mean = fit_hand(hand, points, parts, short, seed=0, frames=frames)
    err = [float((f.joints - truth.joints).norm(dim=-1).mean()) for f in (from_truth, from_mean)]
    assert err[0] < err[1], err
    with pytest.raises(ValueError, match="init_pose"):
        fit_hand(hand, points, parts, none, frames=frames, init_pose=np.zeros((2, 44)))


def _known_pose(hand, seed: int, g: int) -> torch.Tensor:  # type: ignore[no-untyped-def]
    """The finger poses :func:`_known_hands` draws for ``seed`` (same generator order)."""
    gen = torch.Generator().manual_seed(seed)
    coeffs = torch.randn(g, 45, generator=gen) * 0.5 / (1 + torch.arange(45) / 4)
    return (hand.hands_mean[None] + coeffs @ hand.hands_components).float()


def test_keypoint_frames_recover_a_rest_hands_pose() -> None:
    """The rest hand's joints, rotated and moved, give back that rotation and wrist."""
    from model.geometry.transforms import axis_angle_to_matrix

    hand = load_hand_model()
    orient = torch.tensor([[0.7, -1.2, 0.4]])
    with torch.no_grad():
        moved = hand(orient, hand.hands_mean[None], transl=torch.tensor([[0.02, -0.03, 0.4]]))
    (rot, wrist), = keypoint_frames(hand, moved.joints)
    assert np.allclose(rot, axis_angle_to_matrix(orient[0]).numpy(), atol=1e-4)
    assert np.allclose(wrist, moved.joints16[0, 0].numpy(), atol=1e-5)


def test_fit_with_keypoints_corrects_a_wrong_part_labelled_target() -> None:
    """Surface points whose part labels are scrambled mislead the Chamfer fit; the true
    keypoints bring the joints back to within 2 cm (the image network's joint head, in reconstruction)."""
    hand = load_hand_model()
    truth, _, points, parts = _known_hands(hand, seed=2, g=2)
    rng = np.random.default_rng(0)
    scrambled = [rng.integers(0, 6, len(lab)) for lab in parts]
    cfg = FitConfig(num_inits=2, rigid_steps=20, full_steps=80, num_points=600)
    plain = fit_hand(hand, points, scrambled, cfg, seed=0)
    guided = fit_hand(hand, points, scrambled, cfg, seed=0, keypoints=truth.joints.numpy())
    plain_cm = (plain.joints - truth.joints).norm(dim=-1).mean(-1) * 100
    guided_cm = (guided.joints - truth.joints).norm(dim=-1).mean(-1) * 100
    assert float(guided_cm.max()) < 2.0 < 4.0 < float(plain_cm.min()), (plain_cm, guided_cm)


def test_fit_refuses_keypoints_of_the_wrong_shape() -> None:
    hand = load_hand_model()
    _, _, points, parts = _known_hands(hand, seed=0, g=2)
    with pytest.raises(ValueError, match="keypoints"):
        fit_hand(hand, points, parts, FitConfig(num_inits=1, rigid_steps=1, full_steps=1),
                 keypoints=np.zeros((2, 20, 3)))


def _hand_in_box(depth_m: float):
    """Mean-pose hand, palm down, its lowest point ``depth_m`` below a box's top face."""
    hand = load_hand_model()
    pose = hand.hands_mean[None].clone()
    orient = torch.tensor([[np.pi / 2, 0.0, 0.0]])  # palm (rest -y) facing -z
    with torch.no_grad():
        v = hand(orient, pose).vertices[0].numpy()
    box = trimesh.creation.box(extents=(0.3, 0.3, 0.1))
    transl = torch.tensor([[-v[:, 0].mean(), -v[:, 1].mean(), 0.05 - v[:, 2].min() - depth_m]])
    params = HandParameters(orient, pose, torch.zeros(1, 10), transl.float())
    grid = SDFGrid.from_mesh(np.asarray(box.vertices), np.asarray(box.faces), resolution=48)
    return hand, params, box, grid


def test_push_out_moves_a_sunk_hand_out_along_the_normal() -> None:
    hand, params, _, grid = _hand_in_box(0.03)
    with torch.no_grad():
        v = hand(params.global_orient, params.hand_pose, params.betas, params.transl).vertices
    shift = push_out(v, grid, iters=3, margin_m=0.001)
    assert shift.shape == (1, 3)
    assert float(shift[0, 2]) > 0.025  # up, out of the top face
    assert float(shift[0, :2].abs().max()) < 0.005
    with torch.no_grad():
        assert float(grid(v + shift[:, None]).min()) > -0.003
    # a hand outside the object is left where it is
    assert torch.equal(push_out(v + torch.tensor([0.0, 0.0, 0.1]), grid), torch.zeros(1, 3))


def test_refinement_undoes_a_hand_sunk_3_cm() -> None:
    """The measured failure of the fitted GF hands: centimetres inside the object."""
    from model.pipeline.refine import RefineConfig

    hand, params, box, grid = _hand_in_box(0.03)
    refined, _ = refine_hands(hand, params, grid)
    with torch.no_grad():
        after_v = hand(refined.global_orient, refined.hand_pose, refined.betas,
                       refined.transl).vertices[0].numpy()
    after = grasp_metrics(after_v, hand.faces, hand.vertex_parts, box.vertices, box.faces)
    grip_cm = RefineConfig().grip_depth_m * 100  # the default grip presses 2 mm in
    assert after.penetration_depth_cm < 0.2 + grip_cm, after
    assert after.in_contact


def test_refinement_removes_penetration_and_keeps_contact() -> None:
    """A hand pressed 5 mm into a box: refinement without grip leaves < 1 mm depth and
    stays in contact."""
    from model.pipeline.refine import RefineConfig

    hand, params, box, grid = _hand_in_box(0.005)
    with torch.no_grad():
        before_v = hand(params.global_orient, params.hand_pose, params.betas,
                        params.transl).vertices[0].numpy()
    refined, _ = refine_hands(hand, params, grid, RefineConfig(grip_depth_m=0.0))
    with torch.no_grad():
        after_v = hand(refined.global_orient, refined.hand_pose, refined.betas,
                       refined.transl).vertices[0].numpy()
    before = grasp_metrics(before_v, hand.faces, hand.vertex_parts, box.vertices, box.faces)
    after = grasp_metrics(after_v, hand.faces, hand.vertex_parts, box.vertices, box.faces)
    assert before.penetration_depth_cm > 0.45
    assert after.penetration_depth_cm < 0.1, after
    assert after.intersection_volume_cm3 < before.intersection_volume_cm3
    assert after.in_contact


def test_snap_to_contact_closes_a_small_gap_only() -> None:
    cloud = np.stack(np.meshgrid(np.linspace(-0.05, 0.05, 21), np.linspace(-0.05, 0.05, 21),
                                 [0.0], indexing="ij"), -1).reshape(-1, 3)  # a plane, z = 0
    hand = torch.tensor([[[0.0, 0.0, 0.012], [0.01, 0.0, 0.02]],    # 12 mm above: snapped
                         [[0.0, 0.0, 0.0005], [0.0, 0.0, 0.01]],    # touching: stays
                         [[0.0, 0.0, 0.08], [0.0, 0.0, 0.09]]])     # 8 cm off: stays
    shift = snap_to_contact(hand, cloud, max_gap_m=0.03, target_m=0.001)
    assert torch.allclose(shift[0], torch.tensor([0.0, 0.0, -0.011]), atol=1e-6)
    assert torch.equal(shift[1:], torch.zeros(2, 3))


def test_orient_normals_by_visibility_on_a_thin_bowl() -> None:
    """Inner and outer faces of a 4 mm wall: the centroid rule gets the inner face wrong."""
    outer = trimesh.creation.icosphere(subdivisions=4, radius=0.08)
    inner = trimesh.creation.icosphere(subdivisions=4, radius=0.076)
    pts_o = np.asarray(outer.vertices)[np.asarray(outer.vertices)[:, 2] < 0]
    pts_i = np.asarray(inner.vertices)[np.asarray(inner.vertices)[:, 2] < 0]
    pts = np.concatenate([pts_o, pts_i])  # a hemispherical shell, open at the top
    true = np.concatenate([pts_o / 0.08, -pts_i / 0.076])  # outward of the solid shell
    flipped = true * np.where(np.arange(len(pts)) % 2, 1.0, -1.0)[:, None]
    oriented = orient_normals(pts, flipped)
    agree = np.mean(np.sum(oriented * true, axis=1) > 0)
    assert agree > 0.9, agree
    centroid_rule = np.mean(np.sum(np.where(np.sum(flipped * pts, 1, keepdims=True) < 0,
                                            -flipped, flipped) * true, axis=1) > 0)
    assert centroid_rule < 0.6  # what the cloud SDF used before (inner face all wrong)


def test_orient_normals_asks_the_field_only_where_visibility_cannot_tell() -> None:
    """The field's sign counts only where the free lengths left a point undecided (here a
    flat patch beside a bowl, free on both sides): it is queried at those points alone
    (both offsets), and it orients the patch."""
    from model.pipeline.refine import free_lengths

    outer = trimesh.creation.icosphere(subdivisions=4, radius=0.08)
    inner = trimesh.creation.icosphere(subdivisions=4, radius=0.076)
    pts_o = np.asarray(outer.vertices)[np.asarray(outer.vertices)[:, 2] < 0]
    pts_i = np.asarray(inner.vertices)[np.asarray(inner.vertices)[:, 2] < 0]
    grid = np.linspace(-0.02, 0.02, 9)
    patch = np.stack(np.meshgrid(grid + 0.3, grid, [0.15], indexing="ij"), -1).reshape(-1, 3)
    pts = np.concatenate([pts_o, pts_i, patch])
    true = np.concatenate([pts_o / 0.08, -pts_i / 0.076, np.tile([0.0, 0.0, 1.0],
                                                                  (len(patch), 1))])
    flipped = true * np.where(np.arange(len(pts)) % 2, 1.0, -1.0)[:, None]
    asked: list[int] = []

    def field(x: np.ndarray) -> np.ndarray:  # rises along +z: the patch faces up
        asked.append(len(x))
        return x[:, 2] - 0.15

    oriented = orient_normals(pts, flipped, field)
    from scipy.spatial import cKDTree

    spacing = float(np.median(cKDTree(pts).query(pts, k=2)[0][:, 1]))
    plus, minus = free_lengths(pts, flipped, 1.5 * spacing)
    undecided = int(np.sum(~((plus > 2 * minus) | (minus > 2 * plus))))
    assert len(patch) <= undecided < len(pts) // 2 and asked == [2 * undecided]
    agree = np.sum(oriented * true, axis=1) > 0
    assert agree[-len(patch):].all() and agree.mean() > 0.9, agree.mean()


def test_refinement_squeeze_option_flexes_fingers_near_the_surface() -> None:
    """``squeeze_rounds`` (off by default) flexes the fingers the snap left near the box."""
    from model.pipeline.refine import RefineConfig

    hand, params, _, grid = _hand_in_box(0.0)
    plain, _ = refine_hands(hand, params, grid, RefineConfig(steps=5))
    squeezed, _ = refine_hands(hand, params, grid, RefineConfig(steps=5, squeeze_rounds=8))
    moved = (squeezed.hand_pose - plain.hand_pose).abs().max()
    assert float(moved) > 0.01  # some finger flexed
    assert torch.equal(squeezed.transl, plain.transl)  # the squeeze moves only the fingers


def test_refinement_grip_depth_presses_the_pads_in() -> None:
    """``grip_depth_m``: the pads end that much inside (the hand grips in the physics
    test), where the default leaves them at the surface; the back of the hand stays out."""
    from model.pipeline.refine import RefineConfig, contact_zones

    hand, params, box, grid = _hand_in_box(0.0)
    pads = torch.cat(contact_zones(hand))
    depths = {}
    for grip in (0.0, 0.003):
        refined, _ = refine_hands(hand, params, grid, RefineConfig(grip_depth_m=grip))
        with torch.no_grad():
            v = hand(refined.global_orient, refined.hand_pose, refined.betas,
                     refined.transl).vertices
            sdf = grid(v)[0]
        depths[grip] = (float(-sdf[pads].min()), float(-sdf.min()))
    assert depths[0.003][0] > depths[0.0][0] + 0.001  # pads pressed in by > 1 mm more
    assert depths[0.003][1] < 0.006  # nothing far deeper than the grip
