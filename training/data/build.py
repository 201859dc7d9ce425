"""Dataset build: objects -> grasps -> quality filter -> samples + renders -> shards.

Layout and arrays: ``docs/DATA_FORMAT.md``. The build is

* **deterministic**: every object, grasp batch, sample set and render is
  seeded from ``(dataset seed, object index, ...)``, so the same seed gives
  bit-identical shards (and manifest) whatever the worker count;
* **sharded**: objects are grouped per split into shards of
  ``objects_per_shard``; ``--shard i/N`` builds every N-th shard, so any
  batch system can run the shards independently;
* **resumable**: a shard is written to a temporary file and renamed, then
  its sidecar JSON (with the shard's sha256) is written; a shard whose
  sidecar matches its file is skipped on restart, anything else is rebuilt;
* **bounded**: per object at most ``max_batches`` candidate batches.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

FORMAT_VERSION = 1
GRASP_TYPE_CODES = {"power": 0, "pinch": 1, "tripod": 2, "lateral": 3, "quadpod": 4}
METRIC_NAMES = ("penetration_depth_cm", "intersection_volume_cm3", "intersection_volume_1mm_cm3",
                "fingers_in_contact", "simulation_displacement_cm", "in_contact")
SKIN_TONES = np.array([[0.96, 0.80, 0.69], [0.92, 0.71, 0.56], [0.78, 0.57, 0.44],
                       [0.63, 0.43, 0.31], [0.45, 0.30, 0.21], [0.34, 0.22, 0.15]])


@dataclass
class Preset:
    """Size and quality knobs of a dataset build."""

    name: str
    objects_per_category: int
    grasps_per_object: int
    candidates_per_batch: int = 24
    max_batches: int = 2
    query_points: int = 40_000
    surface_points: int = 3000
    renders: int = 1
    image_size: int = 256
    objects_per_shard: int = 8
    synthesis_steps: int = 120
    # acceptance thresholds (per grasp)
    max_depth_cm: float = 0.5
    max_volume_cm3: float = 5.0
    # 3 cm: of the candidates the simulation rejected at 2 cm, 15-20 % moved 2-3 cm
    # (measured, 20 objects); accepted means stayed ~1 cm against the 1.5 cm target.
    max_displacement_cm: float = 3.0
    min_fingers: int = 3
    min_fingers_two_finger_types: int = 2
    max_power_share: float = 0.6  # per object, so precision grasps make up >= a third
    # A further candidate batch runs only while the object has fewer accepted grasps than
    # this (None: while it has fewer than grasps_per_object). Objects that filled a good
    # part of their quota from the first batch keep it; only hard ones get a second try.
    more_batches_below: int | None = None
    # Share of power grasps among the drawn candidates (None: DEFAULT_MIX's 0.42); the
    # precision types keep their relative weights. Power candidates are accepted about
    # four times as often as precision ones.
    power_draw: float | None = None
    categories: tuple[str, ...] | None = None  # None = every procedural category


PRESETS: dict[str, Preset] = {
    "tiny": Preset("tiny", objects_per_category=1, grasps_per_object=2, candidates_per_batch=16,
                   max_batches=1, objects_per_shard=2, synthesis_steps=80),
    "small": Preset("small", objects_per_category=20, grasps_per_object=8),
    # Up to 14 per object (at most 7 power), a second batch only below 5: easy objects fill
    # most of their quota from one batch, hard ones (jars, boxes) give 1-4 from two. Measured
    # on 30 objects (2 processes): 9 % less time per object than "up to 10, second batch
    # below 10", at 3 % fewer grasps. One batch mostly, so fewer precision-only second
    # batches: power is drawn for 36 % of the candidates, not 42 %, and the cap of 7 power
    # grasps leaves easy objects room for 7 precision ones.
    # 80 steps: 95 % of the 120-step yield at 65 % of the synthesis time.
    "default": Preset("default", objects_per_category=150, grasps_per_object=14, synthesis_steps=80,
                      more_batches_below=5, max_power_share=0.5, power_draw=0.36),
}


@dataclass
class ObjectEntry:
    """One object of the dataset (manifest row)."""

    index: int
    id: str
    category: str
    seed: int
    split: str
    extent_m: float = 0.0
    source: str = "procedural"  # or the path of an imported mesh file


@dataclass
class BuildPlan:
    """Objects, splits and shard assignment of a build (pure function of the arguments)."""

    preset: Preset
    seed: int
    objects: list[ObjectEntry]
    shards: dict[str, list[int]] = field(default_factory=dict)  # shard name -> object indices
    rejected: list[tuple[str, str]] = field(default_factory=list)  # (file, reason) on import

    def to_json(self) -> dict:
        return {"preset": asdict(self.preset), "seed": self.seed,
                "objects": [asdict(o) for o in self.objects], "shards": self.shards,
                "rejected": [list(r) for r in self.rejected]}

    @classmethod
    def from_json(cls, data: dict) -> BuildPlan:
        preset = dict(data["preset"])
        if preset.get("categories") is not None:
            preset["categories"] = tuple(preset["categories"])
        return cls(Preset(**preset), int(data["seed"]),
                   [ObjectEntry(**o) for o in data["objects"]],
                   {k: list(v) for k, v in data["shards"].items()},
                   [tuple(r) for r in data.get("rejected", [])])


def make_plan(preset: Preset, seed: int, categories: tuple[str, ...] | None = None,
              imported: list[tuple[str, str, str]] | None = None) -> BuildPlan:
    """Objects, object-disjoint 80/10/10 splits (per category) and shards.

    ``imported``: (object id, category, source file) of meshes imported from a
    folder, used instead of the procedural objects.
    """
    from training.data.objects import CATEGORIES, object_seeds

    cats = categories or preset.categories or CATEGORIES
    if imported is not None:
        pairs = [(cat, 0) for _, cat, _ in imported]
    else:
        pairs = object_seeds({c: preset.objects_per_category for c in cats}, seed=seed)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5EED]))
    objects = []
    # Split per category so every split sees every category.
    by_cat: dict[str, list[int]] = {}
    for i, (cat, _) in enumerate(pairs):
        by_cat.setdefault(cat, []).append(i)
    split_of: dict[int, str] = {}
    for _cat, idx in sorted(by_cat.items()):
        order = rng.permutation(idx)
        n = len(order)
        n_test = max(1, round(0.1 * n)) if n >= 3 else 0
        n_val = max(1, round(0.1 * n)) if n >= 3 else 0
        for k, i in enumerate(order):
            split_of[int(i)] = "test" if k < n_test else "val" if k < n_test + n_val else "train"
    if len(pairs) >= 3 and not any(s == "test" for s in split_of.values()):
        split_of[len(pairs) - 1] = "test"
    for i, (cat, obj_seed) in enumerate(pairs):
        if imported is not None:
            oid, _, src = imported[i]
            objects.append(ObjectEntry(i, oid, cat, 0, split_of[i], source=src))
        else:
            objects.append(ObjectEntry(i, f"{cat}-{obj_seed}", cat, int(obj_seed), split_of[i]))
    # Tiny sets: guarantee val and test exist (one object each) when possible.
    if len(objects) >= 3:
        for split in ("test", "val"):
            if not any(o.split == split for o in objects):
                donor = next(o for o in reversed(objects) if o.split == "train")
                donor.split = split
    shards: dict[str, list[int]] = {}
    for split in ("train", "val", "test"):
        idx = [o.index for o in objects if o.split == split]
        for k in range(0, len(idx), preset.objects_per_shard):
            shards[f"{split}-{k // preset.objects_per_shard:05d}"] = idx[k : k + preset.objects_per_shard]
    return BuildPlan(preset, seed, objects, shards)


# --------------------------------------------------------------------------- per-object work
def _min_fingers(p: Preset, grasp_type: str) -> int:
    return p.min_fingers_two_finger_types if grasp_type in ("pinch", "lateral") else p.min_fingers


def _fingers_near(hand_vertices: np.ndarray, vertex_parts: np.ndarray, sdf_grid,
                  margin_m: float = 0.001) -> np.ndarray:
    """Fingers within the contact threshold (2 mm) plus ``margin_m`` on the SDF grid, (B,).

    An upper bound on ``contact_report``'s finger count for candidates (the
    grid's trilinear error at the surface is well under the margin), so a
    candidate with fewer than needed can be dropped without the exact test.
    """
    import torch

    with torch.no_grad():
        distance = sdf_grid(torch.as_tensor(hand_vertices)).numpy()  # (B, V) metres
    touching = distance <= 0.002 + margin_m
    return sum(touching[:, vertex_parts == part].any(axis=1).astype(int) for part in range(1, 6))


def _accept(p: Preset, grasp_type: str, fingers: int, depth: float, volume: float,
            displacement: float) -> bool:
    return (fingers >= _min_fingers(p, grasp_type) and depth <= p.max_depth_cm
            and volume <= p.max_volume_cm3
            and displacement <= p.max_displacement_cm)


class ObjectWorker:
    """Builds the accepted grasps and their samples for objects (one process)."""

    def __init__(self, preset: Preset, seed: int, cache_dir: Path | None = None,
                 objects_dir: Path | None = None) -> None:
        import torch

        from model.hand import load_hand_model
        from training.data.grasps import GraspSynthesizer, SynthesisConfig

        torch.set_num_threads(1)
        self.preset = preset
        self.seed = seed
        self.cache_dir = cache_dir
        self.objects_dir = objects_dir
        self.hand = load_hand_model()
        self.synth = GraspSynthesizer(self.hand, SynthesisConfig(steps=preset.synthesis_steps,
                                                                 contact_target_m=-0.0005,
                                                                 squeeze_depth_m=0.0005))
        self._renderer = None
        # Why candidates were dropped, counted over this worker's objects (diagnostics).
        self.rejections: Counter[str] = Counter()

    def renderer(self):
        if self._renderer is None:
            from model.geometry.render import Renderer

            self._renderer = Renderer()
        return self._renderer

    def grasps_for_object(self, entry: ObjectEntry) -> tuple[dict[str, np.ndarray], dict]:
        """All accepted grasps of one object with their samples; (arrays, object record)."""
        from model.geometry.sampling import sample_surface
        from model.geometry.sdf import MeshSDF
        from model.metrics.contact import contact_report
        from model.metrics.intersection import intersection_volume_cm3, penetration_depth_cm
        from model.metrics.simulation import ObjectSimulation
        from model.metrics.solid import Solid
        from training.data.grasps import DEFAULT_MIX, GRASP_TYPES
        from training.data.objects import make_object

        p = self.preset
        if entry.source == "procedural":
            obj = make_object(entry.category, entry.seed)
            ov, of = obj.vertices.astype(np.float64), obj.faces.astype(np.int64)
        else:  # imported at planning time and stored in the dataset's objects/
            with np.load(Path(self.objects_dir) / f"{entry.id}.npz", allow_pickle=False) as z:
                ov, of = z["vertices"].astype(np.float64), z["faces"].astype(np.int64)
            obj = _Mesh(ov.astype(np.float32), of.astype(np.int32))
        entry.extent_m = float(np.ptp(ov, axis=0).max())
        sdf_grid = self.synth.object_sdf(ov, of)
        surface = sample_surface(ov, of, 4000, seed=_seed(self.seed, entry.index, 1))[:2]
        obj_sdf = MeshSDF(ov, of)
        solid = Solid(ov, of)  # one AABB tree for every metric of this object's candidates
        hand = self.hand
        accepted: list[dict[str, np.ndarray]] = []
        max_power = max(1, int(np.floor(p.max_power_share * p.grasps_per_object)))
        n_power = 0
        world = None  # the object's physics world, made when a candidate first needs it
        try:
            for batch in range(p.max_batches):
                if len(accepted) >= p.grasps_per_object:
                    break
                if batch > 0 and p.more_batches_below is not None \
                        and len(accepted) >= p.more_batches_below:
                    break
                # Once the object has its share of power grasps, a further batch draws only
                # precision types: power candidates would be optimised and then dropped
                # (measured: 11 % of all optimised candidates).
                mix = ({k: v for k, v in DEFAULT_MIX.items() if k != "power"}
                       if n_power >= max_power else _mix(p.power_draw))
                try:
                    cand = self.synth.synthesize(ov, of, p.candidates_per_batch,
                                                 seed=_seed(self.seed, entry.index, 100 + batch),
                                                 sdf=sdf_grid, surface=surface, mix=mix)
                except ValueError:
                    break  # the object offers no free approach
                order = np.argsort(cand.zone_distance_m)  # most promising first
                near = _fingers_near(cand.vertices, hand.vertex_parts, sdf_grid)
                for i in order:
                    if len(accepted) >= p.grasps_per_object:
                        break
                    if cand.max_penetration_m[i] > 0.006 or cand.zone_distance_m[i] > 0.03:
                        self.rejections["synthesis"] += 1
                        continue
                    v = cand.vertices[i].astype(np.float64)
                    gtype = GRASP_TYPES[int(cand.grasp_type[i])]
                    if gtype == "power" and n_power >= max_power:
                        self.rejections["power_cap"] += 1
                        continue
                    if near[i] < _min_fingers(p, gtype):
                        self.rejections["fingers"] += 1
                        continue  # the SDF grid already shows too few fingers touching
                    # Exact tests, stop at the first failure. Contact first (cheapest);
                    # then the simulation: it rejects about half of what is left, while
                    # depth and volume almost never reject and together cost as much.
                    rep = contact_report(v, hand.faces, hand.vertex_parts, ov, of,
                                         object_solid=solid)
                    if not rep.in_contact or rep.fingers_in_contact < _min_fingers(p, gtype):
                        self.rejections["fingers"] += 1
                        continue
                    if world is None:
                        world = ObjectSimulation(ov, of, cache_dir=self.cache_dir)
                    sim = world.displacement(v, hand.faces).displacement_cm
                    if sim > p.max_displacement_cm:
                        self.rejections["simulation"] += 1
                        continue
                    depth = penetration_depth_cm(v, hand.faces, ov, of, object_solid=solid)
                    if depth > p.max_depth_cm:
                        self.rejections["depth"] += 1
                        continue
                    vol = intersection_volume_cm3(v, hand.faces, ov, of, pitch_m=0.005,
                                                  object_solid=solid)
                    if not _accept(p, gtype, rep.fingers_in_contact, depth, vol, sim):
                        self.rejections["volume"] += 1
                        continue
                    self.rejections["accepted"] += 1
                    vol_1mm = intersection_volume_cm3(v, hand.faces, ov, of, pitch_m=0.001,
                                                      object_solid=solid)
                    n_power += gtype == "power"
                    k = len(accepted)
                    sample = self._samples(entry, k, v, ov, of, obj_sdf)
                    sample.update({
                        "global_orient": cand.global_orient[i], "hand_pose": cand.hand_pose[i],
                        "betas": cand.betas[i], "transl": cand.transl[i],
                        "hand_joints": cand.joints[i],
                        "object_index": np.int32(entry.index),
                        "grasp_type": np.uint8(GRASP_TYPE_CODES[gtype]),
                        "metrics": np.asarray([depth, vol, vol_1mm, rep.fingers_in_contact, sim,
                                               float(rep.in_contact)], dtype=np.float32),
                    })
                    sample.update(self._renders(entry, k, v, ov, of))
                    accepted.append(sample)
        finally:
            if world is not None:
                world.close()
        arrays = _stack(accepted)
        record = {"id": entry.id, "category": entry.category, "split": entry.split,
                  "extent_m": entry.extent_m, "grasps": len(accepted)}
        return arrays, {"record": record, "vertices": obj.vertices, "faces": obj.faces}

    def _samples(self, entry: ObjectEntry, k: int, hand_v: np.ndarray, ov: np.ndarray,
                 of: np.ndarray, obj_sdf) -> dict[str, np.ndarray]:
        from model.geometry.sampling import sample_near_surface_queries, sample_surface
        from model.geometry.sdf import MeshSDF

        p = self.preset
        s = lambda tag: _seed(self.seed, entry.index, 1000 + 10 * k + tag)  # noqa: E731
        hand = self.hand
        hp, hn, _ = sample_surface(hand_v, hand.faces, p.surface_points, seed=s(0))
        op, on, _ = sample_surface(ov, of, p.surface_points, seed=s(1))
        scene = np.concatenate([hp, op])
        lo, hi = scene.min(axis=0) - 0.03, scene.max(axis=0) + 0.03
        queries = sample_near_surface_queries(scene, p.query_points, seed=s(2),
                                              bounds=np.stack([lo, hi]))
        hand_sdf, face_ids, _ = MeshSDF(hand_v, hand.faces).query(queries)
        parts = hand.face_parts[face_ids].astype(np.uint8)
        parts[np.abs(hand_sdf) > 0.01] = 255
        f16 = lambda a: np.asarray(a, dtype=np.float16)  # noqa: E731
        return {"query_points": f16(queries), "hand_sdf": f16(hand_sdf),
                "object_sdf": f16(obj_sdf(queries)), "hand_part": parts,
                "object_points": f16(op), "object_normals": f16(on),
                "hand_points": f16(hp), "hand_normals": f16(hn)}

    def _renders(self, entry: ObjectEntry, k: int, hand_v: np.ndarray, ov: np.ndarray,
                 of: np.ndarray) -> dict[str, np.ndarray]:
        from model.geometry.render import Camera, RenderMesh

        p = self.preset
        rng = np.random.default_rng(_seed(self.seed, entry.index, 5000 + k))
        skin = SKIN_TONES[rng.integers(len(SKIN_TONES))] * rng.uniform(0.9, 1.05)
        colour = rng.uniform(0.1, 0.95, size=3)
        meshes = [RenderMesh(hand_v, self.hand.faces, (*np.clip(skin, 0, 1), 1.0)),
                  RenderMesh(ov, of, (*colour, 1.0))]
        centre = 0.5 * (hand_v.mean(axis=0) + ov.mean(axis=0))
        out = {k2: [] for k2 in ("rgb", "mask", "depth", "cam_K", "cam_T")}
        for _ in range(p.renders):
            direction = rng.standard_normal(3)
            direction /= np.linalg.norm(direction)
            eye = centre + direction * rng.uniform(0.45, 0.65)
            up = np.array([0.0, 0.0, 1.0]) if abs(direction[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
            cam = Camera.look_at(eye, centre, up=up, fov_deg=rng.uniform(32, 42),
                                 width=p.image_size, height=p.image_size)
            background = (rng.uniform(0, 255, size=3)).astype(np.uint8)
            light = rng.standard_normal(3)
            res = self.renderer().render(meshes, cam, light_direction=light,
                                         background=tuple(int(c) for c in background))
            mask = np.zeros(res.seg.shape, dtype=np.uint8)
            mask[res.seg == 0] = 1
            mask[res.seg == 1] = 2
            out["rgb"].append(res.rgb)
            out["mask"].append(mask)
            out["depth"].append(res.depth.astype(np.float16))
            out["cam_K"].append(np.asarray(cam.K, dtype=np.float32))
            out["cam_T"].append(np.asarray(cam.T_world_to_cam, dtype=np.float32))
        return {k2: np.stack(v) for k2, v in out.items()}


@dataclass
class _Mesh:
    vertices: np.ndarray
    faces: np.ndarray


def _mix(power_draw: float | None) -> dict[str, float] | None:
    """Grasp-type draw probabilities with power at ``power_draw`` (None: the default mix)."""
    from training.data.grasps import DEFAULT_MIX

    if power_draw is None:
        return None
    if not 0.0 <= power_draw < 1.0:
        raise ValueError(f"power_draw must be in [0, 1), got {power_draw}")
    rest = sum(v for k, v in DEFAULT_MIX.items() if k != "power")
    return {k: power_draw if k == "power" else v * (1.0 - power_draw) / rest
            for k, v in DEFAULT_MIX.items()}


def _seed(base: int, *parts: int) -> int:
    return int(np.random.SeedSequence([base, *parts]).generate_state(1)[0])


def _stack(samples: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    if not samples:
        return {}
    return {k: np.stack([s[k] for s in samples]) for k in samples[0]}


# --------------------------------------------------------------------------- shards
def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def shard_done(out: Path, name: str) -> bool:
    """Whether a shard and its sidecar exist and agree (else it is rebuilt)."""
    npz, side = out / "shards" / f"{name}.npz", out / "shards" / f"{name}.json"
    if not (npz.is_file() and side.is_file()):
        return False
    try:
        meta = json.loads(side.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return meta.get("sha256") == file_sha256(npz)


def build_shard(worker: ObjectWorker, out: Path, name: str, object_ids: list[int],
                plan: BuildPlan) -> dict:
    """Build one shard atomically; returns its sidecar dict (with its build ``seconds``)."""
    start = time.perf_counter()
    parts, records = [], []
    for idx in object_ids:
        entry = plan.objects[idx]
        arrays, obj = worker.grasps_for_object(entry)
        obj_path = out / "objects" / f"{entry.id}.npz"
        if not obj_path.is_file():
            tmp = obj_path.with_suffix(".tmp.npz")
            np.savez(tmp, vertices=obj["vertices"], faces=obj["faces"],
                     category=np.asarray(entry.category))
            os.replace(tmp, obj_path)
        records.append(obj["record"])
        if arrays:
            parts.append(arrays)
    merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]} if parts else {}
    npz = out / "shards" / f"{name}.npz"
    tmp = npz.with_name(f".{name}.tmp.npz")
    np.savez(tmp, **merged) if merged else np.savez(tmp, empty=np.zeros(0))
    os.replace(tmp, npz)
    sidecar = {"name": name, "grasps": int(len(merged.get("grasp_type", []))),
               "objects": [plan.objects[i].id for i in object_ids], "records": records,
               "sha256": file_sha256(npz), "seconds": time.perf_counter() - start}
    side_tmp = out / "shards" / f".{name}.tmp.json"
    side_tmp.write_text(json.dumps(sidecar, indent=1))
    os.replace(side_tmp, out / "shards" / f"{name}.json")
    return sidecar


def _worker_main(args: tuple) -> dict:
    out, name, ids = args
    plan = load_plan(Path(out))
    key = (str(out), plan.preset.name, plan.seed)
    worker = _WORKER_CACHE.get(key)
    if worker is None:
        worker = ObjectWorker(plan.preset, plan.seed, Path(out) / ".cache", Path(out) / "objects")
        _WORKER_CACHE[key] = worker
    return build_shard(worker, Path(out), name, ids, plan)


_WORKER_CACHE: dict = {}


def load_plan(out: Path) -> BuildPlan:
    return BuildPlan.from_json(json.loads((Path(out) / "plan.json").read_text()))


def prepare(out: Path, preset: Preset, seed: int = 0, objects: Path | None = None) -> BuildPlan:
    """Create the dataset folder and its ``plan.json`` (or check an existing one matches).

    With ``objects``, meshes are imported from that folder (any of OBJ, PLY,
    STL, OFF, GLB, URDF; sub-folder names become categories); files that
    cannot be repaired are listed in the plan with the reason, never fatal.
    """
    out = Path(out)
    (out / "shards").mkdir(parents=True, exist_ok=True)
    (out / "objects").mkdir(parents=True, exist_ok=True)
    if (out / "plan.json").is_file():
        plan = load_plan(out)
        if plan.preset != preset or plan.seed != seed:
            raise ValueError(f"{out} holds a build with another preset/seed "
                             f"({plan.preset.name}, seed {plan.seed}); use a new --out")
        return plan
    imported = None
    rejected: list[tuple[str, str]] = []
    if objects is not None:
        from training.data.importer import import_folder

        result = import_folder(objects)
        rejected = [(str(path), reason) for path, reason in result.rejected]
        imported = []
        for mesh in sorted(result.accepted, key=lambda m: m.object_id):
            src = Path(str(mesh.params.get("source", mesh.object_id)))
            category = mesh.category if mesh.category != "imported" else (
                src.parent.name if src.parent != Path(objects) and src.parent.name else "imported")
            oid = f"{category}-{mesh.object_id}".replace("/", "_")
            np.savez(out / "objects" / f"{oid}.npz", vertices=mesh.vertices, faces=mesh.faces,
                     category=np.asarray(category))
            imported.append((oid, category, str(src)))
        if not imported:
            raise ValueError(f"no usable meshes in {objects}: {rejected}")
    plan = make_plan(preset, seed, imported=imported)
    plan.rejected = rejected
    tmp = out / ".plan.tmp.json"
    tmp.write_text(json.dumps(plan.to_json(), indent=1))
    os.replace(tmp, out / "plan.json")
    return plan


SPLITS = ("train", "val", "test")
"""The splits of every plan; a shard's name starts with its split (``test-00003``)."""


