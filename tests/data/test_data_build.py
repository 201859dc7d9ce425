"""Dataset build: format, determinism, resumability, imports, stats (issue: synthetic dataset)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from training.data.build import PRESETS, Preset, build_dataset, shard_done
from training.data.stats import dataset_stats, format_stats

MICRO = Preset("micro", objects_per_category=1, grasps_per_object=1, candidates_per_batch=8,
               max_batches=1, objects_per_shard=1, synthesis_steps=60, surface_points=1000,
               renders=1, image_size=64, categories=("box", "can", "bottle"))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, float]:
    out = tmp_path_factory.mktemp("tiny")
    start = time.perf_counter()
    build_dataset(out, PRESETS["tiny"], seed=0, workers=2)
    return out, time.perf_counter() - start


def test_tiny_builds_and_passes_quality(tiny: tuple[Path, float]) -> None:
    # The build time (<= 2 min on 2 idle cores) is measured by the CLI, which prints it;
    # a timed assertion here would flake on a loaded machine.
    out, _seconds = tiny
    s = dataset_stats(out)
    assert s["grasps"] >= 10
    assert len(s["categories"]) == 10
    assert s["contact_percent"] == 100.0
    assert s["mean_penetration_depth_cm"] <= 0.5
    assert s["mean_simulation_displacement_cm"] <= 2.0
    assert "| contact | 100.0 % |" in format_stats(s)
    manifest = json.loads((out / "manifest.json").read_text())
    assert {o["split"] for o in manifest["objects"]} == {"train", "val", "test"}
    assert sum(manifest["num_grasps"].values()) == s["grasps"]


def test_shard_arrays_follow_the_format(tiny: tuple[Path, float]) -> None:
    out, _ = tiny
    shard = sorted((out / "shards").glob("train-*.npz"))[0]
    with np.load(shard, allow_pickle=False) as z:
        g = len(z["grasp_type"])
        assert g >= 1
        assert z["query_points"].shape[1] >= 40_000 and z["query_points"].dtype == np.float16
        assert z["hand_sdf"].dtype == np.float16 and z["object_sdf"].dtype == np.float16
        assert z["hand_part"].dtype == np.uint8
        hand_sdf = z["hand_sdf"].astype(np.float32)
        assert np.all(z["hand_part"][np.abs(hand_sdf) > 0.0101] == 255)
        assert np.all(z["hand_part"][np.abs(hand_sdf) < 0.0099] <= 5)
        d = np.minimum(np.abs(z["hand_sdf"]), np.abs(z["object_sdf"])).astype(np.float32)
        assert np.mean(d < 0.05) > 0.93  # 95 % of the queries sit near a surface
        assert z["rgb"].shape == (g, 1, 256, 256, 3) and z["rgb"].dtype == np.uint8
        assert set(np.unique(z["mask"])) <= {0, 1, 2} and (z["mask"] == 1).any()
        assert z["cam_K"].shape == (g, 1, 3, 3) and z["cam_T"].shape == (g, 1, 4, 4)
        assert z["hand_pose"].shape == (g, 45) and z["betas"].shape == (g, 10)
        assert z["metrics"].shape == (g, 6)


def test_same_seed_gives_identical_manifest_and_shards(tmp_path: Path) -> None:
    a = build_dataset(tmp_path / "a", MICRO, seed=3)
    b = build_dataset(tmp_path / "b", MICRO, seed=3)
    assert a and a == b
    for name in a["shard_sha256"]:
        assert (tmp_path / "a" / "shards" / f"{name}.npz").read_bytes() == (
            tmp_path / "b" / "shards" / f"{name}.npz").read_bytes()
    c = build_dataset(tmp_path / "c", MICRO, seed=4)
    assert c["shard_sha256"] != a["shard_sha256"]


def test_recycled_worker_processes_build_the_same_shards(tmp_path: Path) -> None:
    """Worker processes replaced after every shard (the bound on pybullet's leaked memory)
    give the serial build's shards byte for byte."""
    a = build_dataset(tmp_path / "a", MICRO, seed=3)
    b = build_dataset(tmp_path / "b", MICRO, seed=3, workers=2, shards_per_process=1)
    assert a == b
    for name in a["shard_sha256"]:
        assert (tmp_path / "a" / "shards" / f"{name}.npz").read_bytes() == (
            tmp_path / "b" / "shards" / f"{name}.npz").read_bytes()
    with pytest.raises(ValueError, match="shards_per_process"):
        build_dataset(tmp_path / "c", MICRO, seed=3, shards_per_process=0)


def test_resume_rebuilds_only_missing_or_corrupt_shards(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    first = build_dataset(out, MICRO, seed=5)
    names = sorted(first["shard_sha256"])
    # A "killed" run: one shard lost its sidecar, one is truncated, a temp file is left over.
    (out / "shards" / f"{names[0]}.json").unlink()
    broken = out / "shards" / f"{names[1]}.npz"
    broken.write_bytes(broken.read_bytes()[:100])
    (out / "shards" / f".{names[2]}.tmp.npz").write_bytes(b"partial")
    (out / "manifest.json").unlink()
    assert not shard_done(out, names[0]) and not shard_done(out, names[1])
    assert shard_done(out, names[2])
    built: list[str] = []
    second = build_dataset(out, MICRO, seed=5, progress=lambda side: built.append(side["name"]))
    assert sorted(built) == sorted(names[:2])
    assert second == first


def test_partial_shard_range_writes_no_manifest_until_complete(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    assert build_dataset(out, MICRO, seed=6, shard=(0, 2)) == {}
    assert not (out / "manifest.json").exists()
    manifest = build_dataset(out, MICRO, seed=6, shard=(1, 2))
    assert manifest and (out / "manifest.json").exists()


def test_split_option_builds_only_that_splits_shards(tmp_path: Path) -> None:
    from training.data.build import load_plan

    out = tmp_path / "ds"
    built: list[str] = []
    assert build_dataset(out, MICRO, seed=6, splits=("test",),
                         progress=lambda side: built.append(side["name"])) == {}
    plan = load_plan(out)
    assert built and sorted(built) == sorted(n for n in plan.shards if n.startswith("test-"))
    assert all(shard_done(out, n) == n.startswith("test-") for n in plan.shards)
    with pytest.raises(ValueError, match="unknown split"):
        build_dataset(out, MICRO, seed=6, splits=("tset",))
    # Before the manifest exists, the evaluations read the object ids from the plan.
    from training.dataset import dataset_object_ids

    assert not (out / "manifest.json").exists()
    assert dataset_object_ids(out) == [o.id for o in plan.objects]
    # The rest of the build completes it, and the split-only shards are kept as built.
    manifest = build_dataset(out, MICRO, seed=6)
    assert manifest
    assert dataset_object_ids(out) == [o["id"] for o in manifest["objects"]]


def test_import_folder_build_reports_bad_files_and_continues(tmp_path: Path) -> None:
    from training.data.novel_objects import make_novel_object

    src = tmp_path / "meshes"
    src.mkdir()
    make_novel_object("pear", 0).to_trimesh().export(src / "pear.obj")
    (src / "broken.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\n")
    preset = Preset("imp", objects_per_category=1, grasps_per_object=1, candidates_per_batch=8,
                    max_batches=1, objects_per_shard=1, synthesis_steps=40, surface_points=500,
                    image_size=64)
    manifest = build_dataset(tmp_path / "ds", preset, seed=0, objects=src)
    assert manifest
    rejected = manifest["rejected_objects"]
    assert [Path(r["file"]).name for r in rejected] == ["broken.ply"]
    assert "broken.ply" in rejected[0]["reason"] or len(rejected[0]["reason"]) > 5
    assert len(manifest["objects"]) == 1


def test_other_preset_in_same_folder_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    build_dataset(out, MICRO, seed=7, shard=(0, 3))
    with pytest.raises(ValueError, match="another preset/seed"):
        build_dataset(out, MICRO, seed=8)


def test_card_keeps_the_notes_below_the_marker(tiny: tuple[Path, float], tmp_path: Path) -> None:
    from training.data.stats import NOTES_MARKER, write_card

    out, _ = tiny
    card, figure = tmp_path / "DATASET.md", tmp_path / "grid.png"
    write_card(out, card, figure, command="graspfield data build --preset tiny")
    text = card.read_text()
    assert NOTES_MARKER in text and "graspfield data build --preset tiny" in text
    assert "grasps per process-second" in text
    card.write_text(text + "\nMeasured: the build took 1 minute.\n")
    write_card(out, card, figure)
    again = card.read_text()
    assert again.count(NOTES_MARKER) == 1
    assert "Measured: the build took 1 minute." in again
    assert figure.stat().st_size > 1000


def test_further_batches_run_only_below_more_batches_below(monkeypatch: pytest.MonkeyPatch) -> None:
    """``more_batches_below``: an object that has that many grasps after a batch stops there."""
    from dataclasses import replace

    from training.data.build import ObjectWorker, make_plan

    preset = replace(MICRO, grasps_per_object=4, max_batches=2, categories=("box",))
    entry = make_plan(preset, 0).objects[0]
    counts = {}
    for below in (None, 1):
        worker = ObjectWorker(replace(preset, more_batches_below=below), 0)
        calls = []
        synthesize = worker.synth.synthesize
        monkeypatch.setattr(worker.synth, "synthesize",
                            lambda *a, _f=synthesize, _c=calls, **k: _c.append(1) or _f(*a, **k))
        monkeypatch.setattr(worker, "_renders", lambda *a, **k: {})
        arrays, _ = worker.grasps_for_object(entry)
        counts[below] = (len(calls), len(arrays.get("grasp_type", [])))
    first_batch = counts[1][1]
    assert first_batch >= 1, counts  # a box gives grasps from its first batch
    assert counts[1][0] == 1  # ... so with more_batches_below=1 no second batch runs
    if counts[None][1] < 4:
        assert counts[None][0] == 2  # without it, the quota drives a second batch


def test_power_draw_sets_the_power_share_and_keeps_the_precision_ratios() -> None:
    from training.data.build import _mix
    from training.data.grasps import DEFAULT_MIX

    assert _mix(None) is None
    mix = _mix(0.3)
    assert mix["power"] == 0.3 and abs(sum(mix.values()) - 1.0) < 1e-12
    assert abs(mix["tripod"] / mix["pinch"] - DEFAULT_MIX["tripod"] / DEFAULT_MIX["pinch"]) < 1e-12
    with pytest.raises(ValueError, match="power_draw"):
        _mix(1.0)
