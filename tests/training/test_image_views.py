"""Extra views per grasp (``graspfield data add-views``) and the image dataset drawing them."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fake_data import write_fake_dataset
from fake_renders import add_fake_renders

from model.config import GF_SCALE
from model.pipeline.image_io import project_points
from training.data.views import add_views, grasp_ranks, view_count, views_done, views_path
from training.dataset import read_shard
from training.image_dataset import ImageGraspDataset


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = write_fake_dataset(tmp_path_factory.mktemp("views"), num_train=3, num_val=1,
                              queries=512, points=256, grasps_per_shard=2)
    return add_fake_renders(root, views=1, size=64)


def test_grasp_ranks_count_per_object() -> None:
    assert grasp_ranks(np.array([3, 3, 5, 3, 5])).tolist() == [0, 1, 0, 2, 1]


def test_add_views_writes_resumable_deterministic_side_files(rendered: Path,
                                                             tmp_path: Path) -> None:
    written = add_views(rendered, views=2)
    assert [w["shard"] for w in written] == ["train-00000", "train-00001"]
    side = read_shard(views_path(rendered, "train-00000"), ("rgb", "cam_K", "cam_T"))
    assert isinstance(side["rgb"], np.memmap)  # stored uncompressed
    assert side["rgb"].shape == (2, 2, 64, 64, 3) and side["cam_T"].shape == (2, 2, 4, 4)
    assert views_done(rendered, "train-00000", 2) and view_count(rendered, "train-00001") == 2
    assert not views_done(rendered, "val-00000")  # only train by default
    assert add_views(rendered, views=2) == []  # complete shards are skipped
    meta = json.loads(views_path(rendered, "train-00000").with_suffix(".json").read_text())
    assert meta["views"] == 2 and meta["grasps"] == 2

    # Each view shows the grasp: the sphere (objects/sphere.npz, at the world origin)
    # projects onto rendered pixels, and the hand and object cover part of the image.
    for g in range(2):
        for v in range(2):
            rgb = np.asarray(side["rgb"][g, v])
            u, w = np.round(project_points(np.zeros((1, 3)), side["cam_K"][g, v],
                                           side["cam_T"][g, v])[0]).astype(int)
            background = rgb[0, 0]
            assert 0 <= u < 64 and 0 <= w < 64 and (rgb[w, u] != background).any()
            foreground = (rgb != background).any(axis=2).mean()
            assert 0.01 < foreground < 0.9

    # Deterministic, and the first V views of a 2V build are the V build's.
    other = tmp_path / "copy"
    shutil.copytree(rendered, other, ignore=shutil.ignore_patterns("views"))
    add_views(other, views=1, splits=("train",))
    one = read_shard(views_path(other, "train-00000"), ("rgb", "cam_T"))
    np.testing.assert_array_equal(one["rgb"][:, 0], side["rgb"][:, 0])
    np.testing.assert_array_equal(one["cam_T"][:, 0], side["cam_T"][:, 0])
    assert not views_done(other, "train-00000", 2)
    add_views(other, views=2)  # a different count re-renders
    np.testing.assert_array_equal(read_shard(views_path(other, "train-00000"), ("rgb",))["rgb"],
                                  side["rgb"])


def test_add_views_refuses_bad_arguments(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        add_views(tmp_path, views=2)
    with pytest.raises(ValueError):
        add_views(tmp_path, views=0)
    with pytest.raises(ValueError, match="shard_stride"):
        add_views(tmp_path, views=2, shard_stride=0)


def test_add_views_shard_stride_renders_only_the_strided_shards(rendered: Path,
                                                                tmp_path: Path) -> None:
    other = tmp_path / "copy"
    shutil.copytree(rendered, other, ignore=shutil.ignore_patterns("views"))
    written = add_views(other, views=1, shard_stride=2)
    assert [w["shard"] for w in written] == ["train-00000"]
    assert views_done(other, "train-00000", 1) and not views_done(other, "train-00001")


def test_dataset_draws_extra_views_in_their_own_camera_frame(rendered: Path) -> None:
    add_views(rendered, views=2)
    ds = ImageGraspDataset(rendered, "train", image_size=32, queries_per_grasp=256,
                           object_points=64, augment=True)
    assert ds.num_extra_views == 2
    seen: set[int] = set()
    for epoch in range(6):
        ds.set_epoch(epoch)
        for i in range(len(ds)):
            item = ds[i]
            view = int(item["view"])
            seen.add(view)
            s, g = ds.index[i]
            cams, local = ds.view_arrays(s, view)
            expected = torch.from_numpy(np.array(cams["cam_T"][g][local][:3, :3],
                                                   dtype=np.float32))
            assert torch.allclose(item["cam_rotation"], expected)
            # The fake object is a sphere at the world origin (as in test_train_image).
            rot = item["cam_rotation"].double()
            centre = -(rot @ item["wrist_world"].double()) * GF_SCALE
            radius = (item["query_points"].double() - centre).norm(dim=1) - item["object_sdf"]
            assert float(radius.std()) < 2e-3 * GF_SCALE
    assert seen == {0, 1, 2}  # the shard's render and both extra views
    plain = ImageGraspDataset(rendered, "train", image_size=32, queries_per_grasp=256,
                              object_points=64, augment=False)
    assert plain.num_extra_views == 0 and {int(plain[i]["view"]) for i in range(3)} == {0}
    off = ImageGraspDataset(rendered, "train", image_size=32, queries_per_grasp=256,
                            object_points=64, augment=True, extra_views=False)
    assert off.num_extra_views == 0


def test_trainer_supervises_the_joint_head_on_extra_views(rendered: Path, tmp_path: Path) -> None:
    """The bundled preset's ingredients together: extra views, no other-mesh mask, a joint
    head whose loss the trainer logs; then the field check reads the checkpoint."""
    from model.config import load_config
    from training.train import Trainer

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
    from recon_field_check import field_check

    add_views(rendered, views=2)
    cfg = load_config("gf-recon-cpu-views")
    assert cfg["model"]["joint_head"] and cfg["data"]["extra_views"]
    assert cfg["losses"]["mask_other_mesh"] is False
    cfg["model"].update(image_dim=16, image_encoder={"base_width": 4}, joint_head={"hidden": 8})
    cfg["model"]["decoder"] = {"branches": 1, "width": 32, "num_layers": 4, "skip_layer": 2,
                               "skip_width": 96, "fourier_bands": 2, "dropout": 0.0}
    cfg["data"].update(image_size=32, queries_per_grasp=64, object_points=32, val_grasps=1)
    cfg["train"].update(steps=3, batch_size=2, log_every=1, val_every=3, ckpt_every=3)
    trainer = Trainer(cfg, rendered, tmp_path / "run", progress=False, device="cpu")
    assert trainer.train_set.num_extra_views == 2
    trainer.fit()
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    train = [r for r in lines if "loss" in r and "event" not in r]
    assert len(train) == 3 and all(r["w_mask"] == 0.0 for r in train)
    # joints_m: mean joint distance in metres (hand-root frame; the fake joints are all at
    # the root, so the head's error is its output's size)
    assert all(np.isfinite(r["joints_m"]) and r["joints_m"] >= 0 for r in train)
    report = field_check(tmp_path / "run" / "last.safetensors", rendered, split="val",
                         grasps=1, queries=128)
    for key in ("hand", "object"):
        assert set(report[key]) == {"images_with_inside", "iou", "sign_acc", "true_inside",
                                    "pred_inside"}
        assert 0.0 <= report[key]["sign_acc"] <= 1.0
        assert report[key]["true_inside"] > 0  # the fake hand and sphere contain queries


def test_add_views_command(rendered: Path) -> None:
    from typer.testing import CliRunner

    from training.cli import app

    result = CliRunner().invoke(app, ["data", "add-views", str(rendered), "--views", "2",
                                      "--split", "val"])
    assert result.exit_code == 0, result.output
    assert "wrote 1 side files" in result.output and views_done(rendered, "val-00000", 2)
    again = CliRunner().invoke(app, ["data", "add-views", str(rendered), "--views", "2",
                                     "--split", "val"])
    assert again.exit_code == 0 and "wrote 0 side files" in again.output
    bad = CliRunner().invoke(app, ["data", "add-views", str(rendered.parent / "nothing")])
    assert bad.exit_code == 2


def test_object_inside_fraction_oversamples_inside_queries(rendered: Path) -> None:
    kw = {"image_size": 32, "queries_per_grasp": 400, "object_points": 32, "augment": True}
    uniform = ImageGraspDataset(rendered, "train", **kw)
    inside = ImageGraspDataset(rendered, "train", object_inside_fraction=0.5, **kw)
    share_u = np.mean([float((uniform[i]["object_sdf"] < 0).float().mean()) for i in range(3)])
    share_i = np.mean([float((inside[i]["object_sdf"] < 0).float().mean()) for i in range(3)])
    assert share_i >= 0.5 and share_i > share_u + 0.2
    item = inside[0]
    assert item["query_points"].shape == (400, 3)
    # the same seeded draw twice
    assert torch.equal(inside[0]["query_points"], item["query_points"])
    with pytest.raises(ValueError):
        ImageGraspDataset(rendered, "train", object_inside_fraction=1.0, **kw)


def test_far_fraction_adds_queries_outside_the_stored_query_box(rendered: Path) -> None:
    kw = {"image_size": 32, "queries_per_grasp": 400, "object_points": 32, "augment": True}
    plain = ImageGraspDataset(rendered, "train", **kw)
    far = ImageGraspDataset(rendered, "train", far_fraction=0.25, **kw)
    pad = 0.045 * GF_SCALE
    for i in range(2):
        item = far[i]
        assert item["query_points"].shape == (400, 3) and item["hand_part"].shape == (400,)
        # a far query's two targets are the same lower bound; stored queries never tie
        tied = item["hand_sdf"] == item["object_sdf"]
        assert int(tied.sum()) == 100
        assert int((plain[i]["hand_sdf"] == plain[i]["object_sdf"]).sum()) == 0
        assert torch.all(item["hand_sdf"][tied] >= pad - 1e-5)
        assert torch.all(item["hand_part"][tied] == -1)
        assert float(item["query_points"][tied].abs().max()) <= 0.26 * GF_SCALE + 1e-5
    # seeded: the same draw twice; validation (no augmentation) adds none
    assert torch.equal(far[0]["query_points"], far[0]["query_points"])
    plain_val = ImageGraspDataset(rendered, "train", **{**kw, "augment": False})
    far_val = ImageGraspDataset(rendered, "train", far_fraction=0.25, **{**kw, "augment": False})
    assert torch.equal(far_val[0]["query_points"], plain_val[0]["query_points"])
    with pytest.raises(ValueError):
        ImageGraspDataset(rendered, "train", far_fraction=1.0, **kw)
    with pytest.raises(ValueError):
        ImageGraspDataset(rendered, "train", far_margin_m=0.3, **kw)


def test_far_queries_lie_outside_the_padded_surface_box(rendered: Path) -> None:
    ds = ImageGraspDataset(rendered, "train", image_size=32, queries_per_grasp=64,
                           object_points=32, far_fraction=0.5)
    rng = np.random.default_rng(0)
    surface = rng.uniform(-0.1, 0.2, size=(500, 3))
    points, bound = ds.far_queries(surface, 300, rng)
    assert points.shape == (300, 3) and bound.shape == (300,)
    lo, hi = surface.min(0), surface.max(0)
    pad = 0.045 * GF_SCALE
    assert np.all(np.any((points < lo - pad) | (points > hi + pad), axis=1))
    assert np.all(np.abs(points) <= 0.26 * GF_SCALE)
    # the bound is the distance to the box: at least the padding, at most the true distance
    nearest = np.linalg.norm(points[:, None] - surface[None], axis=2).min(1)
    assert np.all(bound >= pad - 1e-6) and np.all(bound <= nearest + 1e-6)
    # a box that fills the cube leaves nothing to draw, within the bounded rounds
    none, _ = ds.far_queries(np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]]), 10, rng)
    assert none.shape == (0, 3)
