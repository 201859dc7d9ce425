"""``graspfield eval --task reconstruct`` on fake renders with a tiny checkpoint."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fake_data import write_fake_dataset
from fake_renders import add_fake_renders
from tiny_recon import tiny_config, write_tiny_recon_checkpoint

from training.cli import app
from training.recon_eval import variant_label


def test_variant_labels() -> None:
    cfg = tiny_config()
    assert variant_label(cfg) == "GF"
    cfg["model"]["decoder"]["branches"] = 2
    cfg["losses"]["contact"] = {"weight": 0.1, "start": 0.5}
    assert variant_label(cfg) == "GF-2De+L"
    cfg["losses"]["contact"] = {"weight": 0.1, "start": None}  # never switched on
    cfg["model"]["known_object"] = {"code_dim": 8}
    assert variant_label(cfg) == "GF-2De (known object)"


def test_eval_reconstruct_writes_both_tables(tmp_path: Path) -> None:
    data = add_fake_renders(write_fake_dataset(tmp_path / "data", num_train=2, num_val=2,
                                               queries=512, points=256))
    ckpt = write_tiny_recon_checkpoint(tmp_path / "tiny.safetensors")
    res = CliRunner().invoke(app, ["eval", "--task", "reconstruct", "--data", str(data),
                                   "--split", "val", "--checkpoint", str(ckpt),
                                   "--resolution", "40", "--out", str(tmp_path / "out")])
    assert res.exit_code == 0, res.output
    report = json.loads((tmp_path / "out" / "eval_reconstruct.json").read_text())
    assert report["grasps"] == 2 and report["split"] == "val"
    for key in ("aligned", "unaligned"):
        assert set(report[key]) == {"GF", "GF-MANO", "GF-MANO+R"}
        gf, mano = report[key]["GF"], report[key]["GF-MANO"]
        refined = report[key]["GF-MANO+R"]
        assert gf["count"] + gf["failed"] == 2
        assert gf["hand CD mean cm2"] > 0 and gf["joint error cm"] is None
        assert mano["joint error cm"] > 0 and mano["object CD mean cm2"] is None
        assert refined["count"] == mano["count"] and refined["joint error cm"] > 0
        assert 0.0 <= gf["contact ratio %"] <= 100.0
    # The tiny scene's hand sphere overlaps the object: the refinement takes the fitted hand
    # (mostly) out of it. Depth is the finer measure: the fitted hand's overlap here is one
    # or two 0.5-cm voxels (0.125 cm³ each), so the volume may tie within one voxel.
    refined_a, mano_a = report["aligned"]["GF-MANO+R"], report["aligned"]["GF-MANO"]
    assert refined_a["intersection depth cm"] < mano_a["intersection depth cm"]
    assert refined_a["intersection volume cm3"] <= mano_a["intersection volume cm3"] + 0.125 + 1e-9
    # Alignment minimises the Chamfer distance (scale + translation ICP): never worse here.
    assert (report["aligned"]["GF"]["hand CD mean cm2"]
            <= report["unaligned"]["GF"]["hand CD mean cm2"] + 1e-9)
    # The intersection and contact columns are properties of the prediction: identical.
    assert (report["aligned"]["GF"]["intersection volume cm3"]
            == report["unaligned"]["GF"]["intersection volume cm3"])
    md = (tmp_path / "out" / "eval_reconstruct.md").read_text()
    assert "aligned (paper protocol)" in md and "unaligned" in md and "GF (paper)" in md
    assert report["checkpoints"]["GF"]["task"] == "hand_object_reconstruction"


def test_eval_reconstruct_needs_data(tmp_path: Path) -> None:
    ckpt = write_tiny_recon_checkpoint(tmp_path / "tiny.safetensors", steps=2)
    res = CliRunner().invoke(app, ["eval", "--task", "reconstruct", "--checkpoint", str(ckpt)])
    assert res.exit_code != 0 and "--data" in res.output


@pytest.mark.parametrize("task", ["segment"])
def test_eval_unknown_task(task: str) -> None:
    res = CliRunner().invoke(app, ["eval", "--task", task, "--split", "test", "--data", "x"])
    assert res.exit_code != 0
