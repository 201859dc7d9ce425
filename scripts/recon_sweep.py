"""Table-2 rows of one reconstruction checkpoint under several fit and refinement settings.

Each ``--fit LABEL=JSON`` is one Reconstructor whose GF-MANO fit overrides fields of the
default :class:`model.pipeline.fitting.FitConfig` (``RECON_FIT``), each ``--config
LABEL=JSON`` one whose :class:`~model.pipeline.reconstruct.ReconstructorConfig` fields
other than ``fit`` / ``refine_config`` are overridden (meshing, levels; none of either
given: one model, ``GF``, with the defaults). Each ``--refine NAME=JSON`` adds, per model, a row
``LABEL-MANO+R NAME``: the same fitted hand as ``LABEL-MANO+R``, refined with overrides of
the default :class:`model.pipeline.refine.RefineConfig` (``RECON_REFINE``). Every row sees
the same images and seeds, so the rows are paired (``evaluate_reconstruction``). Prints
the aligned and unaligned rows; ``--out`` writes the report as JSON::

    python scripts/recon_sweep.py --data /work/data/default --split val --max-grasps 20 \\
        --fit 'kw1={"keypoint_weight": 1}' --fit 'kw16={"keypoint_weight": 16}'
    python scripts/recon_sweep.py --data /work/data/default --split test --max-grasps 40 \\
        --refine 'reach2={"contact_reach_m": 0.02}' --refine 'reach1={"contact_reach_m": 0.01}'
    python scripts/recon_sweep.py --data /work/data/default --split val --max-grasps 20 \\
        --config 'lv0={"hand_level_m": 0.0}' --config 'lv3={}' \\
        --config 'paper={"first_stage_resolution": null}'

(session 18's keypoint-weight and reach comparisons, session 19's hand level and first
meshing stage; docs/MODEL_CARD.md, gf-recon-v1).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import fields, replace
from pathlib import Path

import torch

from model.pipeline.fitting import FitConfig
from model.pipeline.reconstruct import Reconstructor, ReconstructorConfig
from model.pipeline.refine import RefineConfig
from training.recon_eval import evaluate_reconstruction

SHOWN = ("hand CD mean cm2", "hand CD median cm2", "joint error cm", "intersection volume cm3",
         "intersection depth cm", "contact ratio %")


def overrides(config: type, exclude: tuple[str, ...] = ()):
    """An argparse type: ``LABEL=JSON`` -> (label, overrides of the dataclass ``config``);
    unknown fields and those in ``exclude`` are refused."""
    known = {f.name for f in fields(config)} - set(exclude)

    def parse(spec: str) -> tuple[str, dict]:
        label, sep, body = spec.partition("=")
        if not sep or not label:
            raise argparse.ArgumentTypeError(f"expected LABEL=JSON, got {spec!r}")
        values = json.loads(body) if body.strip() else {}
        if not isinstance(values, dict) or set(values) - known:
            raise argparse.ArgumentTypeError(
                f"{label}: {config.__name__} fields are {sorted(known)}")
        return label, values

    return parse


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path,
                        default=Path("model/checkpoints/gf-recon-v1.safetensors"))
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", default="val")
    parser.add_argument("--max-grasps", type=int, default=20)
    parser.add_argument("--fit", type=overrides(FitConfig), action="append", default=[])
    parser.add_argument("--config", type=overrides(ReconstructorConfig, ("fit", "refine_config")),
                        action="append", default=[])
    parser.add_argument("--refine", type=overrides(RefineConfig), action="append", default=[])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(max(1, args.threads))
    default = ReconstructorConfig()
    models = {}
    labels = [label for label, _ in args.fit + args.config]
    if len(set(labels)) != len(labels):
        parser.error(f"each --fit / --config label must be new, got {labels}")
    for label, values in args.fit:
        models[label] = Reconstructor.from_checkpoint(
            args.checkpoint, config=replace(default, fit=replace(default.fit, **values)))
    for label, values in args.config:
        models[label] = Reconstructor.from_checkpoint(args.checkpoint,
                                                      config=replace(default, **values))
    if not models:
        models["GF"] = Reconstructor.from_checkpoint(args.checkpoint, config=default)
    variants = {name: replace(default.refine_config, **values) for name, values in args.refine}
    start = time.time()
    report = evaluate_reconstruction(models, args.data, args.split, max_grasps=args.max_grasps,
                                     progress=lambda m: print(m, flush=True),
                                     refine_variants=variants)
    for view in ("aligned", "unaligned"):
        print(view)
        for row, values in report[view].items():
            shown = {k: (round(v, 3) if isinstance(v, float) else v)
                     for k, v in values.items() if k in SHOWN}
            print(f"  {row:22s} {shown}")
    print(f"{time.time() - start:.0f} s, {report['grasps']} images")
    if args.out:
        args.out.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
