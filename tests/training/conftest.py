"""Fixtures for the training tests: a tiny fake dataset (see fake_data.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fake_data import write_fake_dataset


@pytest.fixture(scope="session")
def fake_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """4 train + 2 val grasps, 4096 query points and 512 surface points each."""
    return write_fake_dataset(tmp_path_factory.mktemp("fake_data"))


TINY_PRESET = """\
inherit_from: default.yaml
model:
  object_dim: 16
  hand_latent_dim: 16
  encoder: {hidden_dim: 16, num_blocks: 2}
  decoder: {width: 32, num_layers: 4, skip_layer: 2, skip_width: 64}
data: {object_points: 64, hand_points: 64, queries_per_grasp: 256, rotate: true, val_grasps: 2}
train: {epochs: null, steps: 8, batch_size: 2, lr: 1.0e-3, log_every: 2, val_every: 4,
        ckpt_every: 3}
"""


@pytest.fixture()
def tiny_preset(tmp_path: Path) -> Path:
    """A YAML preset for a tiny grasp VAE (inherits the bundled default.yaml)."""
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY_PRESET)
    return path
