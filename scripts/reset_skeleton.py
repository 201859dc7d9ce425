"""Restart the skeleton MLP of a checkpoint's hand encoder (``model.encoder.skeleton``).

    python scripts/reset_skeleton.py runs/gf-grasp-v11/last.safetensors \\
        runs/gf-grasp-v11/reskel.safetensors [--seed 13]

Writes a copy whose skeleton MLP is freshly initialised with its last layer at zero (every
other tensor as stored), so the posterior, and the field, are those of the point-cloud
encoder alone; warm-start a run from it with ``--set train.init_from=OUT``. Used in session
13 after the first skeleton run's ReLU MLP died (docs/MODEL_CARD.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from model.checkpoint import load_checkpoint, save_checkpoint


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--seed", type=int, default=13)
    args = parser.parse_args()
    loaded = load_checkpoint(args.checkpoint)
    encoder = getattr(loaded.model, "hand_encoder", None)
    if encoder is None or not getattr(encoder, "reads_skeleton", False):
        raise SystemExit(f"{args.checkpoint}: its hand encoder has no skeleton MLP")
    torch.manual_seed(args.seed)
    encoder.reset_skeleton()
    save_checkpoint(args.out, loaded.model, dict(loaded.metadata))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
