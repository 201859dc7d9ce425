"""``graspfield eval-field``: field-level figures of a GF checkpoint (model card)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer


def field_eval(
    checkpoint: Annotated[Path, typer.Option(help="GF-VAE checkpoint (.safetensors).")],
    data: Annotated[Path, typer.Option(help="Dataset directory.")],
    split: Annotated[str, typer.Option(help="train | val | test")] = "test",
    max_grasps: Annotated[int, typer.Option(min=1, max=100_000)] = 64,
    draws_per_object: Annotated[int, typer.Option(min=1, max=64)] = 4,
    max_objects: Annotated[int, typer.Option(min=1, max=10_000)] = 16,
    out: Annotated[Path | None, typer.Option(help="Write the figures as JSON.")] = None,
    threads: Annotated[int, typer.Option(min=1, max=64)] = 2,
) -> None:
    """Clamped L1 near the hand, part accuracy, and prior draws that decode to a hand."""
    import torch

    from training.field_eval import evaluate_field

    torch.set_num_threads(threads)
    report = evaluate_field(checkpoint, data, split, max_grasps, draws_per_object, max_objects)
    typer.echo(json.dumps(report.as_dict(), indent=1))
    if out:
        out.write_text(json.dumps(report.as_dict(), indent=1))
