"""The grasp bank: fitted from the training grasps, stored in and restored from the
checkpoint, matched by shape descriptor, carried over by principal axes and screened
against the object by the Generator."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from model.checkpoint import load_checkpoint, save_checkpoint
from model.geometry.frames import GF_SCALE
from model.geometry.shape import principal_axes, shape_descriptor
from model.nets.decoder import frame_vector
from model.nets.gf_vae import GraspingFieldVAE
from model.pipeline.generator import Generator, GeneratorConfig
from model.pipeline.refine import CloudSDF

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


def _box_cloud(extents: tuple[float, float, float], n: int = 1500, seed: int = 0
               ) -> tuple[np.ndarray, np.ndarray]:
    """Surface points and outward normals of an axis-aligned box (metres)."""
    rng = np.random.default_rng(seed)
    half = np.asarray(extents) / 2
    pts = rng.uniform(-half, half, size=(n, 3))
    axis = rng.integers(3, size=n)
    sign = rng.choice([-1.0, 1.0], size=n)
    pts[np.arange(n), axis] = sign * half[axis]
    normals = np.zeros((n, 3))
    normals[np.arange(n), axis] = sign
    return pts, normals


def _install_three_grasp_bank(net: GraspingFieldVAE, pts: np.ndarray,
                              hands: torch.Tensor) -> None:
    """A bank of three grasps of the object ``pts`` (identity frames at its centroid, rest
    poses) with stored hands ``hands`` (3, 24, 3), GF units, 24 points labelled by part."""
    desc, axes = shape_descriptor(pts)
    net.set_bank(torch.zeros(3, 8), frame_vector(torch.eye(3).expand(3, 3, 3), torch.zeros(3, 3)),
                 torch.tensor(np.stack([desc] * 3), dtype=torch.float32),
                 torch.tensor(np.stack([axes] * 3), dtype=torch.float32), hands,
                 torch.arange(24) % 6, 3, hand_pose=torch.zeros(3, 55))


def test_shape_descriptor_is_rotation_invariant_and_axes_align() -> None:
    pts, _ = _box_cloud((0.2, 0.08, 0.04))
    rot = Rotation.from_euler("xyz", [0.4, -1.1, 2.0]).as_matrix()
    d0, a0 = shape_descriptor(pts)
    d1, a1 = shape_descriptor(pts @ rot.T + 0.3)
    assert np.allclose(d0, d1, atol=1e-9)
    assert np.allclose(d0[:3], [0.2, 0.08, 0.04] / np.sqrt([12, 12, 12]), rtol=0.35)
    # the axes carry one cloud onto the other up to a proper flip
    align = a1 @ a0.T
    assert any(np.allclose(a1 @ f @ a0.T, rot, atol=1e-6) for f in
               np.array([np.diag(d) for d in ((1, 1, 1), (-1, -1, 1), (-1, 1, -1),
                                               (1, -1, -1))]))
    assert np.isclose(np.linalg.det(align), 1.0)
    with pytest.raises(ValueError):
        principal_axes(np.zeros((3, 3)))


def _bank(net: GraspingFieldVAE, shapes: torch.Tensor, axes: torch.Tensor,
          frames: torch.Tensor, hands: torch.Tensor, parts: torch.Tensor,
          neighbours: int) -> None:
    z = torch.arange(len(frames), dtype=torch.float32)[:, None].repeat(1, 8)  # row i: z = i
    net.set_bank(z, frames, shapes, axes, hands, parts, neighbours)


def test_bank_round_trips_through_the_checkpoint(tmp_path: Path) -> None:
    net = _net()
    cfg = {"model": {"type": "gf_vae", **SMALL}}
    plain = save_checkpoint(tmp_path / "plain.safetensors", net, {"config": cfg})
    assert not load_checkpoint(plain).model.has_bank  # no bank stored: an empty one
    g = torch.Generator().manual_seed(0)
    _bank(net, torch.randn(7, 9, generator=g), torch.eye(3).expand(7, 3, 3),
          torch.randn(7, 9, generator=g), torch.randn(7, 30, 3, generator=g),
          torch.arange(30) % 6, neighbours=3)
    loaded = load_checkpoint(save_checkpoint(tmp_path / "bank.safetensors", net,
                                             {"config": cfg})).model
    assert loaded.has_bank and int(loaded.bank_k) == 3 and loaded.bank_hand.shape == (7, 30, 3)
    for name in ("bank_z", "bank_frame", "bank_shape", "bank_axes", "bank_hand",
                 "bank_hand_parts"):
        assert torch.equal(getattr(loaded, name), getattr(net, name)), name
    with pytest.raises(ValueError, match="do not fit"):
        net.set_bank(torch.zeros(3, 8), torch.zeros(3, 9), torch.zeros(3, 9),
                     torch.zeros(2, 3, 3), torch.zeros(3, 5, 3), torch.zeros(5).long(), 2)


def test_bank_draw_carries_the_grasp_into_a_rotated_object_and_screens_it() -> None:
    """Bank grasp 0: a hand touching a box with five fingers; grasp 1: the same hand 10 cm
    away. The caller's box is the bank box rotated: grasp 0 is drawn, rotated with it."""
    net = _net()
    extents = (0.16, 0.08, 0.05)
    pts, normals = _box_cloud(extents)
    # five 'fingers' (4 vertices each, 2 mm off the +x face) and a palm off the +y face
    rng = np.random.default_rng(1)
    finger = np.column_stack([np.full(20, 0.082), rng.uniform(-0.03, 0.03, 20),
                              rng.uniform(-0.02, 0.02, 20)])
    palm = np.column_stack([rng.uniform(-0.05, 0.05, 4), np.full(4, 0.045), np.zeros(4)])
    hand_obj = np.concatenate([finger, palm])  # object frame = wrist frame (identity, 0)
    parts = torch.tensor([1] * 4 + [2] * 4 + [3] * 4 + [4] * 4 + [5] * 4 + [0] * 4)
    hands = torch.tensor(np.stack([hand_obj, hand_obj + [0.1, 0, 0]]) * GF_SCALE,
                         dtype=torch.float32)
    desc, axes = shape_descriptor(pts)
    frames = frame_vector(torch.eye(3).expand(2, 3, 3), torch.zeros(2, 3))
    _bank(net, torch.tensor(np.stack([desc, desc]), dtype=torch.float32),
          torch.tensor(np.stack([axes, axes]), dtype=torch.float32), frames, hands, parts,
          neighbours=2)
    rot = Rotation.from_euler("zyx", [0.7, 0.3, -0.5]).as_matrix()
    cloud = pts @ rot.T
    sdf = CloudSDF(cloud, normals @ rot.T)
    code = net.encode_object(torch.as_tensor(cloud * GF_SCALE, dtype=torch.float32)[None])
    gen = Generator(net, {}, config=GeneratorConfig())
    assert gen.sampler == "bank"
    with torch.no_grad():
        draws = [gen.draw_latent(code, cloud, seed=s, object_sdf=sdf) for s in range(8)]
        unscreened = {float(gen.draw_latent(code, cloud, seed=s)[0, 0]) for s in range(16)}
    assert {float(d[0, 0]) for d in draws} == {0.0}  # always the touching grasp
    # a request computes the candidates once and picks per seed: the same latents
    bank = gen._bank_candidates(code, cloud, sdf)
    assert all(torch.equal(gen._bank_pick(bank, s), d) for s, d in enumerate(draws))
    assert unscreened == {0.0, 1.0}  # without the object SDF: any candidate
    for d in draws:  # its frame, carried over: the hand touches the rotated box
        r, w = net.decoder.hand_frame(d)
        placed = (hands[0] @ r[0].T + w[0]) / GF_SCALE
        assert float(sdf(placed[None].float()).abs().max()) < 0.008  # 2-5 mm off + grid
        assert torch.equal(d[0, 17:], code[0])  # the caller's object code
    gauss = Generator(net, {}, config=GeneratorConfig(sampler="gaussian"))
    assert gauss.sampler == "gaussian"
    with torch.no_grad():
        z = gauss.draw_latent(code, cloud, seed=0, object_sdf=sdf)[0, :8]
    assert not bool((net.bank_z.float() == z).all(1).any())


