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
    gaussian: Annotated[bool, typer.Option(
        help="Fit the ex-post Gaussians (--no-gaussian keeps the checkpoint's).")] = True,
    bank: Annotated[bool, typer.Option(
        help="Also store a grasp bank, which sampling then draws from.")] = False,
    bank_neighbours: Annotated[int, typer.Option(
        min=1, max=1024, help="Bank grasps of the most similar objects a draw screens.")] = 16,
    bank_max_grasps: Annotated[int | None, typer.Option(
        min=1, max=1_000_000, help="Bank at most this many training grasps, evenly spaced over "
        "the split (each costs ~2 KB of checkpoint; default: all).")] = None,
) -> None:
    """Fit the sampling priors of a hand-frame field (training/expost.py): ex-post
    Gaussians over the training posteriors and, with --bank, a grasp bank."""
    import torch

    from model.checkpoint import load_checkpoint, save_checkpoint
    from training.expost import fit_expost_prior, fit_grasp_bank

    if not gaussian and not bank:
        raise typer.BadParameter("nothing to fit: pass --gaussian and/or --bank")
    torch.set_num_threads(threads)
    loaded = load_checkpoint(checkpoint)
    meta = dict(loaded.metadata)
    try:
        if gaussian:
            stats = fit_expost_prior(loaded.model, data, passes=passes, seed=seed,
                                     temperature=temperature)
            meta["sampling_prior"] = {"kind": "ex-post gaussian", "data": str(data),
                                      "passes": passes, "seed": seed, **stats}
        if bank:
            bstats = fit_grasp_bank(loaded.model, data, neighbours=bank_neighbours,
                                    max_grasps=bank_max_grasps, progress=True)
            meta["grasp_bank"] = {"data": str(data), **bstats}
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    save_checkpoint(out, loaded.model, meta)
    typer.echo(json.dumps({k: meta[k] for k in ("sampling_prior", "grasp_bank") if k in meta},
                          indent=1))
