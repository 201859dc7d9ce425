"""Network shapes, layer widths, seeding and rotation helpers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from model.config import load_config
from model.nets import build_model
from model.nets.baseline import matrix_to_axis_angle, rot6d_to_matrix
from model.nets.decoder import TwoBranchDecoder
from model.nets.gf_vae import GraspingFieldVAE
from model.nets.pointnet import ResnetPointnet

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def paper_vae() -> GraspingFieldVAE:
    torch.manual_seed(0)
    return build_model(load_config("gf-grasp-paper")).eval()


def test_paper_vae_shapes_and_widths(paper_vae: GraspingFieldVAE) -> None:
    obj, hand, q = torch.randn(2, 300, 3), torch.randn(2, 300, 3), torch.randn(2, 70, 3)
    with torch.no_grad():
        out = paper_vae(obj, hand, q)
    assert out["hand_sdf"].shape == (2, 70) and out["object_sdf"].shape == (2, 70)
    assert out["part_logits"].shape == (2, 70, 6)
    assert out["mu"].shape == (2, 256) and out["log_std"].shape == (2, 256)
    assert paper_vae.latent_dim == 512
    layers = paper_vae.decoder.branch.layers
    assert len(layers) == 8
    # DeepSDF skip: layer 3 outputs 1024 - 515 = 509, layer 4 reads 1024.
    assert layers[3].weight.shape == (509, 512)
    assert layers[4].weight.shape == (512, 1024)
    assert hasattr(layers[0], "parametrizations")  # weight norm
    assert float(out["hand_sdf"].abs().max()) < 0.1  # sdf_scale * tanh


def test_encode_decode_and_seeded_prior(paper_vae: GraspingFieldVAE) -> None:
    code = paper_vae.encode_object(torch.randn(3, 200, 3))
    assert code.shape == (3, 256)
    a = paper_vae.sample_latent(code, num=4, seed=7)
    torch.manual_seed(123)  # the global RNG must not matter
    b = paper_vae.sample_latent(code, num=4, seed=7)
    c = paper_vae.sample_latent(code, num=4, seed=8)
    assert a.shape == (12, 512)
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert torch.equal(a[4:8, 256:], code[1:2].expand(4, -1))  # object-major rows
    out = paper_vae.decode(torch.randn(12, 50, 3), a)
    assert out["hand_sdf"].shape == (12, 50)
    mu, log_std = paper_vae.encode(torch.randn(3, 200, 3), torch.randn(3, 200, 3))
    assert mu.shape == log_std.shape == (3, 256)


def test_pointnet_is_permutation_invariant() -> None:
    torch.manual_seed(0)
    enc = ResnetPointnet(c_dim=32, hidden_dim=16)
    for block in enc.blocks:  # non-zero residuals so every block matters
        torch.nn.init.normal_(block.fc_1.weight, std=0.1)
    pts = torch.randn(2, 100, 3)
    perm = torch.randperm(100)
    assert torch.allclose(enc(pts), enc(pts[:, perm]), atol=1e-6)


def test_two_branch_decoder_shapes() -> None:
    dec = TwoBranchDecoder(latent_dim=64, width=32, num_layers=4, skip_layer=2, skip_width=96)
    out = dec(torch.randn(2, 10, 3), torch.randn(2, 64))
    assert {k: tuple(v.shape) for k, v in out.items()} == {
        "hand_sdf": (2, 10), "object_sdf": (2, 10), "part_logits": (2, 10, 6)}


@pytest.mark.parametrize("orient_repr", ["rot6d", "axis_angle"])
def test_baseline_shapes(orient_repr: str) -> None:
    cfg = load_config("baseline-cpu")
    cfg["model"]["regressor"]["orient_repr"] = orient_repr
    net = build_model(cfg)
    out = net(torch.randn(2, 100, 3), torch.randn(2, 100, 3))
    shapes = {k: tuple(v.shape) for k, v in out.items()}
    assert shapes == {"global_orient": (2, 3), "hand_pose": (2, 45), "betas": (2, 10),
                      "transl": (2, 3), "mu": (2, 128), "log_std": (2, 128)}


def test_rotation_conversions_round_trip() -> None:
    rotvec = Rotation.random(500, random_state=0).as_rotvec()
    rotvec[0] = [np.pi - 1e-6, 0.0, 0.0]
    rotvec[1] = 0.0
    mats = torch.tensor(Rotation.from_rotvec(rotvec).as_matrix())
    back = Rotation.from_rotvec(matrix_to_axis_angle(mats).numpy()).as_matrix()
    assert np.abs(back - mats.numpy()).max() < 1e-6
    six = mats[..., :2].transpose(-1, -2).reshape(-1, 6)  # first two columns
    assert torch.allclose(rot6d_to_matrix(six), mats, atol=1e-9)