def test_fit_grasp_bank_keeps_every_training_grasp(fake_dataset: Path) -> None:
    from model.hand import load_hand_model
    from training.dataset import GraspShardDataset, read_shard
    from training.expost import fit_grasp_bank

    net = _net()
    hand = load_hand_model()
    stats = fit_grasp_bank(net, fake_dataset, neighbours=3, vertex_stride=8, hand=hand)
    assert stats["bank_size"] == 4  # the 4 fake train grasps
    assert net.has_bank and net.bank_z.dtype == torch.float16
    assert net.bank_hand.shape == (4, len(range(0, hand.num_vertices, 8)), 3)
    assert torch.equal(net.bank_hand_parts, torch.as_tensor(hand.vertex_parts)[::8])
    ds = GraspShardDataset(fake_dataset, "train", queries_per_grasp=0, object_points=1024,
                           hand_points=1024, rotate=False, with_frame=True)
    item = ds[0]
    with torch.no_grad():
        mu, _ = net.encode(item["object_points"][None], item["hand_points"][None],
                           (item["hand_rotation"][None], item["wrist"][None]))
    assert torch.allclose(net.bank_z[0].float(), mu[0], atol=2e-3 * float(mu.abs().max()))
    # the stored hand, placed back with the grasp's own frame, is the posed hand
    s, g = ds.index[0]
    arr = read_shard(ds.paths[s], ("global_orient", "hand_pose", "betas", "transl"))
    with torch.no_grad():
        posed = hand(*[torch.tensor(np.asarray(arr[k][g], np.float32))[None]
                       for k in ("global_orient", "hand_pose", "betas", "transl")])
    world = net.bank_hand[0].float() @ item["hand_rotation"].T + item["wrist"]
    assert torch.allclose(world, posed.vertices[0, ::8] * GF_SCALE, atol=2e-3)
    # the stored wrist is relative to the object cloud's centroid
    with torch.no_grad():
        r, w = net.decoder.hand_frame(torch.cat([net.bank_z[:1].float(), net.bank_frame[:1],
                                                 torch.zeros(1, 16)], 1))
    centre = item["object_points"].mean(0)
    assert torch.allclose(w[0], item["wrist"] - centre, atol=0.02)
    assert torch.allclose(r[0], item["hand_rotation"], atol=1e-5)
    # the stored finger pose and shape rebuild the whole hand in its wrist frame: the
    # Generator's candidates carry it placed in the cloud (here: the grasp's own frame)
    assert torch.equal(net.bank_hand_pose[0], torch.cat([
        torch.tensor(np.asarray(arr["hand_pose"][g], np.float32)),
        torch.tensor(np.asarray(arr["betas"][g], np.float32))]))
    with torch.no_grad():
        rest = hand(torch.zeros(1, 3), net.bank_hand_pose[:1, :45], net.bank_hand_pose[:1, 45:])
    local = (rest.vertices[0] - rest.joints16[0, :1]) * GF_SCALE
    whole = local @ item["hand_rotation"].T
    # (up to a translation: the fake shards' stored wrist is not the hand model's)
    assert torch.allclose(whole - whole.mean(0), posed.vertices[0] * GF_SCALE
                          - posed.vertices[0].mean(0) * GF_SCALE, atol=2e-3)


