"""Decoder throughput: field queries per second of one latent, per evaluator path.

::

    python scripts/bench_decoder.py [--checkpoint PATH] [--chunk 4096] [--seconds 1] [--threads 1]

Compares, in one process and interleaved (so machine load hits all alike): the fp32
evaluator, bfloat16 under autocast, and the fused bfloat16 path the pipeline uses
(``model.pipeline.field._BranchEvaluator``). Prints queries/s, the ratio to autocast and
the largest hand-SDF difference to fp32 (GF units), and which precision the pipeline picks
on this machine (``model.runtime.resolve_bf16``: bfloat16 only where the CPU has AMX or
AVX-512 BF16) with its speed against the other.
"""

from __future__ import annotations

import argparse
import time

import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--chunk", type=int, default=4096)
    parser.add_argument("--seconds", type=float, default=1.0, help="per path and round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from model.checkpoint import load_checkpoint
    from model.pipeline import field
    from model.pipeline.generator import default_checkpoint

    net = load_checkpoint(args.checkpoint or default_checkpoint()).model.eval()
    branch = net.decoder.branch
    in_dim = branch.layers[0].weight.shape[1]
    xyz_dim = branch.encode_points(torch.zeros(1, 3 * branch.point_sets)).shape[-1]
    latent = torch.randn(1, in_dim - xyz_dim, generator=torch.Generator().manual_seed(0))
    points = torch.rand(args.chunk, 3 * branch.point_sets,
                        generator=torch.Generator().manual_seed(1)) - 0.5
    paths = {"fp32": field._BranchEvaluator(branch, latent, bf16=False),
             "bf16 autocast": field._BranchEvaluator(branch, latent, bf16=True),
             "bf16 fused": field._BranchEvaluator(branch, latent, bf16=True)}
    paths["bf16 autocast"].fused = False
    with torch.no_grad():
        ref = paths["fp32"](points)[0]
        rates: dict[str, float] = {}
        for _ in range(max(1, args.rounds)):
            for name, ev in paths.items():
                ev(points)
                start, n = time.perf_counter(), 0
                while time.perf_counter() - start < args.seconds:
                    ev(points)
                    n += args.chunk
                rates[name] = max(rates.get(name, 0.0), n / (time.perf_counter() - start))
        print(f"chunk {args.chunk}, {args.threads} thread(s), fused available: "
              f"{paths['bf16 fused'].fused}")
        from model.runtime import cpu_flags, native_bf16, resolve_bf16

        picked = "bf16 fused" if resolve_bf16(None) else "fp32"
        other = "fp32" if picked != "fp32" else "bf16 fused"
        native = sorted(cpu_flags() & {"amx_bf16", "avx512_bf16", "avx512f", "avx2"})
        print(f"native bf16: {native_bf16()} (flags: {', '.join(native) or 'none'}); "
              f"the pipeline runs {picked}: {rates[picked] / rates[other]:.2f}x {other}")
        for name, ev in paths.items():
            diff = float((ev(points)[0] - ref).abs().max())
            print(f"{name:14s} {rates[name]:9.0f} queries/s  "
                  f"{rates[name] / rates['bf16 autocast']:.2f}x autocast  "
                  f"max |sdf - fp32| {diff:.1e}")


if __name__ == "__main__":
    main()
