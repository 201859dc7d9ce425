"""Checkpoint round trip and refusals (format version, hand model hash)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from model.checkpoint import (
    FORMAT_VERSION,
    METADATA_KEY,
    CheckpointError,
    load_checkpoint,
    read_metadata,
    save_checkpoint,
)
from model.config import GF_SCALE, load_config
from model.nets import build_model

HAND_SHA = "a" * 64


@pytest.fixture()
def saved(tmp_path: Path) -> tuple[Path, torch.nn.Module]:
    cfg = load_config("gf-grasp-cpu")
    torch.manual_seed(0)
    net = build_model(cfg).eval()
    path = save_checkpoint(tmp_path / "gf.safetensors", net, {
        "config": cfg, "hand_model": {"name": "open-hand", "sha256": HAND_SHA},
        "dataset_sha256": "b" * 64, "training_steps": 42, "evaluation": {"contact_ratio": 0.9}})
    return path, net


def test_round_trip_same_outputs_and_metadata(saved: tuple[Path, torch.nn.Module]) -> None:
    path, net = saved
    loaded = load_checkpoint(path, expected_hand_sha256=HAND_SHA)
    obj, hand, q = torch.randn(1, 64, 3), torch.randn(1, 64, 3), torch.randn(1, 32, 3)
    with torch.no_grad():
        a = net(obj, hand, q, sample_posterior=False)
        b = loaded.model(obj, hand, q, sample_posterior=False)
    assert all(torch.equal(a[k], b[k]) for k in a)
    meta = loaded.metadata
    assert meta["format_version"] == FORMAT_VERSION == 1
    assert meta["gf_scale"] == GF_SCALE
    assert meta["training_steps"] == 42 and meta["evaluation"] == {"contact_ratio": 0.9}
    assert meta["hand_model"]["sha256"] == HAND_SHA and meta["dataset_sha256"] == "b" * 64
    assert meta["code_version"].startswith("0.")
    assert not loaded.model.training


def test_refuses_other_hand_model(saved: tuple[Path, torch.nn.Module]) -> None:
    path, _ = saved
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(path, expected_hand_sha256="c" * 64)
    assert HAND_SHA in str(err.value) and "c" * 64 in str(err.value)


def test_refuses_other_format_version(saved: tuple[Path, torch.nn.Module], tmp_path: Path) -> None:
    path, _ = saved
    meta = read_metadata(path)
    meta["format_version"] = 2
    bad = tmp_path / "v2.safetensors"
    save_file(load_file(str(path)), str(bad), metadata={METADATA_KEY: json.dumps(meta)})
    with pytest.raises(CheckpointError, match="format_version 2.*reads 1"):
        load_checkpoint(bad)


def test_refuses_foreign_and_mismatched_files(saved: tuple[Path, torch.nn.Module],
                                              tmp_path: Path) -> None:
    path, _ = saved
    foreign = tmp_path / "foreign.safetensors"
    save_file({"w": torch.zeros(2)}, str(foreign))
    with pytest.raises(CheckpointError, match="not a graspfield checkpoint"):
        load_checkpoint(foreign)
    meta = read_metadata(path)
    meta["config"]["model"]["decoder"]["width"] = 64
    wrong = tmp_path / "wrong.safetensors"
    save_file(load_file(str(path)), str(wrong), metadata={METADATA_KEY: json.dumps(meta)})
    with pytest.raises(CheckpointError, match="do not match"):
        load_checkpoint(wrong)


def test_flush_subnormal_weights_keeps_outputs_and_never_makes_nan() -> None:
    """Subnormal effective weights are zeroed (fp32 CPU matmuls slow down ~25x on them,
    measured on gf-grasp-v1 v1.3); outputs stay the same and no row's norm becomes 0."""
    from torch.nn.utils.parametrizations import weight_norm

    from model.checkpoint import flush_subnormal_weights

    torch.manual_seed(0)
    layer = weight_norm(torch.nn.Linear(8, 4))
    plain = torch.nn.Linear(4, 4)
    tiny = torch.finfo(torch.float32).tiny
    with torch.no_grad():
        v = layer.parametrizations.weight.original1
        v[0, :3] = 1e-40 * v[0, :3].sign()  # subnormal entries in a normal row
        layer.parametrizations.weight.original0[2] = 1e-39  # a whole row subnormal
        plain.weight[1, 1] = 3e-41
        net = torch.nn.Sequential(layer, plain)
        x = torch.randn(16, 8)
        before = net(x)
        assert ((layer.weight.abs() < tiny) & (layer.weight != 0)).sum() >= 3 + 8
    assert flush_subnormal_weights(net) >= 3 + 8 + 1
    with torch.no_grad():
        after = net(x)
        w = layer.weight
    assert torch.isfinite(w).all() and torch.isfinite(after).all()
    assert not ((w.abs() < tiny) & (w != 0)).any()
    assert not ((plain.weight.abs() < tiny) & (plain.weight != 0)).any()
    assert torch.allclose(before, after, atol=1e-30, rtol=0)


def test_flush_rescues_a_weight_norm_row_whose_norm_underflows() -> None:
    """A dead unit whose direction row is ~1e-24 (|v|^2 underflows in fp32: 0/0 = NaN) and
    whose gain is subnormal (found in the session-12 run) decodes finite after the flush;
    the other rows are unchanged."""
    from torch.nn.utils.parametrizations import weight_norm

    from model.checkpoint import flush_subnormal_weights

    torch.manual_seed(0)
    lin = weight_norm(torch.nn.Linear(4, 3))
    with torch.no_grad():
        lin.parametrizations.weight.original1[1] = 1.5e-24
        lin.parametrizations.weight.original0[1] = 7.4e-39
    before = lin.weight.detach().clone()
    assert not torch.isfinite(before[1]).all()
    flush_subnormal_weights(lin)
    after = lin.weight.detach()
    assert torch.isfinite(after).all() and torch.equal(after[1], torch.zeros(4))
    assert torch.allclose(after[[0, 2]], before[[0, 2]])
