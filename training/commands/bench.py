"""``graspfield bench``: the paper's dense meshing vs ours, same checkpoint and objects.

::

    graspfield bench --checkpoint run/best.safetensors --objects my_meshes/ --grasps 1

Dense: two 128³ grids over the scene box [-1, 1]³ (GF frame), fp32. Ours: adaptive
coarse-to-fine over the box around the object, bf16. Prints network queries, seconds per
stage, the speed-up and the Chamfer (cm²) between the two meshes; ``--out`` saves JSON.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer


def bench(
    checkpoint: Annotated[Path | None, typer.Option(help="GF checkpoint (default: bundled).")]
    = None,
    objects: Annotated[Path | None, typer.Option(help="Folder of meshes.")] = None,
    data: Annotated[Path | None, typer.Option(help="Dataset directory (test split).")] = None,
    grasps: Annotated[int, typer.Option(help="Latents per object.")] = 1,
    max_objects: Annotated[int, typer.Option(help="At most this many objects.")] = 3,
    resolution: Annotated[int, typer.Option(help="Grid points per axis per stage.")] = 128,
    seed: Annotated[int, typer.Option(help="Seed.")] = 0,
    out: Annotated[Path | None, typer.Option(help="Write bench.json here.")] = None,
    threads: Annotated[int, typer.Option(help="torch threads.")] = 1,
) -> None:
    """Benchmark mesh extraction: dense (paper) vs adaptive (ours)."""
    import torch

    from model.geometry.sampling import sample_surface
    from model.pipeline.evaluation import benchmark_meshing, dataset_objects, folder_objects
    from model.pipeline.generator import Generator, GeneratorConfig, default_checkpoint

    torch.set_num_threads(threads)
    if (objects is None) == (data is None):
        raise typer.BadParameter("give exactly one of --objects or --data")
    objs = (folder_objects(objects, max_objects) if objects is not None
            else dataset_objects(data, "test", max_objects))  # type: ignore[arg-type]
    gen = Generator.from_checkpoint(checkpoint or default_checkpoint(),
                                    config=GeneratorConfig(resolution=resolution))
    clouds = [sample_surface(o.vertices, o.faces, 3000, seed + i)[0] for i, o in enumerate(objs)]
    report = benchmark_meshing(gen, clouds, grasps, seed)
    typer.echo("| object | grasp | dense queries | ours queries | dense s | ours s | "
               "Chamfer cm² |")
    typer.echo("|---|---|---|---|---|---|---|")
    for r in report["rows"]:
        typer.echo(f"| {r['object']} | {r['grasp']} | {r['dense_queries']} | "
                   f"{r['adaptive_queries']} | {r['dense_s']:.2f} | {r['adaptive_s']:.2f} | "
                   f"{r['chamfer_cm2']:.4f} |")
    typer.echo(f"queries: {report['dense_queries']} dense vs {report['adaptive_queries']} ours "
               f"({report['query_ratio']:.1f}x fewer); time {report['dense_s']:.2f} s vs "
               f"{report['adaptive_s']:.2f} s (speed-up {report['speedup']:.1f}x); "
               f"Chamfer {report['chamfer_cm2_mean']}")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "bench.json").write_text(json.dumps(report, indent=2, default=float))
