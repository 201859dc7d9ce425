"""``graspfield train``: train a grasping-field VAE or the baseline from a preset.

Single process::

    graspfield train --config gf-grasp-cpu --data DATA --out runs/gf-cpu --bf16
    graspfield train --config gf-grasp-cpu --data DATA --out runs/gf-cpu --resume

Several processes (DDP; gloo on CPU, nccl on GPU) — run this module under ``torchrun``::

    torchrun --nproc-per-node 2 -m training.commands.train \\
        --config gf-grasp-cpu --data DATA --out runs/gf-cpu

(``batch_size`` is global: it is split over the ranks; rank 0 writes the run directory.)
Keep ranks × ``OMP_NUM_THREADS`` ≤ cores on CPU.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
import yaml


def _apply_overrides(config: dict, overrides: list[str]) -> dict:
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep:
            raise typer.BadParameter(f"--set expects KEY=VALUE, got {item!r}")
        node = config
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = yaml.safe_load(raw)
    return config


def train(
    config: Annotated[str, typer.Option(help="Preset name (model/configs) or YAML path.")],
    data: Annotated[Path, typer.Option(help="Dataset directory (docs/DATA_FORMAT.md).")],
    out: Annotated[Path, typer.Option(help="Run directory (checkpoints, metrics.jsonl).")],
    resume: Annotated[bool, typer.Option(help="Continue from OUT/last.*.safetensors.")] = False,
    steps: Annotated[int | None, typer.Option(help="Total optimiser steps (overrides preset).")]
    = None,
    bf16: Annotated[bool, typer.Option(
        help="bfloat16 autocast: 2.5-4x faster on CPUs with AMX or AVX-512 BF16 and on GPUs; "
             "slower than float32 elsewhere (warns).")] = False,
    seed: Annotated[int, typer.Option(help="Seed of weights, data order and noise.")] = 0,
    device: Annotated[str | None, typer.Option(help="cpu or cuda (default: cuda if any).")]
    = None,
    threads: Annotated[int | None, typer.Option(help="torch threads per process.")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override KEY=VALUE, e.g. "
                                                    "train.lr=1e-3 (repeatable).")] = None,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
    stop_at: Annotated[int | None, typer.Option(
        help="Stop after this step (checkpoint written; the schedule stays that of --steps; "
             "--resume continues).")] = None,
) -> None:
    """Train a network; writes OUT/last.safetensors, OUT/best.safetensors, OUT/metrics.jsonl."""
    import torch

    from model.config import load_config
    from training.train import Trainer

    if threads is not None:
        torch.set_num_threads(threads)
    cfg = _apply_overrides(load_config(config), list(set_ or []))
    trainer = Trainer(cfg, data=data, out=out, steps=steps, bf16=bf16, seed=seed, device=device,
                      progress=progress)
    try:
        trainer.fit(resume=resume, stop_at=stop_at)
    finally:
        trainer.close()


if __name__ == "__main__":
    typer.run(train)
