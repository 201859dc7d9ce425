"""A/B of refinement settings: the same grasps refined two ways, measured as in Table 1.

    python scripts/ab_refine.py --checkpoint model/checkpoints/gf-grasp-v1.safetensors \\
        --per-category 2 --samples 2 --set squeeze_rounds=16 --threads 2

Objects: procedural objects of every category from an object-set seed the dataset builds
do not use (default 7; the presets build with seed 0), so no checkpoint has seen them. For
each object the Generator runs once per setting with the same seed, so decoding, meshing
and the fit are identical and only the refinement differs (with --gen-set, Generator
settings of the variant, the draws may differ too). Prints the means of contact,
fingers in contact, depth, volume and simulation displacement of the refined grasps for
the reference and the variant, and the share of grasps that hold.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import torch


def _parse_sets(items: list[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        key, _, value = item.partition("=")
        out[key.strip()] = float(value) if "." in value or "e" in value else int(value)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--per-category", type=int, default=2)
    parser.add_argument("--categories", default=None, help="comma-separated (default: all)")
    parser.add_argument("--object-seed", type=int, default=7,
                        help="object set seed (the dataset presets build with seed 0)")
    parser.add_argument("--samples", type=int, default=2, help="grasps per object")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="RefineConfig field of the variant (repeatable)")
    parser.add_argument("--gen-set", action="append", default=[], metavar="FIELD=VALUE",
                        help="GeneratorConfig field of the variant (repeatable; e.g. "
                             "bank_min_fingers=4, or frame_fit.full_steps=90 for a nested "
                             "config); the draws then differ too")
    parser.add_argument("--no-refine", action="store_true",
                        help="measure the fitted hands unrefined (the GF column); then only "
                             "--gen-set makes the variant differ")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=None, help="JSON report")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from model.geometry.sampling import sample_surface
    from model.hand import PART_NAMES
    from model.metrics.contact import contact_report
    from model.metrics.simulation import simulation_displacement_cm
    from model.pipeline.evaluation import CLOUD_POINTS, EvalObject
    from model.pipeline.generator import Generator
    from training.commands.evaluate import _generator_config
    from training.data.objects import CATEGORIES, make_object, object_seeds

    cats = args.categories.split(",") if args.categories else list(CATEGORIES)
    objects = []
    for c, obj_seed in object_seeds({c: args.per_category for c in cats}, seed=args.object_seed):
        mesh = make_object(c, obj_seed)
        objects.append(EvalObject(f"{c}-{obj_seed}", mesh.vertices.astype(np.float64),
                                  mesh.faces.astype(np.int64)))
    gen = Generator.from_checkpoint(args.checkpoint)
    faces = np.asarray(gen.hand.faces)
    reference = dataclasses.replace(gen.config.refine)
    variant = dataclasses.replace(reference, **_parse_sets(args.set))
    gen_configs = {"reference": dataclasses.replace(gen.config),
                   "variant": _generator_config(gen.config, args.gen_set)}
    rows: dict[str, dict[str, list[float]]] = {}
    stages: dict[str, list[list[float]]] = {}
    for name, cfg in (("reference", reference), ("variant", variant)):
        gen.config = dataclasses.replace(gen_configs[name], refine=cfg)
        got = rows.setdefault(name, {k: [] for k in ("contact", "fingers", "depth", "volume",
                                                     "simulation", "refine_s", "fit_mm",
                                                     "fit_s")})
        for i, obj in enumerate(objects):
            cloud, _, _ = sample_surface(obj.vertices, obj.faces, CLOUD_POINTS, 1000 * i)
            res = gen.run(cloud, args.samples, 1000 * i, refine=not args.no_refine,
                          object_mesh=(obj.vertices, obj.faces)).result
            for grasp in res.grasps:
                if name == "reference":  # where contacts are made or lost, per finger
                    gf = contact_report(grasp.gf_hand_vertices, grasp.gf_hand_faces,
                                        grasp.gf_hand_parts, obj.vertices, obj.faces)
                    fit = grasp.metrics_before_refine or grasp.metrics  # None unrefined
                    for stage, per_finger in (("GF mesh", gf.per_part),
                                              ("fit", fit.per_finger),
                                              ("refined", grasp.metrics.per_finger)):
                        stages.setdefault(stage, []).append([float(per_finger[p])
                                                             for p in PART_NAMES])
                m = grasp.metrics
                got["contact"].append(float(m.in_contact))
                got["fingers"].append(float(m.fingers_in_contact))
                got["depth"].append(m.penetration_depth_cm)
                got["volume"].append(m.intersection_volume_cm3)
                got["simulation"].append(simulation_displacement_cm(
                    grasp.hand.vertices, faces, obj.vertices, obj.faces,
                    gravity=(0.0, 0.0, -9.8)).displacement_cm)
                got["refine_s"].append(res.timings.get("refine", 0.0) / max(len(res.grasps), 1))
                got["fit_mm"].append(1000.0 * grasp.hand.fit_error_m)
                got["fit_s"].append(res.timings.get("fit", 0.0) / max(len(res.grasps), 1))
    print(f"{len(objects)} objects x {args.samples} grasps; variant: "
          f"{' '.join(args.set + args.gen_set)}")
    print(f"{'':24s} {'reference':>12s} {'variant':>12s}")
    for key in ("contact", "fingers", "depth", "volume", "simulation", "refine_s", "fit_mm",
                "fit_s"):
        a, b = (float(np.mean(rows[n][key])) for n in ("reference", "variant"))
        print(f"{key:24s} {a:12.3f} {b:12.3f}")
    for n in ("reference", "variant"):
        sim = np.asarray(rows[n]["simulation"])
        print(f"{n}: simulation median {np.median(sim):.2f} cm, held (< 2 cm) "
              f"{100 * np.mean(sim < 2):.0f} % of {len(sim)}")
    print("reference, share of grasps with each part in contact (%):")
    print(f"{'':10s} " + " ".join(f"{p:>7s}" for p in PART_NAMES))
    for stage, table in stages.items():
        share = 100 * np.asarray(table).mean(0)
        print(f"{stage:10s} " + " ".join(f"{v:7.0f}" for v in share))
    if args.out is not None:
        args.out.write_text(json.dumps({"sets": args.set, "gen_sets": args.gen_set,
                                        "rows": rows, "stages": stages},
                                       indent=1))

if __name__ == "__main__":
    main()