def test_prescreen_takes_the_first_stored_hand_that_holds_within_its_budget() -> None:
    from model.pipeline.generator import _attempt_position, _BankCandidates

    net = _net()
    latents = torch.arange(10, dtype=torch.float32)[:, None].repeat(1, 3)  # row i: value i
    bank = _BankCandidates(latents, np.arange(10), None)
    gen = Generator(net, {}, config=GeneratorConfig(hold_prescreen=3, hold_max_cm=2.0))
    start = _attempt_position(10, 4, 0)
    calls: list[int] = []

    def score(holding: set[int]):
        def f(row: int) -> float:
            calls.append(row)
            return 0.5 if row in holding else 9.0 - 0.1 * ((row - start) % 10)
        return f

    # the second screened candidate holds: it is taken, the third is not simulated
    second = (start + 1) % 10
    got = gen._bank_prescreened(bank, 4, 0, score({second}), 3)
    assert int(got[0, 0]) == second and calls == [start, second]
    # none of the three holds: the one that moved the object least, after 3 simulations
    calls.clear()
    got = gen._bank_prescreened(bank, 4, 0, score(set()), 3)
    assert len(calls) == 3 and int(got[0, 0]) == (start + 2) % 10
    # attempt 1 starts a quarter of the list on
    assert _attempt_position(10, 4, 1) == (start + 2) % 10


