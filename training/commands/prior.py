"""``graspfield fit-prior``: ex-post sampling priors of a hand-frame grasping field."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer


def fit_prior(
    checkpoint: Annotated[Path, typer.Option(help="Hand-frame GF checkpoint (.safetensors).")],
    data: Annotated[Path, typer.Option(help="Dataset directory (its train split is used).")],
    out: Annotated[Path, typer.Option(help="Checkpoint to write (may equal --checkpoint).")],
    passes: Annotated[int, typer.Option(min=1, max=32, help="Rotated passes over the data.")] = 2,
    seed: Annotated[int, typer.Option()] = 0,
    temperature: Annotated[float, typer.Option(min=0.05, max=2.0,
                                               help="Scale of the fitted std devs.")] = 1.0,
    threads: Annotated[int, typer.Option(min=1, max=64)] = 2,
) -> None:
    """Fit Gaussians to the training posteriors and sample from them (training/expost.py)."""
    import torch

    from model.checkpoint import load_checkpoint, save_checkpoint
    from training.expost import fit_expost_prior

    torch.set_num_threads(threads)
    loaded = load_checkpoint(checkpoint)
    try:
        stats = fit_expost_prior(loaded.model, data, passes=passes, seed=seed,
                                 temperature=temperature)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    meta = dict(loaded.metadata)
    meta["sampling_prior"] = {"kind": "ex-post gaussian", "data": str(data), "passes": passes,
                              "seed": seed, **stats}
    save_checkpoint(out, loaded.model, meta)
    typer.echo(json.dumps(meta["sampling_prior"], indent=1))