def check_splits(splits: tuple[str, ...] | None) -> None:
    """``ValueError`` unless every name in ``splits`` (None: all) is one of :data:`SPLITS`."""
    unknown = sorted(set(splits or ()) - set(SPLITS))
    if unknown:
        raise ValueError(f"unknown split(s) {unknown}; choose from {', '.join(SPLITS)}")


def select_shards(plan: BuildPlan, shard: tuple[int, int] = (0, 1),
                  splits: tuple[str, ...] | None = None) -> list[str]:
    """Names of the plan's shards that ``build_dataset(shard=..., splits=...)`` builds;
    ``ValueError`` on a split not in :data:`SPLITS`."""
    check_splits(splits)
    names = [n for k, n in enumerate(sorted(plan.shards)) if k % shard[1] == shard[0]]
    return [n for n in names if splits is None or n.split("-", 1)[0] in splits]


SHARDS_PER_PROCESS = 8
"""Shards a worker process builds before it is replaced by a fresh one. pybullet keeps
memory it never frees: 2.25 MB per TinyRenderer image and 1.5 MB per stability
simulation, even across resets and reconnects (measured, 200 calls each). A worker of the
default build grew by ~220 MB per shard and two of them filled the 24 GB machine after
~110 shards; replacing each process after 8 shards bounds it at ~2 GB. Outputs do not
depend on which process builds a shard."""