def test_support_counts_contacts_under_the_object_along_gravity() -> None:
    """The screen's support rule counts hand vertices within reach of the surface where it
    faces along gravity: under a box for gravity -z, on top of it for +z, none far away."""
    from model.pipeline.generator import _placed_sdf, _support_counts

    extents = (0.10, 0.08, 0.06)
    pts, normals = _box_cloud(extents, n=3000)
    sdf = CloudSDF(pts, normals)
    rng = np.random.default_rng(2)
    xy = rng.uniform(-0.03, 0.03, size=(12, 2))
    under = np.column_stack([xy, np.full(12, -0.033)])  # 3 mm below the bottom face
    over = under * [1, 1, -1]  # 3 mm above the top face
    side = np.column_stack([np.full(12, 0.053), xy[:, 0], xy[:, 1] * 0.8])  # the +x face
    far = under - [0, 0, 0.05]
    hands = np.stack([under, over, side, far])
    placed = _placed_sdf(hands, sdf)
    assert (placed[0][:3] > 0.0).all() and (placed[0][:3] < 0.006).all()  # 3 mm off + grid
    down = _support_counts(*placed, np.array([0.0, 0.0, -9.8]), 0.006, 0.7)
    assert down.tolist() == [12, 0, 0, 0]
    up = _support_counts(*placed, np.array([0.0, 0.0, 1.0]), 0.006, 0.7)
    assert up.tolist() == [0, 12, 0, 0]
    along_x = _support_counts(*placed, np.array([5.0, 0.0, 0.0]), 0.006, 0.7)
    assert along_x.tolist() == [0, 0, 12, 0]


