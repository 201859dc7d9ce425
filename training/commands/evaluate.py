"""``graspfield eval``: the paper's Table 1 (grasp synthesis) for a checkpoint.

::

    graspfield eval --checkpoint run/best.safetensors --data DATA --split test
    graspfield eval --checkpoint run/best.safetensors --objects my_meshes/ --samples-per-object 5

Columns GT (the dataset's stored grasps; ``--split`` only), Baseline (``--baseline``),
GF and GF + refinement. Prints the Markdown table and writes ``OUT/eval.json`` and
``OUT/eval.md``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def evaluate(
    checkpoint: Annotated[Path | None, typer.Option(help="GF checkpoint (default: bundled).")]
    = None,
    data: Annotated[Path | None, typer.Option(help="Dataset directory (with --split).")] = None,
    split: Annotated[str | None, typer.Option(help="Dataset split, e.g. test.")] = None,
    objects: Annotated[Path | None, typer.Option(help="Any folder of meshes (no GT).")] = None,
    baseline: Annotated[Path | None, typer.Option(help="Baseline checkpoint.")] = None,
    samples_per_object: Annotated[int, typer.Option(help="Grasps per object.")] = 5,
    max_objects: Annotated[int | None, typer.Option(help="Evaluate at most this many.")] = None,
    out: Annotated[Path, typer.Option(help="Where eval.json / eval.md go.")] = Path("eval"),
    simulate: Annotated[bool, typer.Option(help="pybullet stability test.")] = True,
    seed: Annotated[int, typer.Option(help="Base seed.")] = 0,
    resolution: Annotated[int, typer.Option(help="Meshing grid points per axis.")] = 128,
    threads: Annotated[int, typer.Option(help="torch threads.")] = 1,
) -> None:
    """Evaluate grasp synthesis: contact, intersection, simulation, diversity, time."""
    import torch

    from model.checkpoint import load_checkpoint
    from model.pipeline.evaluation import (
        dataset_objects,
        evaluate_grasp_synthesis,
        folder_objects,
        markdown_table,
        save_report,
    )
    from model.pipeline.generator import Generator, GeneratorConfig, default_checkpoint

    torch.set_num_threads(threads)
    if (objects is None) == (split is None):
        raise typer.BadParameter("give exactly one of --split (with --data) or --objects")
    if split is not None:
        if data is None:
            raise typer.BadParameter("--split needs --data DIR")
        objs = dataset_objects(data, split, max_objects)
    else:
        objs = folder_objects(objects, max_objects)  # type: ignore[arg-type]
    if not objs:
        raise typer.BadParameter("no objects to evaluate")
    gen = Generator.from_checkpoint(checkpoint or default_checkpoint(),
                                    config=GeneratorConfig(resolution=resolution))
    base = load_checkpoint(baseline).model if baseline is not None else None
    report = evaluate_grasp_synthesis(gen, objs, samples_per_object, seed, base, simulate,
                                      progress=typer.echo)
    report["checkpoint"] = gen.info
    report["source"] = {"split": split, "data": str(data) if data else None,
                        "objects": str(objects) if objects else None}
    json_path, md_path = save_report(report, out)
    typer.echo(markdown_table(report))
    typer.echo(f"wrote {json_path} and {md_path}")