def build_dataset(out: Path, preset: Preset, seed: int = 0, workers: int = 1,
                  shard: tuple[int, int] = (0, 1),
                  progress: Callable[[dict], None] | None = None,
                  objects: Path | None = None,
                  shards_per_process: int = SHARDS_PER_PROCESS,
                  splits: tuple[str, ...] | None = None) -> dict:
    """Build (or resume) a dataset; returns the manifest (written when all shards exist).

    ``shard=(i, N)`` builds every N-th shard of the plan (sorted by name) from the i-th;
    ``splits`` (e.g. ``("test",)``) keeps only those splits' shards, so a test split can
    be evaluated on before the training shards exist. Neither changes what a shard holds.

    With ``workers > 1``, or more than ``shards_per_process`` shards to build, shards are
    built in spawned worker processes, each replaced after ``shards_per_process`` shards
    (see :data:`SHARDS_PER_PROCESS`); otherwise in this process.
    """
    out = Path(out)
    plan = prepare(out, preset, seed, objects)
    mine = select_shards(plan, shard, splits)
    todo = [n for n in mine if not shard_done(out, n)]
    jobs = [(str(out), n, plan.shards[n]) for n in todo]
    if shards_per_process < 1:
        raise ValueError(f"shards_per_process must be >= 1, got {shards_per_process}")
    if workers <= 1 and len(jobs) <= shards_per_process:
        for job in jobs:
            side = _worker_main(job)
            if progress:
                progress(side)
    else:
        import multiprocessing as mp

        # One libigl thread per worker process (its default is one per core): with one
        # process per core, more threads only contend.
        os.environ.setdefault("IGL_NUM_THREADS", "1")
        with mp.get_context("spawn").Pool(max(1, workers),
                                          maxtasksperchild=shards_per_process) as pool:
            for side in pool.imap_unordered(_worker_main, jobs):
                if progress:
                    progress(side)
    return write_manifest(out, plan)