def test_support_rule_narrows_the_eligible_candidates_where_any_is_supported(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """With gravity and stored hand poses the screen keeps the eligible candidates whose
    whole hand has >= bank_support_vertices supporting vertices; where none has, all stay;
    without gravity (or with the rule off) the screen is the finger/depth one alone."""
    from model.pipeline import generator as gen_mod

    net = _net()
    pts, normals = _box_cloud((0.16, 0.08, 0.05))
    _install_three_grasp_bank(net, pts, torch.tensor(
        np.random.default_rng(0).normal(0, 0.02, (3, 24, 3)) * GF_SCALE, dtype=torch.float32))
    sdf = CloudSDF(pts, normals)
    code = net.encode_object(torch.as_tensor(pts * GF_SCALE, dtype=torch.float32)[None])
    loose = dict(bank_min_fingers=0, bank_max_depth_m=1.0, bank_whole_depth=False)
    gen = Generator(net, {}, config=GeneratorConfig(**loose))
    g = np.array([0.0, 0.0, -9.8])
    with torch.no_grad():
        plain = gen._bank_candidates(code, pts, sdf).eligible
        assert len(plain) == 12
        # the whole-hand depth screen: the hands (rest pose, wrist at the box centre) sink
        # deeper than 5 mm, so only the shallowest quarter (of those the points passed) stays
        deep = Generator(net, {}, config=GeneratorConfig(bank_min_fingers=0))
        quarter = deep._bank_candidates(code, pts, sdf).eligible
        assert 1 <= len(quarter) < 12 and set(quarter) <= set(plain)
        monkeypatch.setattr(gen_mod, "_support_counts",
                            lambda h, *a: (np.arange(len(h)) % 2) * 9)
        np.testing.assert_array_equal(gen._bank_candidates(code, pts, sdf, gravity=g).eligible,
                                      plain[1::2])
        monkeypatch.setattr(gen_mod, "_support_counts", lambda h, *a: np.zeros(len(h), int))
        np.testing.assert_array_equal(gen._bank_candidates(code, pts, sdf, gravity=g).eligible,
                                      plain)
        off = Generator(net, {}, config=GeneratorConfig(**loose, bank_support_vertices=0))
        monkeypatch.setattr(gen_mod, "_support_counts", lambda h, *a: 1 / 0)  # never called
        np.testing.assert_array_equal(off._bank_candidates(code, pts, sdf, gravity=g).eligible,
                                      plain)


def test_hold_retries_skip_bank_grasps_already_drawn_in_the_request() -> None:
    from model.pipeline.generator import _FLIPS, _attempt_position, _BankCandidates

    rows = np.arange(8 * _FLIPS)  # 8 source grasps x their axis flips, all eligible
    bank = _BankCandidates(torch.arange(len(rows), dtype=torch.float32)[:, None], rows, None)
    m = len(rows)
    # first attempts pick their own positions (a grasp alone is reproducible) and record
    # their sources; a retry that would land on a taken source steps on to a free one
    taken: set[int] = set()
    first = [int(Generator._bank_pick(bank, s, 0, taken)[0, 0]) for s in range(4)]
    assert first == [_attempt_position(m, s, 0) for s in range(4)]
    assert taken == {r // _FLIPS for r in first}
    blocked = next(s for s in range(100)
                   if _attempt_position(m, s, 1) // _FLIPS in taken)
    retry = int(Generator._bank_pick(bank, blocked, 1, taken)[0, 0])
    assert retry // _FLIPS not in {r // _FLIPS for r in first}
    assert retry == next((_attempt_position(m, blocked, 1) + j) % m for j in range(m)
                         if ((_attempt_position(m, blocked, 1) + j) % m) // _FLIPS
                         not in {r // _FLIPS for r in first})
    # every source taken: the retry keeps its own position
    full = set(range(8))
    assert int(Generator._bank_pick(bank, 3, 2, full)[0, 0]) == _attempt_position(m, 3, 2)


def test_spread_pick_gives_distinct_candidates_to_consecutive_seeds() -> None:
    from model.pipeline.generator import _spread_pick

    for count in (1, 2, 3, 7, 16, 64):
        for start in (0, 5, 1000):
            picks = [_spread_pick(count, start + k) for k in range(count)]
            assert sorted(picks) == list(range(count))
    assert _spread_pick(5, 12) == _spread_pick(5, 12)  # a function of the seed alone


def test_generator_refuses_unknown_samplers_and_a_missing_bank() -> None:
    net = _net()
    with pytest.raises(ValueError, match="sampler must be one of"):
        Generator(net, {}, config=GeneratorConfig(sampler="nearest"))
    with pytest.raises(ValueError, match="no grasp bank"):
        Generator(net, {}, config=GeneratorConfig(sampler="bank"))
    assert Generator(net, {}, config=GeneratorConfig(sampler="auto")).sampler == "gaussian"


def test_fit_grasp_bank_max_grasps_keeps_an_evenly_spaced_subset(fake_dataset: Path) -> None:
    """``max_grasps`` (``fit-prior --bank-max-grasps``) banks grasps 0 and 2 of the 4."""
    from model.hand import load_hand_model
    from training.expost import fit_grasp_bank

    full, sub = _net(), _net()
    hand = load_hand_model()
    fit_grasp_bank(full, fake_dataset, neighbours=3, hand=hand)
    stats = fit_grasp_bank(sub, fake_dataset, neighbours=3, hand=hand, max_grasps=2)
    assert stats["bank_size"] == 2 and sub.bank_z.shape[0] == 2
    # (the wrist is relative to the centroid of a per-item random cloud subset: close)
    assert torch.allclose(sub.bank_frame, full.bank_frame[[0, 2]], atol=0.01)
    assert torch.equal(sub.bank_hand, full.bank_hand[[0, 2]])


def test_prescreen_runs_without_the_hold_test(monkeypatch: pytest.MonkeyPatch) -> None:
    """``hold_prescreen`` > 1 screens the stored hands in the cloud's physics world even
    when the hold test is off (the GF column's draws), and decodes the first that holds;
    at 0 no world is built. Either way, without the hold test no grasp is redrawn. The
    screen simulates the hand's coarse mesh (``hold_prescreen_faces``). The default (None)
    screens 8 without the hold test and none with it."""
    from types import SimpleNamespace

    from model.pipeline.generator import _attempt_position, _BankCandidates

    net = _net()
    pts, _ = _box_cloud((0.16, 0.08, 0.05))
    _install_three_grasp_bank(net, pts, torch.zeros(3, 24, 3))
    rows = 10
    hand = Generator(net, {}).hand
    coarse_ids, coarse_faces = hand.coarse_mesh(900)
    hands = np.arange(rows, dtype=np.float64)[:, None, None] * np.ones(
        (rows, hand.num_vertices, 3))
    bank = _BankCandidates(torch.arange(rows, dtype=torch.float32)[:, None].repeat(1, 3),
                           np.arange(rows), hands)
    start = _attempt_position(rows, 0, 0)
    holding = (start + 2) % rows
    simulated: list[int] = []
    decoded: list[torch.Tensor] = []

    class World:
        def displacement(self, hand: np.ndarray, faces: np.ndarray) -> SimpleNamespace:
            assert hand.shape == (len(coarse_ids), 3) and np.array_equal(faces, coarse_faces)
            simulated.append(int(hand[0, 0]))
            return SimpleNamespace(displacement_cm=0.5 if int(hand[0, 0]) == holding else 9.0)

        def close(self) -> None:
            pass

    def decode(latents: torch.Tensor, *args: object) -> list[None]:
        decoded.append(latents.clone())
        return [None] * len(latents)

    assert Generator(net, {}).prescreen_count(hold_test=False) == 8
    assert Generator(net, {}).prescreen_count(hold_test=True) == 0
    with pytest.raises(ValueError, match="hold_prescreen"):
        Generator(net, {}, config=GeneratorConfig(hold_prescreen=-1)).prescreen_count(False)
    for screens in (4, 0, None):
        gen = Generator(net, {}, config=GeneratorConfig(hold_prescreen=screens, frame_tries=1))
        monkeypatch.setattr(gen, "_bank_candidates", lambda *a, **k: bank)
        monkeypatch.setattr(gen, "_hold_world", lambda *a: World())
        monkeypatch.setattr(gen, "_decode_fit_refine", decode)
        simulated.clear()
        decoded.clear()
        out = gen.run(pts, num_grasps=1, seed=0, refine=False, hold_test=False)
        assert len(decoded) == 1  # one attempt: no hold test, no redraw
        if screens != 0:
            assert simulated == [start, (start + 1) % rows, holding]
            assert int(decoded[0][0, 0]) == holding and out.result.timings["hold"] >= 0.0
        else:
            assert simulated == [] and int(decoded[0][0, 0]) == start
