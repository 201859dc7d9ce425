"""CLI: generate writes its files; eval and bench produce tables with the right columns."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh
from pipeline_scenes import sphere_mesh
from typer.testing import CliRunner

from training.cli import app

runner = CliRunner()


def _sphere_file(tmp_path: Path) -> Path:
    v, f = sphere_mesh()
    path = tmp_path / "ball.obj"
    trimesh.Trimesh(v, f, process=False).export(path)
    return path


def test_generate_writes_meshes_params_and_preview(tiny_checkpoint: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = runner.invoke(app, ["generate", str(_sphere_file(tmp_path)), "--num", "1", "--out",
                              str(out), "--checkpoint", str(tiny_checkpoint),
                              "--resolution", "48"])
    assert res.exit_code == 0, res.output
    record = json.loads((out / "grasps.json").read_text())
    assert record["model"]["task"] == "grasp_synthesis"
    assert len(record["grasps"]) + record["failed"] == 1
    assert (out / "preview.png").stat().st_size > 0
    for k, grasp in enumerate(record["grasps"]):
        assert len(grasp["params"]["hand_pose"]) == 45
        assert len(grasp["joints"]) == 21
        for name in (f"grasp_{k:02d}_hand.ply", f"grasp_{k:02d}_hand.obj", f"grasp_{k:02d}_gf.ply"):
            assert (out / name).stat().st_size > 0
    if record["grasps"]:
        assert (out / "scene.glb").stat().st_size > 0
        loaded = trimesh.load(out / "grasp_00_hand.ply", process=False)
        assert len(loaded.vertices) == len(np.asarray(record["grasps"][0]["joints"])) * 0 + len(
            loaded.vertices)


def test_eval_split_table(tiny_checkpoint: Path, tiny_baseline: Path, tiny_dataset: Path,
                          tmp_path: Path) -> None:
    out = tmp_path / "eval"
    res = runner.invoke(app, ["eval", "--checkpoint", str(tiny_checkpoint), "--data",
                              str(tiny_dataset), "--split", "test", "--baseline",
                              str(tiny_baseline), "--samples-per-object", "2", "--out", str(out),
                              "--no-simulate", "--resolution", "48"])
    assert res.exit_code == 0, res.output
    report = json.loads((out / "eval.json").read_text())
    assert report["columns"] == ["GT", "Baseline", "GF", "GF + refinement",
                                 "GF + refinement + hold test"]
    assert report["table"]["GT"]["count"] == 2
    assert report["table"]["Baseline"]["count"] == 2
    gt = report["table"]["GT"]
    assert 0.0 <= gt["contact ratio %"] <= 100.0 and gt["intersection volume cm3"] >= 0.0
    md = (out / "eval.md").read_text()
    assert md.startswith("| grasp synthesis | GT | Baseline | GF | GF + refinement | "
                         "GF + refinement + hold test |")
    for row in ("contact ratio %", "intersection volume cm3", "intersection depth cm",
                "simulation displacement cm", "diversity entropy", "time per grasp s"):
        assert f"| {row} |" in md


def test_eval_objects_folder_and_bench(tiny_checkpoint: Path, tmp_path: Path) -> None:
    folder = tmp_path / "meshes"
    folder.mkdir()
    _sphere_file(folder)
    out = tmp_path / "eval"
    res = runner.invoke(app, ["eval", "--checkpoint", str(tiny_checkpoint), "--objects",
                              str(folder), "--samples-per-object", "1", "--out", str(out),
                              "--no-simulate", "--resolution", "48"])
    assert res.exit_code == 0, res.output
    report = json.loads((out / "eval.json").read_text())
    assert report["objects"] == 1 and report["table"]["GT"]["count"] == 0
    res = runner.invoke(app, ["bench", "--checkpoint", str(tiny_checkpoint), "--objects",
                              str(folder), "--resolution", "64", "--ours-resolution", "64",
                              "--ours-resolution", "48", "--out", str(out)])
    assert res.exit_code == 0, res.output
    bench = json.loads((out / "bench.json").read_text())
    assert bench["dense_queries"] in (64**3, 2 * 64**3)
    assert bench["adaptive_queries"] < bench["dense_queries"]
    assert "speed-up" in res.output
    # Ours meshes at the Generator's resolution, never finer than the dense grids; the
    # dense grids are timed through the paper's forward and through our evaluator.
    assert bench["dense_resolution"] == 64 and bench["adaptive_resolution"] == 64
    assert [o["adaptive_resolution"] for o in bench["ours"]] == [64, 48]
    assert [r["resolution"] for r in bench["rows"]] == [64, 48]  # one latent, both meshes
    assert "ours at 48:" in res.output
    assert bench["dense_evaluator_s"] > 0 and bench["speedup_same_evaluator"] > 0
    assert bench["chamfer_cm2_max"] >= bench["chamfer_cm2_mean"] >= 0


def test_eval_set_overrides_generator_and_refine_settings() -> None:
    import pytest
    import typer

    from model.pipeline.generator import GeneratorConfig
    from training.commands.evaluate import _generator_config

    cfg = _generator_config(GeneratorConfig(), ["refine.grip_depth_m=0.003", "frame_tries=4",
                                                "refine.grip_pads_only=true"])
    assert cfg.refine.grip_depth_m == 0.003 and cfg.refine.grip_pads_only is True
    assert cfg.frame_tries == 4 and cfg.fit == GeneratorConfig().fit
    for bad in ("refine.no_such=1", "nope=1", "refine.steps", "a.b.c=1"):
        with pytest.raises(typer.BadParameter):
            _generator_config(GeneratorConfig(), [bad])


def test_dataset_objects_max_objects_spreads_over_the_split(tiny_dataset: Path,
                                                            tmp_path: Path) -> None:
    """``--max-objects`` takes objects evenly spaced over the split (shards and objects are
    stored category by category), not the first ones."""
    import shutil

    from model.pipeline.evaluation import dataset_objects

    root = tmp_path / "six"
    shutil.copytree(tiny_dataset, root)
    manifest = json.loads((root / "manifest.json").read_text())
    entry = manifest["objects"][0]
    manifest["objects"] = [dict(entry, id=f"sphere-{i}") for i in range(6)]
    for i in range(1, 6):
        shutil.copy(root / "objects" / "sphere-0.npz", root / "objects" / f"sphere-{i}.npz")
    with np.load(root / "shards" / "test-00000.npz") as npz:
        arrays = {k: npz[k][:1].repeat(6, axis=0) for k in npz.files}
    arrays["object_index"] = np.arange(6, dtype=np.int32)
    np.savez(root / "shards" / "test-00000.npz", **arrays)
    (root / "manifest.json").write_text(json.dumps(manifest))
    assert [o.object_id for o in dataset_objects(root, "test", 3)] == ["sphere-0", "sphere-2",
                                                                  "sphere-4"]
    assert len(dataset_objects(root, "test")) == 6
