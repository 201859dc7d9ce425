"""Image reconstruction training: dataset frame and augmentation, trainer kind gf_image."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fake_data import write_fake_dataset
from fake_renders import add_fake_renders

from model.checkpoint import load_checkpoint
from model.config import GF_SCALE, load_config
from model.nets.image import ImageGraspField
from training.image_dataset import ImageGraspDataset
from training.train import Trainer


@pytest.fixture(scope="module")
def render_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = write_fake_dataset(tmp_path_factory.mktemp("fake_renders"), num_train=4, num_val=2,
                              queries=2048, points=256)
    return add_fake_renders(root, views=2, size=64)


def tiny_image_config(**losses: dict) -> dict:
    cfg = load_config("gf-recon-cpu")
    cfg["model"]["image_dim"] = 16
    cfg["model"]["image_encoder"] = {"base_width": 4}
    cfg["model"]["decoder"] = {"branches": 1, "width": 32, "num_layers": 4, "skip_layer": 2,
                               "skip_width": 96, "fourier_bands": 2, "dropout": 0.0}
    cfg["data"].update(image_size=32, queries_per_grasp=128, object_points=64, val_grasps=2)
    cfg["train"].update(steps=6, batch_size=2, log_every=1, val_every=3, ckpt_every=2)
    cfg["losses"].update(losses)
    return cfg


def test_items_are_in_the_hand_root_camera_frame(render_dataset: Path) -> None:
    ds = ImageGraspDataset(render_dataset, "train", image_size=32, queries_per_grasp=256,
                           object_points=64)
    item = ds[1]
    assert item["image"].shape == (3, 32, 32) and item["image"].dtype == torch.float32
    assert 0.0 <= float(item["image"].min()) and float(item["image"].max()) <= 1.0
    assert torch.allclose(item["hand_joints"][0], torch.zeros(3), atol=1e-6)  # root at origin
    # The fake object is a sphere at the world origin: in the item's frame its centre is
    # R (0 - wrist) * GF_SCALE, and the stored object SDF is |q - c| - r there.
    rot = item["cam_rotation"].double()
    centre = -(rot @ item["wrist_world"].double()) * GF_SCALE
    dist = (item["query_points"].double() - centre).norm(dim=1)
    radius = dist - item["object_sdf"].double()
    assert float(radius.std()) < 2e-3 * GF_SCALE  # float16 storage
    assert torch.allclose(rot @ rot.T, torch.eye(3, dtype=torch.float64), atol=1e-5)
    assert item["hand_part"].dtype == torch.int64 and int(item["hand_part"].min()) >= -1
    assert item["object_points"].shape == (64, 3)


def test_augmentation_is_seeded_and_changes_with_the_epoch(render_dataset: Path) -> None:
    kw = {"image_size": 32, "queries_per_grasp": 64, "object_points": 32, "seed": 5}
    a = ImageGraspDataset(render_dataset, "train", augment=True, **kw)
    b = ImageGraspDataset(render_dataset, "train", augment=True, **kw)
    plain = ImageGraspDataset(render_dataset, "train", augment=False, **kw)
    assert torch.equal(a[0]["image"], b[0]["image"])
    assert torch.equal(a[0]["query_points"], b[0]["query_points"])
    a.set_epoch(1)
    assert not torch.equal(a[0]["image"], b[0]["image"])
    assert int(plain[0]["view"]) == 0
    # The plain crop is the 1.3x square around the projected points; jitter moves it.
    box = plain[0]["crop_box"]
    assert float(box[2] - box[0]) == pytest.approx(float(box[3] - box[1]), rel=1e-5)
    views = {int(a[i]["view"]) for i in range(len(a)) for a.epoch in range(4)}
    assert views == {0, 1}


def test_trainer_trains_the_image_field_and_switches_on_plus_l(render_dataset: Path,
                                                               tmp_path: Path) -> None:
    cfg = tiny_image_config(penetration={"weight": 1.0, "start": 0.5},
                            contact={"weight": 0.1, "start": 0.5, "alpha": 0.005})
    trainer = Trainer(cfg, render_dataset, tmp_path / "run", progress=False, device="cpu")
    record = trainer.fit()
    assert record["step"] == 6
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    train = [r for r in lines if "loss" in r and "event" not in r]
    assert [r["w_penetration"] for r in train] == [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]
    assert [r["w_mask"] for r in train] == [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]
    assert all("penetration" in r and "contact" in r for r in train[3:])
    assert all(np.isfinite(r["loss"]) and r["kl"] == 0.0 for r in train)
    val = [r for r in lines if r.get("event") == "val"]
    assert len(val) == 2 and all(r["val_loss"] > 0 for r in val)
    loaded = load_checkpoint(tmp_path / "run" / "last.safetensors")
    assert isinstance(loaded.model, ImageGraspField) and loaded.metadata["training_steps"] == 6
    saved = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())
    assert saved["model"]["type"] == "gf_image"


def test_image_training_resumes_bit_exact(render_dataset: Path, tmp_path: Path) -> None:
    cfg = tiny_image_config()
    full = Trainer(cfg, render_dataset, tmp_path / "full", progress=False, device="cpu")
    full.fit()
    first = Trainer(cfg, render_dataset, tmp_path / "split", progress=False, device="cpu")
    first.fit(stop_at=3)
    second = Trainer(cfg, render_dataset, tmp_path / "split", progress=False, device="cpu")
    second.fit(resume=True)
    a = full.net.state_dict()
    b = second.net.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_two_branch_and_known_object_variants_train(render_dataset: Path, tmp_path: Path) -> None:
    for name, extra in (("2de", {"branches": 2}), ("ko", None)):
        cfg = tiny_image_config()
        cfg["train"].update(steps=2, val_every=2)
        if extra:
            cfg["model"]["decoder"].update(extra)
        else:
            cfg["model"]["known_object"] = {"code_dim": 8, "hidden_dim": 8, "num_blocks": 2}
        record = Trainer(cfg, render_dataset, tmp_path / name, progress=False,
                         device="cpu").fit()
        assert record["step"] == 2 and np.isfinite(record["val_loss"])


def test_image_splits_train_on_the_configured_shard_stride(tmp_path: Path) -> None:
    from training.image_dataset import image_splits

    root = add_fake_renders(write_fake_dataset(tmp_path / "d", num_train=4, num_val=2,
                                               queries=256, points=64, grasps_per_shard=1),
                            views=1, size=32)
    cfg = tiny_image_config()
    full, val = image_splits(cfg, root, seed=0)
    cfg["data"]["train_shard_stride"] = 2
    strided, val2 = image_splits(cfg, root, seed=0)
    assert [p.name for p in full.paths] == [f"train-{i:05d}.npz" for i in range(4)]
    assert [p.name for p in strided.paths] == ["train-00000.npz", "train-00002.npz"]
    assert len(strided) == 2 and strided[1]["image"].shape == (3, 32, 32)
    assert val is not None and val2 is not None and val2.paths == val.paths  # val untouched
