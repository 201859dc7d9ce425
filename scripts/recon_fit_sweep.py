"""Table-2 rows of one reconstruction checkpoint under several GF-MANO fit settings.

Each ``--variant LABEL=JSON`` overrides fields of the Reconstructor's default
:class:`model.pipeline.fitting.FitConfig` (``RECON_FIT``); every variant sees the same
images and seeds, so the rows are paired. Prints the aligned and unaligned rows of each
(``LABEL``, ``LABEL-MANO``, ``LABEL-MANO+R``) and writes them as JSON with ``--out``::

    python scripts/recon_fit_sweep.py --data /work/data/default --split val --max-grasps 20 \\
        --variant 'kw1={"keypoint_weight": 1}' --variant 'kw16={"keypoint_weight": 16}'

(session 18's keypoint-weight sweep, docs/MODEL_CARD.md, section gf-recon-v1).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import fields, replace
from pathlib import Path

import torch

from model.pipeline.fitting import FitConfig
from model.pipeline.reconstruct import Reconstructor
from training.recon_eval import evaluate_reconstruction

SHOWN = ("hand CD mean cm2", "hand CD median cm2", "joint error cm", "intersection volume cm3",
         "intersection depth cm", "contact ratio %")


def parse_variant(spec: str, config: type = FitConfig) -> tuple[str, dict]:
    """``LABEL=JSON`` -> (label, overrides of the dataclass ``config``); unknown fields are
    refused."""
    label, sep, body = spec.partition("=")
    if not sep or not label:
        raise argparse.ArgumentTypeError(f"expected LABEL=JSON, got {spec!r}")
    overrides = json.loads(body) if body.strip() else {}
    known = {f.name for f in fields(config)}
    if not isinstance(overrides, dict) or set(overrides) - known:
        raise argparse.ArgumentTypeError(
            f"{label}: {config.__name__} fields are {sorted(known)}")
    return label, overrides


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path,
                        default=Path("model/checkpoints/gf-recon-v1.safetensors"))
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", default="val")
    parser.add_argument("--max-grasps", type=int, default=20)
    parser.add_argument("--variant", type=parse_variant, action="append", required=True)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(max(1, args.threads))
    models = {}
    for label, overrides in args.variant:
        rec = Reconstructor.from_checkpoint(args.checkpoint)
        rec.config.fit = replace(rec.config.fit, **overrides)
        models[label] = rec
    start = time.time()
    report = evaluate_reconstruction(models, args.data, args.split, max_grasps=args.max_grasps,
                                     progress=lambda m: print(m, flush=True))
    for view in ("aligned", "unaligned"):
        print(view)
        for row, values in report[view].items():
            shown = {k: (round(v, 3) if isinstance(v, float) else v)
                     for k, v in values.items() if k in SHOWN}
            print(f"  {row:18s} {shown}")
    print(f"{time.time() - start:.0f} s, {report['grasps']} images")
    if args.out:
        args.out.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