def iter_sidecars(out: Path) -> Iterator[dict]:
    for side in sorted((Path(out) / "shards").glob("*.json")):
        if not side.name.startswith("."):
            yield json.loads(side.read_text())


def write_manifest(out: Path, plan: BuildPlan) -> dict:
    """Write ``manifest.json`` once every shard of the plan is complete."""
    from model.hand import load_hand_model

    out = Path(out)
    if not all(shard_done(out, n) for n in plan.shards):
        return {}
    hand = load_hand_model()
    sidecars = {s["name"]: s for s in iter_sidecars(out)}
    extents = {r["id"]: r["extent_m"] for s in sidecars.values() for r in s["records"]}
    splits: dict[str, list[str]] = {"train": [], "val": [], "test": []}
    for name in sorted(plan.shards):
        splits[name.split("-")[0]].append(name)
    manifest = {
        "format_version": FORMAT_VERSION,
        "preset": asdict(plan.preset),
        "seed": plan.seed,
        "hand_model": {"name": hand.name, "sha256": hand.sha256},
        "objects": [{"id": o.id, "category": o.category, "split": o.split,
                     "scale_m": extents.get(o.id, 0.0)} for o in plan.objects],
        "splits": splits,
        "rejected_objects": [{"file": f, "reason": r} for f, r in plan.rejected],
        "shard_sha256": {n: sidecars[n]["sha256"] for n in sorted(plan.shards)},
        "num_grasps": {sp: int(sum(sidecars[n]["grasps"] for n in names))
                       for sp, names in splits.items()},
        "created_by": f"graspfield data build --preset {plan.preset.name} --seed {plan.seed}",
    }
    tmp = out / ".manifest.tmp.json"
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, out / "manifest.json")
    return manifest
