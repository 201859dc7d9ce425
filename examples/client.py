"""Call a running graspfield service with httpx and save the returned meshes.

    python examples/client.py object.ply --units mm --num-grasps 4 --out grasps/
    python examples/client.py object.ply --glb --out grasps/      # one GLB scene

Writes ``grasp_<i>_hand.obj`` (fitted hand) and ``grasp_<i>_gf_hand.obj`` (the field's hand
surface) per grasp plus ``response.json``; or ``grasps.glb`` with ``--glb``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import httpx


def write_obj(path: Path, vertices: list[list[float]], faces: list[list[int]]) -> None:
    """A minimal Wavefront OBJ (1-based face indices)."""
    lines = [f"v {x:.6g} {y:.6g} {z:.6g}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("object", type=Path, help=".ply .obj .off .stl .glb .xyz .csv .npy")
    parser.add_argument("--url", default="http://127.0.0.1:8000")
    parser.add_argument("--units", default="m", choices=["m", "cm", "mm"])
    parser.add_argument("--num-grasps", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--glb", action="store_true", help="ask for one GLB scene")
    parser.add_argument("--out", type=Path, default=Path("grasps"))
    args = parser.parse_args()

    args.out.mkdir(parents=True, exist_ok=True)
    headers = {"Accept": "model/gltf-binary"} if args.glb else {}
    with httpx.Client(base_url=args.url, timeout=300) as client, args.object.open("rb") as fh:
        response = client.post(
            "/grasps", headers=headers, files={"file": (args.object.name, fh)},
            data={"units": args.units, "num_grasps": str(args.num_grasps), "seed": str(args.seed)})
    if response.status_code != 200:
        raise SystemExit(f"{response.status_code}: {response.json()['detail']}")
    if args.glb:
        (args.out / "grasps.glb").write_bytes(response.content)
        print(f"wrote {args.out / 'grasps.glb'}")
        return
    body = response.json()
    (args.out / "response.json").write_text(json.dumps(body))
    for grasp in body["grasps"]:
        i = grasp["index"]
        write_obj(args.out / f"grasp_{i}_hand.obj", grasp["hand"]["vertices"],
                  grasp["hand"]["faces"])
        write_obj(args.out / f"grasp_{i}_gf_hand.obj", grasp["gf_hand"]["vertices"],
                  grasp["gf_hand"]["faces"])
        contact = grasp["metrics"]["in_contact"] if grasp["metrics"] else None
        print(f"grasp {i}: seed {grasp['seed']}, in contact: {contact}")
    print(f"model {body['model']['name']} ({body['units']}); "
          f"{body['timings_s']['total']:.2f} s; meshes in {args.out}/")


if __name__ == "__main__":
    main()
