"""Shard reading: GF frame, label mapping, seeding, rotation, compressed shards."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from model.config import GF_SCALE
from training.dataset import GraspShardDataset, read_shard, shard_paths


def test_items_shapes_units_and_labels(fake_dataset: Path) -> None:
    ds = GraspShardDataset(fake_dataset, "train", queries_per_grasp=300, object_points=100,
                           hand_points=120, seed=0)
    assert len(ds) == 4
    item = ds[1]
    assert item["object_points"].shape == (100, 3) and item["hand_points"].shape == (120, 3)
    assert item["query_points"].shape == (300, 3)
    assert item["hand_sdf"].shape == item["object_sdf"].shape == (300,)
    assert item["hand_part"].dtype == torch.int64
    assert set(item["hand_part"].unique().tolist()) <= {-1, 0, 1, 2, 3, 4, 5}
    # far points (|hand_sdf| > 1 cm metric = 0.03 GF) are exactly the -1 labels
    far = item["hand_sdf"].abs() > 0.01 * GF_SCALE + 1e-3
    assert bool((item["hand_part"][far] == -1).all())
    # object is a sphere at the origin: object_sdf = |x| - r in GF units for every point
    r = item["object_points"].norm(dim=1).mean()
    resid = item["query_points"].norm(dim=1) - r - item["object_sdf"]
    assert float(resid.abs().max()) < 3e-3 * GF_SCALE  # float16 storage
    raw = read_shard(shard_paths(fake_dataset, "train")[0], ("object_points",))
    assert isinstance(raw["object_points"], np.memmap)  # uncompressed shards are mapped


def test_seeded_and_epoch_dependent(fake_dataset: Path) -> None:
    a = GraspShardDataset(fake_dataset, "train", 200, 50, 50, rotate=True, seed=3)
    b = GraspShardDataset(fake_dataset, "train", 200, 50, 50, rotate=True, seed=3)
    assert all(torch.equal(a[2][k], b[2][k]) for k in a[2])
    b.set_epoch(1)
    assert not torch.equal(a[2]["query_points"], b[2]["query_points"])


def test_rotation_about_object_centre_keeps_sdfs(fake_dataset: Path) -> None:
    plain = GraspShardDataset(fake_dataset, "val", 200, 50, 50, rotate=False, seed=5)
    rot = GraspShardDataset(fake_dataset, "val", 200, 50, 50, rotate=True, seed=5)
    p, r = plain[0], rot[0]
    assert torch.equal(p["hand_sdf"], r["hand_sdf"])  # same subset, SDFs invariant
    assert torch.allclose(p["query_points"].norm(dim=1), r["query_points"].norm(dim=1), atol=1e-5)
    assert not torch.allclose(p["query_points"], r["query_points"])


def test_compressed_shards_read_the_same(fake_dataset: Path, tmp_path: Path) -> None:
    from fake_data import write_fake_dataset

    comp = write_fake_dataset(tmp_path / "c", compressed=True)
    a = GraspShardDataset(fake_dataset, "train", 100, 30, 30, seed=1)[3]
    b = GraspShardDataset(comp, "train", 100, 30, 30, seed=1)[3]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_params_rotate_consistently(fake_dataset: Path) -> None:
    from scipy.spatial.transform import Rotation

    plain = GraspShardDataset(fake_dataset, "train", 0, 50, 50, seed=2, with_params=True)[0]
    rot = GraspShardDataset(fake_dataset, "train", 0, 50, 50, rotate=True, seed=2,
                            with_params=True)[0]
    r = Rotation.from_rotvec(rot["global_orient"].double().numpy()) * Rotation.from_rotvec(
        plain["global_orient"].double().numpy()).inv()
    # the fake wrist is transl: it must move with the same rotation as the orientation
    moved = r.apply(plain["transl"].double().numpy())
    assert np.allclose(moved, rot["transl"].numpy(), atol=1e-6)
    assert "query_points" not in plain
    with pytest.raises(FileNotFoundError):
        GraspShardDataset(fake_dataset, "test")


def test_frames_follow_the_rotation_augmentation(fake_dataset: Path) -> None:
    """The hand, expressed in its own frame, is the same with and without rotation."""
    kw = {"queries_per_grasp": 64, "object_points": 32, "hand_points": 32, "with_frame": True}
    plain = GraspShardDataset(fake_dataset, "train", rotate=False, **kw)[1]
    rotated = GraspShardDataset(fake_dataset, "train", rotate=True, **kw)[1]
    for item in (plain, rotated):
        r = item["hand_rotation"]
        assert torch.allclose(r.T @ r, torch.eye(3), atol=1e-5)
    local = [(it["hand_points"] - it["wrist"]) @ it["hand_rotation"] for it in (plain, rotated)]
    assert torch.allclose(local[0], local[1], atol=1e-4)
    assert not torch.allclose(plain["wrist"], rotated["wrist"])


def test_max_grasps_is_an_evenly_spaced_subset(tmp_path: Path) -> None:
    """``max_grasps`` picks grasps across every shard (shards are category-major), not the
    first ones; at or above the split's size it keeps them all."""
    from fake_data import write_fake_dataset

    root = write_fake_dataset(tmp_path / "d", num_train=12, queries=64, points=64,
                              grasps_per_shard=3)
    full = GraspShardDataset(root, "train", queries_per_grasp=0)
    assert len(full.index) == 12
    sub = GraspShardDataset(root, "train", queries_per_grasp=0, max_grasps=4)
    assert sub.index == [full.index[i] for i in (0, 3, 6, 9)]
    assert {s for s, _ in sub.index} == {s for s, _ in full.index}
    assert GraspShardDataset(root, "train", queries_per_grasp=0, max_grasps=50).index == full.index


def test_shard_stride_keeps_the_shards_whose_number_it_divides(tmp_path: Path) -> None:
    """``shard_stride`` selects shards by the number in their name, so a dataset whose
    manifest lists only some shards (a build in progress) selects the same ones."""
    import json

    from fake_data import write_fake_dataset

    from training.dataset import shard_number

    root = write_fake_dataset(tmp_path / "d", num_train=12, queries=64, points=64,
                              grasps_per_shard=3)
    names = [p.name for p in shard_paths(root, "train")]
    assert [shard_number(p) for p in shard_paths(root, "train")] == [0, 1, 2, 3]
    ds = GraspShardDataset(root, "train", queries_per_grasp=0, shard_stride=2)
    assert [p.name for p in ds.paths] == [names[0], names[2]] and len(ds) == 6
    assert GraspShardDataset(root, "train", queries_per_grasp=0).paths == shard_paths(root, "train")
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["splits"]["train"] = [n.removesuffix(".npz") for n in names[1:]]
    (root / "manifest.json").write_text(json.dumps(manifest))
    part = GraspShardDataset(root, "train", queries_per_grasp=0, shard_stride=2)
    assert [p.name for p in part.paths] == [names[2]]
    with pytest.raises(ValueError, match="shard_stride"):
        GraspShardDataset(root, "train", queries_per_grasp=0, shard_stride=0)
    with pytest.raises(FileNotFoundError, match="divisible by 5"):
        GraspShardDataset(root, "train", queries_per_grasp=0, shard_stride=5)
    with pytest.raises(ValueError, match="not a shard name"):
        shard_number("shards/train.npz")
    odd = root / "shards" / "train-extra.npz"  # any name works without a stride
    (root / "shards" / names[1]).rename(odd)
    manifest["splits"]["train"] = ["train-extra"]
    (root / "manifest.json").write_text(json.dumps(manifest))
    assert GraspShardDataset(root, "train", queries_per_grasp=0).paths == [odd]
