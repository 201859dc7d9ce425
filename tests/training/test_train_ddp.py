"""DDP on CPU: ``torchrun --nproc-per-node 2`` (gloo) keeps both ranks' weights identical."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from model.checkpoint import load_checkpoint

REPO = Path(__file__).resolve().parents[2]


def test_torchrun_two_ranks_in_sync(fake_dataset: Path, tiny_preset: Path,
                                    tmp_path: Path) -> None:
    torchrun = Path(sys.executable).with_name("torchrun")
    if not torchrun.exists():
        pytest.skip("torchrun not installed next to the interpreter")
    env = {**os.environ, "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "ddp"
    cmd = [str(torchrun), "--standalone", "--nproc-per-node", "2", "-m",
           "training.commands.train", "--config", str(tiny_preset), "--data", str(fake_dataset),
           "--out", str(out), "--steps", "4", "--threads", "1", "--no-progress"]
    res = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]
    end = [json.loads(x) for x in (out / "metrics.jsonl").open() if '"end"' in x][-1]
    assert end["step"] == 4
    assert end["rank_max_weight_diff"] == 0.0  # all-gathered weights of both ranks
    assert load_checkpoint(out / "last.safetensors").metadata["training_steps"] == 4
