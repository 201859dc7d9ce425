"""``graspfield data``: build the synthetic dataset, print its statistics, write its card."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(help="Synthetic ObMan-like dataset.", no_args_is_help=True)


def _parse_shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise typer.BadParameter(f"--shard must look like i/N, got {text!r}") from None
    if n < 1 or not 0 <= i < n:
        raise typer.BadParameter(f"--shard i/N needs 0 <= i < N, got {text!r}")
    return i, n


@app.command()
def build(
    out: Annotated[Path, typer.Option(help="Output directory (resumes if it exists).")],
    preset: Annotated[str, typer.Option(help="tiny | small | default")] = "default",
    workers: Annotated[int, typer.Option(min=1, max=64, help="Processes (1 torch thread each).")] = 1,
    shard: Annotated[str, typer.Option(help="Build every N-th shard: i/N.")] = "0/1",
    seed: Annotated[int, typer.Option(help="Dataset seed.")] = 0,
    objects: Annotated[Path | None, typer.Option(
        help="Import meshes from this folder instead of the procedural objects.")] = None,
    split: Annotated[list[str] | None, typer.Option(
        help="Only this split's shards (repeatable: --split test --split val); default all.")] = None,
) -> None:
    """Build (or resume) a dataset: objects, grasps, quality filter, samples, renders."""
    from tqdm import tqdm

    from training.data.build import (
        PRESETS,
        build_dataset,
        check_splits,
        prepare,
        select_shards,
        shard_done,
    )

    if preset not in PRESETS:
        raise typer.BadParameter(f"unknown preset {preset!r}; choose from {sorted(PRESETS)}")
    part = _parse_shard(shard)
    splits = tuple(split) if split else None
    try:
        check_splits(splits)  # before prepare() creates the folder
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    p = PRESETS[preset]
    try:
        plan = prepare(out, p, seed, objects)
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    for path, reason in plan.rejected:
        typer.echo(f"rejected {path}: {reason}", err=True)
    mine = select_shards(plan, part, splits)
    todo = [n for n in mine if not shard_done(out, n)]
    typer.echo(f"{len(plan.objects)} objects, {len(plan.shards)} shards; this run builds "
               f"{len(todo)} (skipping {len(mine) - len(todo)} complete)")
    start = time.perf_counter()
    grasps = 0
    bar = tqdm(total=len(todo), unit="shard", dynamic_ncols=True)

    def progress(side: dict) -> None:
        nonlocal grasps
        grasps += side["grasps"]
        elapsed = time.perf_counter() - start
        bar.set_postfix(grasps=grasps, grasps_per_s=f"{grasps / max(elapsed, 1e-9):.2f}")
        bar.update(1)

    manifest = build_dataset(out, p, seed=seed, workers=workers, shard=part, progress=progress,
                             objects=objects, splits=splits)
    bar.close()
    elapsed = time.perf_counter() - start
    typer.echo(f"built {grasps} grasps in {elapsed:.0f} s ({grasps / max(elapsed, 1e-9):.2f} grasps/s)")
    if manifest:
        typer.echo(f"manifest written: {manifest['num_grasps']}")
    else:
        typer.echo("manifest not written yet: other shards are still missing")


@app.command()
def stats(
    data: Annotated[Path, typer.Argument(help="Dataset directory.")],
    json_out: Annotated[Path | None, typer.Option("--json", help="Also write the figures as JSON.")] = None,
) -> None:
    """Quality figures of the accepted grasps (model/metrics), per category and grasp type."""
    import json

    from training.data.stats import dataset_stats, format_stats

    figures = dataset_stats(data)
    typer.echo(format_stats(figures))
    if json_out:
        json_out.write_text(json.dumps(figures, indent=1))


@app.command()
def card(
    data: Annotated[Path, typer.Argument(help="Dataset directory.")],
    out: Annotated[Path, typer.Option(help="Markdown file to write.")] = Path("docs/DATASET.md"),
    figure: Annotated[Path, typer.Option(help="Picture grid PNG.")] = Path(
        "docs/figures/dataset_grid.png"),
    command: Annotated[str, typer.Option(help="The build command to record.")] = "",
) -> None:
    """Write the dataset card (counts, quality figures, picture grid of random grasps)."""
    from training.data.stats import write_card

    write_card(data, out, figure, command)
    typer.echo(f"wrote {out} and {figure}")


@app.command("add-views")
def add_views_command(
    data: Annotated[Path, typer.Argument(help="Dataset directory (built, with objects/).")],
    views: Annotated[int, typer.Option(min=1, max=256, help="Extra renders per grasp.")] = 8,
    split: Annotated[list[str] | None, typer.Option(
        help="Split(s) to render (repeatable; default: train).")] = None,
    workers: Annotated[int, typer.Option(min=1, max=64, help="Processes (1 torch thread each).")] = 1,
    shard_stride: Annotated[int, typer.Option(
        min=1, help="Only shards whose number it divides (as data.train_shard_stride).")] = 1,
) -> None:
    """Render extra random views of every grasp into ``DATA/views/`` (resumes; deterministic)."""
    from training.data.views import add_views

    start = time.perf_counter()
    grasps = 0

    def progress(side: dict) -> None:
        nonlocal grasps
        grasps += int(side["grasps"])
        typer.echo(f"{side['shard']}: {side['grasps']} grasps x {side['views']} views "
                   f"({time.perf_counter() - start:.0f} s)")

    try:
        written = add_views(data, views=views, splits=tuple(split or ("train",)),
                            workers=workers, progress=progress, shard_stride=shard_stride)
    except (FileNotFoundError, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"wrote {len(written)} side files, {grasps} grasps x {views} views in "
               f"{time.perf_counter() - start:.0f} s")
