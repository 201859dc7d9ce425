"""``graspfield eval``: the paper's Table 1 (grasp synthesis) or Table 2 (reconstruction).

::

    graspfield eval --checkpoint run/best.safetensors --data DATA --split test
    graspfield eval --checkpoint run/best.safetensors --objects my_meshes/ --samples-per-object 5
    graspfield eval --task reconstruct --data DATA --split test \
        --checkpoint runs/gf-recon/best.safetensors --checkpoint runs/gf-recon-2de/best.safetensors

Grasp synthesis (``--task grasp``, default): columns GT (the dataset's stored grasps;
``--split`` only), Baseline (``--baseline``), GF and GF + refinement; writes
``OUT/eval.json`` and ``OUT/eval.md``.

Reconstruction (``--task reconstruct``): one row per image checkpoint (GF, GF-2De, +L, from
its config) and one per fitted hand (GF-MANO); hand/object Chamfer, joint error,
intersection, contact — aligned as the paper and unaligned (:mod:`training.recon_eval`);
``--checkpoint`` may be repeated (default: every bundled reconstruction checkpoint); writes
``OUT/eval_reconstruct.json`` and ``OUT/eval_reconstruct.md``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer


def evaluate(
    checkpoint: Annotated[list[Path] | None, typer.Option(
        help="GF checkpoint (default: bundled); repeatable with --task reconstruct.")] = None,
    task: Annotated[str, typer.Option(help="grasp (Table 1) or reconstruct (Table 2).")]
    = "grasp",
    data: Annotated[Path | None, typer.Option(help="Dataset directory (with --split).")] = None,
    split: Annotated[str | None, typer.Option(help="Dataset split, e.g. test.")] = None,
    objects: Annotated[Path | None, typer.Option(help="Any folder of meshes (no GT).")] = None,
    baseline: Annotated[Path | None, typer.Option(help="Baseline checkpoint.")] = None,
    samples_per_object: Annotated[int, typer.Option(help="Grasps per object.")] = 5,
    max_objects: Annotated[int | None, typer.Option(help="Evaluate at most this many.")] = None,
    out: Annotated[Path, typer.Option(help="Where eval.json / eval.md go.")] = Path("eval"),
    simulate: Annotated[bool, typer.Option(help="pybullet stability test.")] = True,
    seed: Annotated[int, typer.Option(help="Base seed.")] = 0,
    resolution: Annotated[int | None, typer.Option(
        help="Meshing grid points per axis (default: each pipeline's own, "
             "GeneratorConfig.resolution / ReconstructorConfig.resolution; the paper: 128).")] = None,
    threads: Annotated[int, typer.Option(help="torch threads.")] = 1,
    max_grasps: Annotated[int | None, typer.Option(
        help="--task reconstruct: evaluate the first N grasps of the split.")] = None,
    sampler: Annotated[str, typer.Option(
        help="Grasp sampling: auto (the checkpoint's grasp bank if it has one), bank, "
             "gaussian.")] = "auto",
    hold: Annotated[bool, typer.Option(
        help="Run the generator's physics hold test and add its column (GF + refinement + "
             "hold test); the GF columns are always the generator without it (its draws, "
             "screened by default: GeneratorConfig.hold_prescreen).")] = True,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="GeneratorConfig override FIELD=VALUE or refine.FIELD=VALUE (YAML "
                      "value), e.g. --set refine.grip_depth_m=0.002; repeatable.")] = None,
) -> None:
    """Evaluate grasp synthesis (contact, intersection, simulation, diversity, time) or
    single-image reconstruction (--task reconstruct)."""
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
    if task == "reconstruct":
        _evaluate_reconstruction(list(checkpoint or []), data, split or "test", out, resolution,
                                 max_grasps, seed)
        return
    if task != "grasp":
        raise typer.BadParameter(f"--task must be grasp or reconstruct, got {task!r}")
    if checkpoint is not None and len(checkpoint) > 1:
        raise typer.BadParameter("--task grasp takes one --checkpoint")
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
    gen_config = GeneratorConfig(sampler=sampler, hold_test=hold)
    if resolution is not None:
        gen_config.resolution = resolution
    gen_config = _generator_config(gen_config, set_ or [])
    try:
        gen = Generator.from_checkpoint(checkpoint[0] if checkpoint else default_checkpoint(),
                                        config=gen_config)
    except ValueError as exc:  # unknown sampler, or "bank" without one
        raise typer.BadParameter(str(exc)) from exc
    base = load_checkpoint(baseline).model if baseline is not None else None
    report = evaluate_grasp_synthesis(gen, objs, samples_per_object, seed, base, simulate,
                                      progress=typer.echo)
    report["checkpoint"] = gen.info
    report["source"] = {"split": split, "data": str(data) if data else None,
                        "objects": str(objects) if objects else None}
    json_path, md_path = save_report(report, out)
    typer.echo(markdown_table(report))
    typer.echo(f"wrote {json_path} and {md_path}")


def _generator_config(config: Any, overrides: list[str]) -> Any:
    """``config`` with ``FIELD=VALUE`` / ``refine.FIELD=VALUE`` / ``fit.FIELD=VALUE``
    overrides (values parsed as YAML); unknown fields are refused."""
    import dataclasses

    import yaml

    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep:
            raise typer.BadParameter(f"--set expects FIELD=VALUE, got {item!r}")
        *path, name = key.strip().split(".")
        if len(path) > 1:
            raise typer.BadParameter(f"--set {key}: at most one dot (e.g. refine.steps)")
        target = getattr(config, path[0], None) if path else config
        if target is None or not dataclasses.is_dataclass(target) \
                or name not in {f.name for f in dataclasses.fields(target)}:
            raise typer.BadParameter(f"--set {key}: no such generator setting")
        value = yaml.safe_load(raw)
        updated = dataclasses.replace(target, **{name: value})
        config = dataclasses.replace(config, **{path[0]: updated}) if path else updated
    return config


def _evaluate_reconstruction(checkpoints: list[Path], data: Path | None, split: str, out: Path,
                             resolution: int | None, max_grasps: int | None, seed: int) -> None:
    from model.pipeline.reconstruct import (
        Reconstructor,
        ReconstructorConfig,
        bundled_reconstruction_checkpoints,
    )
    from training.recon_eval import (
        evaluate_reconstruction,
        markdown_tables,
        save_reconstruction_report,
        variant_label,
    )

    if data is None:
        raise typer.BadParameter("--task reconstruct needs --data DIR (a dataset with renders)")
    if not checkpoints:
        checkpoints = bundled_reconstruction_checkpoints()
    if not checkpoints:
        raise typer.BadParameter("no reconstruction checkpoint given or bundled")
    models: dict[str, Reconstructor] = {}
    for path in checkpoints:
        config = ReconstructorConfig()
        if resolution is not None:
            config.resolution = resolution
        rec = Reconstructor.from_checkpoint(path, config=config)
        label = variant_label(rec.metadata.get("config") or {})
        models[label if label not in models else f"{label} [{path.stem}]"] = rec
    report = evaluate_reconstruction(models, data, split, max_grasps=max_grasps, seed=seed,
                                     progress=typer.echo)
    report["checkpoints"] = {label: {"path": str(rec.checkpoint_path), **rec.info}
                             for label, rec in models.items()}
    report["resolution"] = next(iter(models.values())).config.resolution
    json_path, md_path = save_reconstruction_report(report, out)
    typer.echo(markdown_tables(report))
    typer.echo(f"wrote {json_path} and {md_path}")
