"""The grasp bank: fitted from training posteriors, sampled by nearest object code,
stored in and restored from the checkpoint, and used by the Generator's sampler option."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from model.checkpoint import load_checkpoint, save_checkpoint
from model.nets.decoder import frame_vector
from model.nets.gf_vae import GraspingFieldVAE

SMALL = {
    "object_dim": 16, "hand_latent_dim": 8,
    "encoder": {"hidden_dim": 16, "num_blocks": 2, "log_std_offset": -3.0},
    "decoder": {"width": 32, "num_layers": 4, "skip_layer": 2, "skip_width": 80,
                "hand_frame": True},
    "frame_prior": {"latent_dim": 4, "hidden": 16},
}


def _net() -> GraspingFieldVAE:
    torch.manual_seed(0)
    return GraspingFieldVAE.from_config(SMALL).eval()


def test_bank_draws_come_from_the_nearest_codes() -> None:
    net = _net()
    assert not net.has_bank
    codes = torch.eye(16)[:4] * 10.0  # four well-separated object codes
    z = torch.arange(4, dtype=torch.float32)[:, None].repeat(1, 8)  # z row i == i
    frames = frame_vector(torch.eye(3).expand(4, 3, 3), torch.arange(12.0).reshape(4, 3))
    net.set_bank(codes, z, frames, neighbours=1)
    assert net.has_bank
    query = codes[[2]] + 0.1
    lat = net.sample_latent(query, 5, seed=3)
    assert lat.shape == (5, 8 + 9 + 16)
    assert torch.all(lat[:, :8] == 2.0)  # the nearest bank grasp's z
    assert torch.allclose(lat[:, 8:17], frames[[2]].expand(5, 9))  # and its frame
    assert torch.equal(lat[:, 17:], query.expand(5, 16))  # the caller's object code
    # two neighbours: draws mix the two nearest, deterministically per seed
    net.set_bank(codes, z, frames, neighbours=2)
    query = (codes[[0]] + codes[[1]] * 0.9) / 2
    many = net.sample_latent(query, 64, seed=0)[:, 0]
    assert set(many.tolist()) == {0.0, 1.0}
    assert torch.equal(many, net.sample_latent(query, 64, seed=0)[:, 0])
    # the Gaussian prior is still there on request
    gauss = net.sample_latent(query, 4, seed=0, sampler="gaussian")[:, :8]
    assert not torch.isin(gauss, torch.tensor([0.0, 1.0])).all()
    with pytest.raises(ValueError, match="sampler"):
        net.sample_latent(query, 1, seed=0, sampler="nearest")


def test_bank_is_refused_when_missing_or_misshapen() -> None:
    net = _net()
    with pytest.raises(ValueError, match="no grasp bank"):
        net.sample_latent(torch.zeros(1, 16), 1, seed=0, sampler="bank")
    with pytest.raises(ValueError, match="do not fit"):
        net.set_bank(torch.zeros(3, 15), torch.zeros(3, 8), torch.zeros(3, 9), 2)


def test_bank_round_trips_through_the_checkpoint(tmp_path: Path) -> None:
    net = _net()
    cfg = {"model": {"type": "gf_vae", **SMALL}}
    plain = save_checkpoint(tmp_path / "plain.safetensors", net, {"config": cfg})
    assert not load_checkpoint(plain).model.has_bank  # no bank stored: an empty one
    g = torch.Generator().manual_seed(0)
    net.set_bank(torch.randn(7, 16, generator=g), torch.randn(7, 8, generator=g),
                 torch.randn(7, 9, generator=g), neighbours=3)
    path = save_checkpoint(tmp_path / "bank.safetensors", net, {"config": cfg})
    loaded = load_checkpoint(path).model
    assert loaded.has_bank and int(loaded.bank_k) == 3 and loaded.bank_z.shape == (7, 8)
    code = torch.randn(2, 16, generator=g)
    assert torch.equal(loaded.sample_latent(code, 4, seed=5), net.sample_latent(code, 4, seed=5))


def test_fit_grasp_bank_keeps_every_training_grasp(fake_dataset: Path) -> None:
    from training.expost import fit_grasp_bank, training_posteriors

    net = _net()
    stats = fit_grasp_bank(net, fake_dataset, rotated_passes=2, neighbours=3)
    assert stats["bank_size"] == 12  # 4 train grasps: once unrotated + twice rotated
    assert net.has_bank and net.bank_code.dtype == torch.float16
    plain = training_posteriors(net, fake_dataset, 1, rotate=False)
    # the unrotated rows are the posterior means, codes and frames of the grasps themselves
    assert torch.allclose(net.bank_z[:4].float(), plain["z"], atol=2e-3 * plain["z"].abs().max())
    assert torch.allclose(net.bank_frame[:4], plain["frame"])
    # a training grasp's own object code finds itself among its neighbours
    lat = net.sample_latent(plain["code"][[1]], 32, seed=0)
    assert any(torch.allclose(row, net.bank_frame[1]) for row in lat[:, 8:17])


def test_generator_sampler_option_picks_bank_or_gaussian() -> None:
    import numpy as np

    from model.geometry.frames import GF_SCALE
    from model.pipeline.generator import Generator, GeneratorConfig

    net = _net()
    g = torch.Generator().manual_seed(1)
    net.set_bank(torch.randn(6, 16, generator=g), torch.randn(6, 8, generator=g),
                 frame_vector(torch.eye(3).expand(6, 3, 3), torch.zeros(6, 3)), neighbours=6)
    cloud = np.random.default_rng(0).normal(size=(300, 3)) * 0.03
    code = net.encode_object(torch.as_tensor(cloud * GF_SCALE, dtype=torch.float32)[None])
    bank_z = net.bank_z.float()
    with torch.no_grad():
        for sampler, from_bank in (("auto", True), ("bank", True), ("gaussian", False)):
            gen = Generator(net, {}, config=GeneratorConfig(frame_tries=1, sampler=sampler))
            z = gen.draw_latent(code, cloud, seed=4)[0, :8]
            assert bool((bank_z == z).all(1).any()) == from_bank


def test_bank_draw_screens_hands_against_the_object() -> None:
    """Of two bank grasps, the one whose stored hand touches the object with 5 fingers is
    drawn whatever the seed; the other (hand 10 cm away) only when screening is off."""
    import numpy as np

    from model.geometry.frames import GF_SCALE
    from model.pipeline.generator import Generator, GeneratorConfig
    from model.pipeline.refine import CloudSDF

    net = _net()
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(800, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    cloud = dirs * 0.03  # a 3 cm sphere
    sdf = CloudSDF(cloud, dirs)
    # five "fingers" of 4 vertices each, 2 mm outside the sphere, plus 4 palm vertices
    touch = np.concatenate([np.repeat(dirs[:5], 4, 0), dirs[5:9]]) * 0.032
    parts = torch.tensor([1] * 4 + [2] * 4 + [3] * 4 + [4] * 4 + [5] * 4 + [0] * 4)
    hands = torch.tensor(np.stack([touch, touch + [0.1, 0.0, 0.0]]) * GF_SCALE,
                         dtype=torch.float32)
    code = net.encode_object(torch.as_tensor(cloud * GF_SCALE, dtype=torch.float32)[None])
    codes = torch.cat([code + 0.01, code - 0.01]).detach()
    z = torch.stack([torch.zeros(8), torch.ones(8)])
    frames = frame_vector(torch.eye(3).expand(2, 3, 3), torch.zeros(2, 3))
    net.set_bank(codes, z, frames, neighbours=2, hands=hands, hand_parts=parts,
                 hand_source=torch.tensor([0, 1]))
    gen = Generator(net, {}, config=GeneratorConfig())
    with torch.no_grad():
        picked = {float(gen.draw_latent(code, cloud, seed=s, object_sdf=sdf)[0, 0])
                  for s in range(12)}
        unscreened = {float(gen.draw_latent(code, cloud, seed=s)[0, 0]) for s in range(12)}
    assert picked == {0.0}
    assert unscreened == {0.0, 1.0}


def test_bank_hands_are_the_training_hands_in_their_wrist_frames(fake_dataset: Path) -> None:
    import numpy as np

    from model.hand import load_hand_model
    from training.dataset import GraspShardDataset
    from training.expost import bank_hands

    hand = load_hand_model()
    hands, parts = bank_hands(fake_dataset, vertex_stride=8, hand=hand)
    ds = GraspShardDataset(fake_dataset, "train", queries_per_grasp=0, object_points=16,
                           hand_points=2048, rotate=False, with_frame=True)
    assert hands.shape == (len(ds), len(range(0, hand.num_vertices, 8)), 3)
    assert torch.equal(parts, torch.as_tensor(hand.vertex_parts)[::8])
    item = ds[0]
    # placed back with the grasp's own frame, the subset is the posed hand's vertices
    from model.config import GF_SCALE
    from training.dataset import read_shard

    s, g = ds.index[0]
    arr = read_shard(ds.paths[s], ("global_orient", "hand_pose", "betas", "transl"))
    with torch.no_grad():
        posed = hand(*[torch.tensor(np.asarray(arr[k][g], np.float32))[None]
                       for k in ("global_orient", "hand_pose", "betas", "transl")])
    world = hands[0] @ item["hand_rotation"].T + item["wrist"]
    assert torch.allclose(world, posed.vertices[0, ::8] * GF_SCALE, atol=1e-4)
    # and the local frame is the wrist's: hand-sized around the origin
    assert float(hands[0].norm(dim=1).max()) < 0.25 * GF_SCALE
