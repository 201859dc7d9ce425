"""Hand-frame grasping fields: frame layout, frame prior sampling, fast path, dataset frames."""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from model.geometry.frames import GF_SCALE
from model.nets.decoder import HandFrameHead, frame_vector, to_hand_frame
from model.nets.gf_vae import GraspingFieldVAE
from model.pipeline.field import LatentField

SMALL = {
    "object_dim": 16,
    "hand_latent_dim": 16,
    "encoder": {"hidden_dim": 16, "num_blocks": 2, "log_std_offset": -3.0},
    "decoder": {"width": 32, "num_layers": 4, "skip_layer": 2, "skip_width": 96,
                "fourier_bands": 2, "hand_frame": True},
    "frame_prior": {"latent_dim": 4, "hidden": 16},
}


def _frames(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    rot = torch.tensor(Rotation.random(n, random_state=seed).as_matrix(), dtype=torch.float32)
    return rot, torch.randn(n, 3, generator=torch.Generator().manual_seed(seed)) * 0.3


def test_frame_vector_round_trip_and_local_coordinates() -> None:
    rot, wrist = _frames(5, 0)
    latent = torch.cat([torch.randn(5, 7), frame_vector(rot, wrist), torch.randn(5, 4)], dim=1)
    r2, w2 = HandFrameHead(offset=7)(latent)
    assert torch.allclose(r2, rot, atol=1e-6) and torch.allclose(w2, wrist)
    local = torch.randn(5, 10, 3)
    world = local @ rot.transpose(1, 2) + wrist[:, None, :]
    assert torch.allclose(to_hand_frame(world, rot, wrist), local, atol=1e-5)


def test_hand_frame_vae_latent_layout_and_seeded_prior() -> None:
    torch.manual_seed(0)
    net = GraspingFieldVAE.from_config(SMALL).eval()
    assert net.latent_dim == 16 + 9 + 16
    obj = torch.randn(2, 64, 3) * 0.2
    code = net.encode_object(obj)
    a = net.sample_latent(code, 3, seed=4)
    assert a.shape == (6, 41)
    assert torch.equal(a, net.sample_latent(code, 3, seed=4))
    assert not torch.equal(a, net.sample_latent(code, 3, seed=5))
    # the frame slot holds a proper rotation (orthonormal columns)
    r, _ = net.decoder.hand_frame(a)
    eye = torch.eye(3).expand(6, 3, 3)
    assert torch.allclose(r.transpose(1, 2) @ r, eye, atol=1e-5)
    # the object code is the last block, unchanged
    assert torch.equal(a[:, -16:], code.repeat_interleave(3, dim=0))


def test_hand_frame_training_pass_and_posterior_latent() -> None:
    torch.manual_seed(0)
    net = GraspingFieldVAE.from_config(SMALL)
    rot, wrist = _frames(2, 1)
    obj, hand, q = torch.randn(2, 64, 3), torch.randn(2, 64, 3), torch.randn(2, 50, 3)
    out = net(obj, hand, q, frame=(rot, wrist))
    assert out["hand_sdf"].shape == (2, 50) and out["frame_rotation"].shape == (2, 3, 3)
    assert out["frame_mu"].shape == (2, 4)
    lat = net.posterior_latent(obj, hand, (rot, wrist))
    r2, w2 = net.decoder.hand_frame(lat)
    assert torch.allclose(r2, rot, atol=1e-5) and torch.allclose(w2, wrist, atol=1e-6)
    # the hand encoder reads the hand in its own frame: moving hand and frame together
    # leaves the posterior unchanged
    extra = torch.tensor(Rotation.from_euler("z", 0.7).as_matrix(), dtype=torch.float32)
    hand2 = hand @ extra.T + 0.1
    frame2 = (extra @ rot, wrist @ extra.T + 0.1)
    mu1, _ = net.encode(obj, hand, (rot, wrist))
    mu2, _ = net.encode(obj, hand2, frame2)
    assert torch.allclose(mu1, mu2, atol=1e-4)


def test_fast_field_path_matches_decoder_for_hand_frame_fields() -> None:
    for branches, part_hidden, joints in ((1, 0, False), (2, 0, False), (1, 24, False),
                                          (1, 24, True), (2, 0, True)):
        cfg = {**SMALL, "decoder": {**SMALL["decoder"], "branches": branches,
                                    "part_hidden": part_hidden, "part_joints": joints}}
        torch.manual_seed(branches + part_hidden)
        net = GraspingFieldVAE.from_config(cfg).eval()
        latent = net.sample_latent(net.encode_object(torch.randn(1, 64, 3)), 1, seed=0)[0]
        pts = np.random.default_rng(0).normal(size=(300, 3)).astype(np.float32) * 0.3
        fast = LatentField(net, latent, bf16=False, fast=True).evaluate(pts)
        slow = LatentField(net, latent, bf16=False, fast=False).evaluate(pts)
        np.testing.assert_allclose(fast.hand_sdf, slow.hand_sdf, atol=1e-6)
        np.testing.assert_allclose(fast.object_sdf, slow.object_sdf, atol=1e-6)
        np.testing.assert_allclose(fast.part_logits, slow.part_logits, atol=1e-5)



def _small_branch(branches: int, part_hidden: int, joints: bool, seed: int
                  ) -> tuple[GraspingFieldVAE, torch.Tensor, torch.nn.Module, torch.Tensor,
                             torch.Tensor]:
    """A small untrained GF-VAE (seeded), one latent (D,), its hand branch, the latent as
    (1, D) and 2,000 random point features for that branch."""
    cfg = {**SMALL, "decoder": {**SMALL["decoder"], "branches": branches,
                                "part_hidden": part_hidden, "part_joints": joints}}
    torch.manual_seed(seed)
    net = GraspingFieldVAE.from_config(cfg).eval()
    latent = net.sample_latent(net.encode_object(torch.randn(1, 64, 3)), 1, seed=0)[0]
    branch = net.decoder.branch if branches == 1 else net.decoder.hand
    feats = torch.randn(2000, 3 * branch.point_sets,
                        generator=torch.Generator().manual_seed(3)) * 0.3
    return net, latent, branch, latent.detach().reshape(1, -1), feats

def test_fused_bf16_path_is_as_close_to_fp32_as_autocast() -> None:
    """The fused path (oneDNN linear + ReLU, bf16 first layer with hi/lo coordinates) stays
    as close to the fp32 evaluator as autocast does (both branch layouts; linear, MLP and
    skeleton-aware part heads)."""
    from model.pipeline.field import _BranchEvaluator, _fused_linear_relu_ok

    if not _fused_linear_relu_ok():  # this torch build has no fused linear: nothing to compare
        return
    for branches, part_hidden, joints in ((1, 0, False), (2, 0, False), (1, 24, False),
                                          (1, 24, True), (2, 0, True)):
        _, _, branch, z, feats = _small_branch(branches, part_hidden, joints,
                                               branches + part_hidden)
        fused = _BranchEvaluator(branch, z, bf16=True)
        auto = _BranchEvaluator(branch, z, bf16=True)
        auto.fused = False
        fp32 = _BranchEvaluator(branch, z, bf16=False)
        assert fused.fused and not fp32.fused
        with torch.no_grad():
            (s1, p1), (s2, _), (s0, p0) = fused(feats), auto(feats), fp32(feats)
        err_fused = float((s1 - s0).abs().max())
        err_auto = float((s2 - s0).abs().max())
        assert err_fused <= 2.0 * err_auto + 1e-5, (err_fused, err_auto)
        assert err_fused <= 5e-3 * branch.sdf_scale
        assert float((p1.argmax(1) == p0.argmax(1)).float().mean()) >= 0.97
        with torch.no_grad():  # the evaluator's parts are the module's
            _, p_mod = branch(feats[None], z)
            s_np, p_np = fused(feats, parts=False)
        np.testing.assert_allclose(p0, p_mod[0], atol=1e-4)
        torch.testing.assert_close(s_np, s1)  # the SDFs do not depend on the part head
        assert p_np is None or not joints


def test_int8_evaluator_stays_close_to_fp32_and_repacks_after_training() -> None:
    """The int8 path (hidden layers as dynamic int8 matmuls) stays within a small SDF
    tolerance of fp32 for both branch layouts and part heads; a weight changed in place is
    seen (the packed weights are keyed by the parameters' versions); LatentField without
    ``int8`` is the fp32 evaluator bit for bit."""
    from model.pipeline.field import _BranchEvaluator, int8_available

    if not int8_available():  # this torch build has no int8 linear: nothing to compare
        return
    for branches, part_hidden, joints in ((1, 0, False), (2, 0, False), (1, 24, True)):
        net, latent, branch, z, feats = _small_branch(branches, part_hidden, joints,
                                                      10 + branches + part_hidden)
        q8 = _BranchEvaluator(branch, z, bf16=False, int8=True)
        fp32 = _BranchEvaluator(branch, z, bf16=False)
        assert q8.int8 is not None and fp32.int8 is None
        with torch.no_grad():
            (s1, p1), (s0, p0) = q8(feats), fp32(feats)
        assert not torch.equal(s1, s0)  # it did run in int8
        assert float((s1 - s0).abs().max()) <= 2e-2 * branch.sdf_scale
        assert float((p1.argmax(1) == p0.argmax(1)).float().mean()) >= 0.95
        # bf16 wins over int8 (int8 is the fp32 path's option)
        assert _BranchEvaluator(branch, z, bf16=True, int8=True).int8 is None
        # Training changes the weights in place: the next evaluator packs them again.
        with torch.no_grad():
            for layer in branch.layers[1:]:
                for param in layer.parameters():
                    param.mul_(1.5)
            changed = _BranchEvaluator(branch, z, bf16=False, int8=True)(feats)[0]
            fresh = _BranchEvaluator(branch, z, bf16=False)(feats)[0]
        assert float((changed - fresh).abs().max()) <= 2e-2 * branch.sdf_scale
        assert float((changed - s1).abs().max()) > 10 * float((changed - fresh).abs().max())
    pts = np.random.default_rng(0).uniform(-0.4, 0.4, (300, 3)).astype(np.float32)
    a = LatentField(net, latent, bf16=False).evaluate(pts).hand_sdf
    b = LatentField(net, latent, bf16=False, int8=False, fast=True).evaluate(pts).hand_sdf
    np.testing.assert_array_equal(a, b)


def test_hand_frame_bounds_place_the_local_hand_box() -> None:
    from model.geometry.frames import GF_SCALE
    from model.pipeline.field import HAND_BOX_LOCAL_M, hand_frame_bounds

    torch.manual_seed(0)
    net = GraspingFieldVAE.from_config(SMALL).eval()
    rot = torch.eye(3)[None]
    wrist = torch.tensor([[0.1, -0.2, 0.05]])
    latent = torch.cat([torch.zeros(1, 16), frame_vector(rot, wrist), torch.zeros(1, 16)], dim=1)
    outer = (np.full(3, -1.0), np.full(3, 1.0))
    lo, hi = hand_frame_bounds(net, latent[0], outer)
    np.testing.assert_allclose(lo, np.array(HAND_BOX_LOCAL_M[0]) * GF_SCALE + wrist[0].numpy(),
                               atol=1e-6)
    np.testing.assert_allclose(hi, np.array(HAND_BOX_LOCAL_M[1]) * GF_SCALE + wrist[0].numpy(),
                               atol=1e-6)
    # clipped to the outer box; a box that misses it falls back to the outer box
    small = (np.full(3, -0.1), np.full(3, 0.1))
    lo2, hi2 = hand_frame_bounds(net, latent[0], small)
    assert np.all(lo2 >= -0.1) and np.all(hi2 <= 0.1)
    far = torch.cat([torch.zeros(1, 16), frame_vector(rot, wrist + 5.0), torch.zeros(1, 16)], 1)
    assert hand_frame_bounds(net, far[0], small) == small


def test_latent_field_reads_outside_the_hand_box_as_outside() -> None:
    from model.geometry.frames import GF_SCALE
    from model.pipeline.field import HAND_BOX_LOCAL_M, HAND_BOX_SDF

    torch.manual_seed(0)
    net = GraspingFieldVAE.from_config(SMALL).eval()
    rot, wrist = torch.eye(3)[None], torch.zeros(1, 3)
    latent = torch.cat([torch.zeros(1, 16), frame_vector(rot, wrist), torch.zeros(1, 16)], 1)[0]
    hi = np.array(HAND_BOX_LOCAL_M[1]) * GF_SCALE
    pts = np.array([[0.0, 0.0, 0.0], hi + 0.05, -hi - 0.4], dtype=np.float32)
    for fast in (True, False):
        out = LatentField(net, latent, bf16=False, fast=fast).evaluate(pts)
        with torch.no_grad():
            raw = net.decode(torch.from_numpy(pts)[None], latent[None])["hand_sdf"][0]
        assert np.isclose(out.hand_sdf[0], float(raw[0]), atol=1e-6)
        assert np.all(out.hand_sdf[1:] >= HAND_BOX_SDF - 1e-7)


def test_generator_rejects_frames_away_from_the_object() -> None:
    """draw_latent keeps the first prior draw whose palm is near the cloud, deterministically."""
    from model.geometry.frames import GF_SCALE
    from model.pipeline.generator import Generator, GeneratorConfig

    torch.manual_seed(0)
    net = GraspingFieldVAE.from_config(SMALL).eval()
    cloud = np.random.default_rng(0).normal(size=(500, 3)) * 0.03
    gen = Generator(net, {}, config=GeneratorConfig(frame_tries=6, palm_reach_m=0.5))
    code = net.encode_object(torch.as_tensor(cloud * GF_SCALE, dtype=torch.float32)[None])
    with torch.no_grad():
        first = gen.draw_latent(code, cloud, seed=3)
        assert torch.equal(first, net.sample_latent(code, 1, 3))  # reach 0.5 m: first draw
        gen.config.palm_reach_m = 0.0  # nothing qualifies: the closest of the 6 draws
        picked = gen.draw_latent(code, cloud, seed=3)
        assert torch.equal(picked, gen.draw_latent(code, cloud, seed=3))
        draws = [net.sample_latent(code, 1, 3 + 1_000_003 * t) for t in range(6)]
        palm = gen._palm_local_gf()

        def dist(lat: torch.Tensor) -> float:
            r, w = net.decoder.hand_frame(lat)
            p = (r[0] @ palm + w[0]).numpy() / GF_SCALE
            return float(np.min(np.linalg.norm(cloud - p, axis=1)))

        assert dist(picked) == min(dist(d) for d in draws)


def test_bone_distances_match_a_brute_force_segment_distance() -> None:
    from model.nets.decoder import BONES, bone_distances

    g = torch.Generator().manual_seed(0)
    joints = torch.randn(2, 21, 3, generator=g)
    pts = torch.randn(2, 50, 3, generator=g)
    d = bone_distances(pts, joints)
    assert d.shape == (2, 50, 20)
    t = torch.linspace(0, 1, 2001)
    for k, (i, j) in enumerate(BONES):
        seg = joints[:, i, None] + t[None, :, None] * (joints[:, j] - joints[:, i])[:, None]
        brute = torch.cdist(pts, seg).min(dim=2).values
        torch.testing.assert_close(d[..., k], brute, atol=2e-3, rtol=0)


def test_latent_hand_joints_are_the_joint_head_moved_out_of_the_wrist_frame() -> None:
    """``latent_hand_joints`` gives the joint head's keypoints in the GF frame: moved back
    into the latent's wrist frame they are the decoder's ``hand_joints`` output (the frame
    the training loss compares them in); fields without a joint head give None, and the
    Generator hands them to the fit (``_Decoded.joints``, metres) unless told not to."""
    from model.pipeline.field import latent_hand_frame, latent_hand_joints, meshing_bounds
    from model.pipeline.generator import Generator, GeneratorConfig

    for branches, joints in ((1, False), (1, True), (2, True)):
        cfg = {**SMALL, "decoder": {**SMALL["decoder"], "branches": branches,
                                    "part_hidden": 24, "part_joints": joints}}
        torch.manual_seed(branches)
        net = GraspingFieldVAE.from_config(cfg).eval()
        with torch.no_grad():
            latent = net.sample_latent(net.encode_object(torch.randn(1, 64, 3)), 1, seed=0)[0]
        kp = latent_hand_joints(net, latent)
        if not joints:
            assert kp is None
            continue
        assert kp is not None and kp.shape == (21, 3)
        rot, wrist = latent_hand_frame(net, latent)
        with torch.no_grad():
            head = net.decode(torch.zeros(1, 1, 3), latent[None])["hand_joints"][0]
        torch.testing.assert_close(to_hand_frame(kp[None], rot[None], wrist[None])[0], head,
                                   atol=1e-5, rtol=0)
        meta = {"config": {"data": {"object_points": 64}}}
        bounds = meshing_bounds(np.full((1, 3), 0.3) * np.array([[-1], [1]]))
        for use in (True, False):
            gen = Generator(net, meta, config=GeneratorConfig(
                bf16=False, joint_head=use, resolution=32, first_stage_resolution=None))
            d = gen.decode_grasp(latent, bounds, seed=0)
            if use:
                np.testing.assert_allclose(d.joints, kp.double().numpy() / GF_SCALE, atol=1e-6)
            else:
                assert d.joints is None
