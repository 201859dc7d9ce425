"""``graspfield bench``: the paper's dense meshing vs ours, same checkpoint and objects.

::

    graspfield bench --checkpoint run/best.safetensors --objects my_meshes/ --grasps 1

Dense (the paper): two 128³ grids, the first over the scene box [-1, 1]³ (GF frame),
fp32, each point through the network's own forward pass (the latent concatenated to every
query point); the same grids are also timed with our per-latent evaluator. Ours: the
Generator's meshing (adaptive coarse-to-fine, in the box around the object; bfloat16 where
the CPU has it natively, else int8 hidden layers) on the same 128-point grids, then at 96
and 64 points (the Generator ships 64, whose mesh is ~0.013 cm² from the dense one), or at
each ``--ours-resolution``.
Prints network queries, seconds, both speed-ups and the Chamfer (cm²) of our mesh to the
dense mesh; ``--out`` saves JSON.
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
    resolution: Annotated[int, typer.Option(
        help="Grid points per axis of each dense (paper) stage.")] = 128,
    ours_resolution: Annotated[list[int] | None, typer.Option(
        help="Our second-stage grid points per axis; repeat to compare several (default: "
             "--resolution, the same grids, then 96 and 64 below it; the Generator ships "
             "64).")] = None,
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
    ours = list(ours_resolution or [resolution, *(r for r in (96, 64) if r < resolution)])
    if resolution < 2 or min(ours) < 2:
        raise typer.BadParameter("resolutions must be at least 2")
    gen = Generator.from_checkpoint(checkpoint or default_checkpoint(),
                                    config=GeneratorConfig(resolution=ours[0]))
    clouds = [sample_surface(o.vertices, o.faces, 3000, seed + i)[0] for i, o in enumerate(objs)]
    report = benchmark_meshing(gen, clouds, grasps, seed, resolution=resolution,
                               ours_resolutions=ours)
    precision = "bfloat16" if report["bf16"] else ("int8 hidden layers" if report["int8"]
                                                    else "fp32")
    typer.echo(f"dense: {resolution}³ x 2, fp32; ours: adaptive, {precision}")
    typer.echo("| object | grasp | ours resolution | dense queries | ours queries | "
               "dense s (paper) | dense s (our evaluator) | ours s | Chamfer cm² |")
    typer.echo("|---|---|---|---|---|---|---|---|---|")
    for r in report["rows"]:
        typer.echo(f"| {r['object']} | {r['grasp']} | {r['resolution']} | "
                   f"{r['dense_queries']} | {r['adaptive_queries']} | {r['dense_s']:.2f} | "
                   f"{r['dense_evaluator_s']:.2f} | {r['adaptive_s']:.2f} | "
                   f"{r['chamfer_cm2']:.4f} |")
    for summary in report["ours"]:
        chamfer, chamfer_max = summary["chamfer_cm2_mean"], summary["chamfer_cm2_max"]
        chamfer_text = ("n/a" if chamfer is None
                        else f"{chamfer:.4f} cm² (max {chamfer_max:.4f})")
        typer.echo(f"ours at {summary['adaptive_resolution']}: queries "
                   f"{summary['dense_queries']} dense vs {summary['adaptive_queries']} ours "
                   f"({summary['query_ratio']:.1f}x fewer); time {summary['dense_s']:.2f} s "
                   f"vs {summary['adaptive_s']:.2f} s (speed-up {summary['speedup']:.1f}x "
                   f"against the paper's evaluation, {summary['speedup_same_evaluator']:.1f}x "
                   f"against the dense grids through our evaluator); Chamfer to the dense "
                   f"mesh {chamfer_text}")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "bench.json").write_text(json.dumps(report, indent=2, default=float))
