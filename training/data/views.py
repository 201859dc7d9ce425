"""Extra renders per grasp ("views") for single-image reconstruction training.

The builder (:mod:`training.data.build`) stores ``renders`` images per grasp (1 in the
``small`` preset): about a thousand training images, very little for an image encoder
trained from random weights. :func:`add_views` re-renders every grasp of a split from
``views`` more random cameras, drawn as the builder draws its own (a direction uniform on
the sphere, 0.45–0.65 m from the midpoint of hand and object, vertical field of view
32–42°, a random light direction, skin tone, object colour and uniform background), and
writes them into side files, one per shard::

    <root>/views/<shard>.npz    rgb (G, V, S, S, 3) uint8, cam_K (G, V, 3, 3), cam_T (G, V, 4, 4)
    <root>/views/<shard>.json   {"shard", "views", "grasps", "image_size", "seed", "sha256"}

(a folder beside ``shards/``, not inside it: ``shards/<split>-*.npz`` globs stay the
shards). The ``.npz`` is stored uncompressed, so :func:`training.dataset.read_shard`
memory-maps it. ``cam_K`` / ``cam_T`` follow the shards' convention (OpenCV pinhole,
world → camera, metres).

* **Deterministic**: view ``v`` of a grasp is drawn from
  ``default_rng([seed, VIEW_STREAM, object_index, k, v])`` (``k``: the grasp's rank among
  its object's grasps in the shard; appearance per group of views, see
  :func:`render_grasp_views`), so the result does not depend on the worker count, and the
  first ``V`` views of a ``2V`` build equal a ``V`` build.
* **Resumable**: each side file is written to a temporary name and renamed, then its
  sidecar (with the file's sha256); a shard whose sidecar matches its file and the
  requested view count is skipped.

:class:`training.image_dataset.ImageGraspDataset` draws a training item's image uniformly
from the shard's renders and these views.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

VIEWS_DIR = "views"
VIEW_STREAM = 7919
"""Separates the views' random stream from the builder's seeds."""
VIEW_KEYS = ("rgb", "cam_K", "cam_T")
APPEARANCE_STREAM = 1_000_003
"""Seed word of a group's appearance draws (views are numbered below it)."""


VIEWS_PER_UPLOAD = 4
"""Views rendered per mesh upload: they share skin tone, object colour and light (camera and
background are per view). pybullet keeps ~3 MB of every uploaded mesh until its process
exits (measured: 200 single renders +650 MB, not freed by a reset or a new connection), so
uploads are grouped and every shard is rendered in a fresh process."""


