"""Presets: inheritance, deep merge, the paper and CPU sizes."""

from __future__ import annotations

from pathlib import Path

import pytest

from model.config import deep_merge, list_presets, load_config


def test_presets_exist_and_inherit() -> None:
    assert {"default", "gf-grasp-paper", "gf-grasp-cpu", "baseline-cpu"} <= set(list_presets())
    paper = load_config("gf-grasp-paper")
    assert "inherit_from" not in paper and paper["preset"] == "gf-grasp-paper"
    assert paper["train"]["epochs"] == 1300 and paper["train"]["batch_size"] == 80
    assert paper["train"]["lr"] == pytest.approx(1e-4)
    assert paper["model"]["decoder"]["width"] == 512
    assert paper["losses"]["kl"]["start"] == pytest.approx(1 / 6, abs=1e-6)
    cpu = load_config("gf-grasp-cpu.yaml")
    assert cpu["model"]["decoder"]["width"] == 256
    assert cpu["model"]["decoder"]["num_layers"] == 8  # inherited from default
    assert load_config("baseline-cpu")["model"]["type"] == "baseline"


def test_deep_merge_and_path_loading(tmp_path: Path) -> None:
    merged = deep_merge({"a": {"b": 1, "c": 2}, "d": [1]}, {"a": {"c": 3}, "d": [2]})
    assert merged == {"a": {"b": 1, "c": 3}, "d": [2]}
    (tmp_path / "base.yaml").write_text("x: {y: 1, z: 2}\n")
    (tmp_path / "leaf.yaml").write_text("inherit_from: base.yaml\nx: {z: 5}\n")
    assert load_config(tmp_path / "leaf.yaml")["x"] == {"y": 1, "z": 5}
    (tmp_path / "loop.yaml").write_text("inherit_from: loop.yaml\n")
    with pytest.raises(ValueError, match="circular"):
        load_config(tmp_path / "loop.yaml")