@dataclass(frozen=True)
class ViewSampler:
    """The builder's camera and appearance distribution (``training.data.build``)."""

    image_size: int = 256
    distance_m: tuple[float, float] = (0.45, 0.65)
    fov_deg: tuple[float, float] = (32.0, 42.0)

    def appearance(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """``skin`` and ``object_colour`` (3,) in [0, 1] and a ``light`` direction (3,)."""
        from training.data.build import SKIN_TONES

        skin = np.clip(SKIN_TONES[rng.integers(len(SKIN_TONES))] * rng.uniform(0.9, 1.05), 0, 1)
        return {"skin": skin, "object_colour": rng.uniform(0.1, 0.95, size=3),
                "light": rng.standard_normal(3)}

    def camera(self, rng: np.random.Generator, centre: np.ndarray) -> tuple[Any, np.ndarray]:
        """A camera looking at ``centre`` (world, metres) and a background colour (3,) uint8."""
        from model.geometry.render import Camera

        direction = rng.standard_normal(3)
        direction /= np.linalg.norm(direction)
        eye = centre + direction * rng.uniform(*self.distance_m)
        up = np.array([0.0, 0.0, 1.0]) if abs(direction[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
        camera = Camera.look_at(eye, centre, up=up, fov_deg=rng.uniform(*self.fov_deg),
                                width=self.image_size, height=self.image_size)
        return camera, rng.uniform(0, 255, size=3).astype(np.uint8)


def views_path(root: str | Path, shard: str) -> Path:
    """The side file of shard ``shard`` (a name like ``train-00003``)."""
    return Path(root) / VIEWS_DIR / f"{shard}.npz"


def _sha256(path: Path) -> str:
    from training.data.build import file_sha256

    return file_sha256(path)


def _sidecar(root: str | Path, shard: str) -> dict[str, Any] | None:
    """The side file's JSON record, or None when it is missing or unreadable."""
    try:
        meta = json.loads(views_path(root, shard).with_suffix(".json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return meta if isinstance(meta, dict) else None


def views_done(root: str | Path, shard: str, views: int | None = None) -> bool:
    """Whether shard ``shard`` has a complete side file (with ``views`` views, if given)."""
    npz, meta = views_path(root, shard), _sidecar(root, shard)
    if meta is None or not npz.is_file():
        return False
    if views is not None and int(meta.get("views", -1)) != int(views):
        return False
    return meta.get("sha256") == _sha256(npz)


def view_count(root: str | Path, shard: str) -> int:
    """Extra views recorded for ``shard`` by its sidecar (0 without one; no hash check)."""
    meta = _sidecar(root, shard)
    return int(meta.get("views", 0)) if meta is not None else 0


def grasp_ranks(object_index: np.ndarray) -> np.ndarray:
    """Rank ``k`` of each grasp among the grasps of its object in a shard (0, 1, ...)."""
    seen: dict[int, int] = {}
    ranks = np.zeros(len(object_index), dtype=np.int64)
    for g, obj in enumerate(np.asarray(object_index).tolist()):
        ranks[g] = seen.get(obj, 0)
        seen[obj] = ranks[g] + 1
    return ranks


def render_grasp_views(renderer: Any, hand_vertices: np.ndarray, hand_faces: np.ndarray,
                       object_vertices: np.ndarray, object_faces: np.ndarray,
                       seed: Sequence[int], views: int, sampler: ViewSampler
                       ) -> dict[str, np.ndarray]:
    """Render one grasp (world frame, metres) from ``views`` random cameras.

    View ``v``'s camera and background come from ``default_rng([*seed, v])``; the skin
    tone, object colour and light of its group of :data:`VIEWS_PER_UPLOAD` views from
    ``default_rng([*seed, APPEARANCE_STREAM, v // VIEWS_PER_UPLOAD])``.

    Returns
    -------
    dict
        ``rgb`` (V, S, S, 3) uint8, ``cam_K`` (V, 3, 3) and ``cam_T`` (V, 4, 4) float32.
    """
    from model.geometry.render import RenderMesh

    centre = 0.5 * (hand_vertices.mean(axis=0) + object_vertices.mean(axis=0))
    out: dict[str, list[np.ndarray]] = {k: [] for k in VIEW_KEYS}
    for start in range(0, views, VIEWS_PER_UPLOAD):
        group = start // VIEWS_PER_UPLOAD
        look = sampler.appearance(np.random.default_rng([*seed, APPEARANCE_STREAM, group]))
        meshes = [RenderMesh(hand_vertices, hand_faces, (*look["skin"], 1.0)),
                  RenderMesh(object_vertices, object_faces, (*look["object_colour"], 1.0))]
        drawn = [sampler.camera(np.random.default_rng([*seed, v]), centre)
                 for v in range(start, min(start + VIEWS_PER_UPLOAD, views))]
        results = renderer.render_views(meshes, [cam for cam, _ in drawn],
                                        light_direction=look["light"])
        for (cam, background), res in zip(drawn, results, strict=True):
            rgb = np.asarray(res.rgb, dtype=np.uint8).copy()
            rgb[np.asarray(res.seg) < 0] = background
            out["rgb"].append(rgb)
            out["cam_K"].append(np.asarray(cam.K, dtype=np.float32))
            out["cam_T"].append(np.asarray(cam.T_world_to_cam, dtype=np.float32))
    return {k: np.stack(v) for k, v in out.items()}


class _ViewWorker:
    """Hand model, renderer and object meshes of one process."""

    def __init__(self, root: Path):
        import torch

        from model.geometry.render import Renderer
        from model.hand import load_hand_model

        torch.set_num_threads(1)
        self.root = root
        self.hand = load_hand_model()
        self.renderer = Renderer()
        manifest = json.loads((root / "manifest.json").read_text())
        self.object_ids = [o["id"] for o in manifest["objects"]]
        self.seed = int(manifest.get("seed", 0))
        self._objects: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def object_mesh(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        if index not in self._objects:
            path = self.root / "objects" / f"{self.object_ids[index]}.npz"
            with np.load(path, allow_pickle=False) as z:
                self._objects[index] = (np.asarray(z["vertices"], np.float64),
                                        np.asarray(z["faces"], np.int64))
        return self._objects[index]

    def hand_vertices(self, arrays: dict[str, np.ndarray]) -> np.ndarray:
        import torch

        with torch.no_grad():
            out = self.hand(*[torch.tensor(np.array(arrays[k], np.float32))
                              for k in ("global_orient", "hand_pose", "betas", "transl")])
        return out.vertices.numpy().astype(np.float64)

    def shard(self, shard_path: Path, views: int) -> dict[str, Any]:
        """Render and write the side file of one shard; returns its sidecar."""
        from training.dataset import read_shard

        keys = ("global_orient", "hand_pose", "betas", "transl", "object_index", "rgb")
        arrays = read_shard(shard_path, keys)
        image_size = int(arrays["rgb"].shape[2])  # the shard's own render size
        hand_v = self.hand_vertices(arrays)
        obj_index = np.asarray(arrays["object_index"], np.int64)
        ranks = grasp_ranks(obj_index)
        sampler = ViewSampler(image_size=image_size)
        n = len(obj_index)
        s = image_size
        out = {"rgb": np.zeros((n, views, s, s, 3), np.uint8),
               "cam_K": np.zeros((n, views, 3, 3), np.float32),
               "cam_T": np.zeros((n, views, 4, 4), np.float32)}
        for g in range(n):
            ov, of = self.object_mesh(int(obj_index[g]))
            seed = (self.seed, VIEW_STREAM, int(obj_index[g]), int(ranks[g]))
            res = render_grasp_views(self.renderer, hand_v[g], np.asarray(self.hand.faces),
                                     ov, of, seed, views, sampler)
            for k in VIEW_KEYS:
                out[k][g] = res[k]
        name = shard_path.stem
        npz = views_path(self.root, name)
        npz.parent.mkdir(parents=True, exist_ok=True)
        tmp = npz.with_name(f".{name}.tmp.npz")
        np.savez(tmp, **out)  # uncompressed: memory-mapped when training
        os.replace(tmp, npz)
        side = {"shard": name, "views": int(views), "grasps": int(n), "image_size": s,
                "seed": self.seed, "sha256": _sha256(npz)}
        side_tmp = npz.with_name(f".{name}.tmp.json")
        side_tmp.write_text(json.dumps(side, indent=1))
        os.replace(side_tmp, npz.with_suffix(".json"))
        return side


def _worker_main(args: tuple[str, str, int]) -> dict[str, Any]:
    root, shard, views = args
    return _ViewWorker(Path(root)).shard(Path(shard), views)


def add_views(root: str | Path, views: int = 8, splits: Iterable[str] = ("train",),
              workers: int = 1, progress: Callable[[dict[str, Any]], Any] | None = None,
              shard_stride: int = 1) -> list[dict[str, Any]]:
    """Render ``views`` extra views of every grasp of ``splits`` into side files (resumes).

    Every shard is rendered in a fresh (spawned) process, which returns pybullet's memory
    when it ends (see :data:`VIEWS_PER_UPLOAD`).

    Parameters
    ----------
    root : str or Path
        A built dataset (``manifest.json``, ``shards/``, ``objects/``).
    views : int
        Extra views per grasp (>= 1).
    splits : iterable of str
        Splits to render (validation and test use the builder's view 0, so ``train``).
    workers : int
        Processes at a time (one torch thread each).
    progress : callable, optional
        Called with each written sidecar.
    shard_stride : int
        Only the shards whose number is a multiple of it (the shards a run with
        ``data.train_shard_stride`` reads; default 1: all).

    Returns
    -------
    list of dict
        Sidecars written by this call (complete shards are skipped).
    """
    import multiprocessing as mp

    from training.dataset import shard_paths, strided_shards

    if views < 1:
        raise ValueError(f"views must be >= 1, got {views}")
    if shard_stride < 1:
        raise ValueError(f"shard_stride must be >= 1, got {shard_stride}")
    root = Path(root)
    if not (root / "manifest.json").is_file():
        raise FileNotFoundError(f"{root} has no manifest.json (build the dataset first)")
    todo = [(str(root), str(p), int(views)) for split in splits
            for p in strided_shards(shard_paths(root, split), shard_stride)
            if not views_done(root, p.stem, views)]
    written: list[dict[str, Any]] = []
    if not todo:
        return written
    with mp.get_context("spawn").Pool(max(1, min(workers, len(todo))), maxtasksperchild=1) as pool:
        for side in pool.imap_unordered(_worker_main, todo):
            written.append(side)
            if progress is not None:
                progress(side)
    return written
